"""Our JAX tasks against dm_control's own code, task by task.

- reward and flat state observation at 100 states from random-action rollouts, each
  computed from the same qpos/qvel/act/ctrl, agree within 1e-4 relative;
- episode-start states fall inside the range of dm_control's;
- 20 control steps of our MJX physics track MuJoCo C's `mj_step` on the same model.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import core, quadruped
from tests import dmc_reference as ref

ALL_TASKS = sorted(envs.TASKS)
N_STATES = 100

# Max |qpos| deviation from MuJoCo C after 20 control steps of the same actions.
# MJX-Warp runs in float32 while MuJoCo C runs in float64, and contacts amplify the
# difference, so contact-rich domains get a looser bound.
DYNAMICS_QPOS_TOL = {
    "cheetah": 1e-2,
    "walker": 1e-3,  # measured 1.3e-4 (4 worlds), 2.5e-4 (16 worlds)
    "hopper": 1e-4,  # measured 6.0e-6 (4 worlds), 8.2e-6 (16 worlds)
    "humanoid": 0.5,  # measured 0.40: Warp frames steep capsule-floor friction pyramids unlike C; see humanoid.py
    "cartpole": 1e-5,  # measured 7.0e-7 (4 worlds), 6.3e-7 (16 worlds)
    "pendulum": 1e-5,  # measured 4.8e-7 (4 worlds), 1.2e-6 (16 worlds)
    "ball_in_cup": 1e-5,  # measured 1.0e-7 (4 worlds), 2.4e-7 (16), 1.3e-6 (100)
    "finger": 1e-4,  # measured 2.6e-7 (4 worlds), 5.1e-6 (16), 2.8e-5 (100, with contacts)
    # measured 2.5e-6 (4 worlds), 3.2e-6 (32); JAX physics 1.9e-5 (4 and 32); a grazing toe
    # contact can reach 4e-2 (1 in 12 other sets)
    "quadruped": 1e-4,
}


# Observation entries read from acceleration-stage sensors (touch, force, torque,
# accelerometer) come out of the constraint solve, which MJX runs in float32: MJX's
# own JAX solver in float32 misses C by the same ~3e-4 (and matches it to 1e-12 in
# float64), so these entries get 1e-3; every other entry stays at 1e-4.
SOLVER_OBS_ENTRIES = {
    "finger": slice(7, 9),  # touch
    "hopper": slice(13, 15),  # touch
    "quadruped": slice(48, 78),  # imu, force_torque
}


def _close(ours, theirs, rtol=1e-4):
    """|ours - theirs| <= rtol * scale elementwise, the scale of an observation entry
    being max(1, |theirs|, its RMS over the sampled states): float32 solver noise on a
    force reading that happens to be near zero is relative to the force's magnitude."""
    rms = np.sqrt(np.mean(np.square(theirs), axis=0, keepdims=True)) if theirs.ndim > 1 else 0.0
    return np.abs(ours - theirs) <= rtol * np.maximum(np.maximum(1.0, np.abs(theirs)), rms)


@pytest.fixture(scope="module", params=ALL_TASKS)
def task_and_physics(request):
    task = envs.make_task(request.param)
    return task, core.Physics(task, N_STATES)


def test_reward_and_observation_match_dm_control(task_and_physics):
    task, physics = task_and_physics
    states = ref.rollout_states(task.suite, N_STATES)
    want_reward, want_obs = ref.reference_values(task.suite, states)

    @jax.jit
    def ours(s):
        d = physics.set_state(jnp.asarray(s["qpos"]), jnp.asarray(s["qvel"]),
                              jnp.asarray(s["act"]) if task.model.na else None)
        d = physics.forward(d.replace(ctrl=jnp.asarray(s["ctrl"])))
        return jax.vmap(task.reward)(d), jax.vmap(task.flat_observation)(d)

    got_reward, got_obs = map(np.asarray, ours(states))
    assert got_obs.shape == want_obs.shape
    bad = ~_close(got_obs, want_obs)
    solver = SOLVER_OBS_ENTRIES.get(task.suite[0], slice(0, 0))
    bad[:, solver] = ~_close(got_obs, want_obs, rtol=1e-3)[:, solver]
    assert not bad.any(), (
        f"{task.name}: observation differs at {bad.sum()} entries; first at (state, index) "
        f"{np.argwhere(bad)[0]}: ours {got_obs[bad][0]} vs dm_control {want_obs[bad][0]}")
    bad = ~_close(got_reward, want_reward)
    assert not bad.any(), (
        f"{task.name}: reward differs at {bad.sum()} states, e.g. ours {got_reward[bad][:3]} "
        f"vs dm_control {want_reward[bad][:3]}")
    # the states are diverse enough to test something
    assert np.ptp(want_obs, axis=0).max() > 0


def _assert_resets_match_dm_control(task, ours, theirs):
    """Episode-start qpos `ours` [N_STATES, nq] fall inside the range of dm_control's `theirs`,
    and spread over it: every coordinate dm_control randomises is randomised as widely."""
    lo, hi = theirs.min(0), theirs.max(0)
    slack = 0.1 * (hi - lo) + 1e-3
    outside = (ours < lo - slack) | (ours > hi + slack)
    assert not outside.any(), (
        f"{task.name}: reset qpos outside dm_control's range at coordinates "
        f"{np.unique(np.argwhere(outside)[:, 1])}: ours [{ours.min(0)}, {ours.max(0)}] vs [{lo}, {hi}]")
    # 100 draws span nearly all of a uniform range; half of dm_control's spread is a loose floor
    narrow = np.ptp(ours, axis=0) < 0.5 * (hi - lo)
    assert not narrow.any(), (
        f"{task.name}: reset qpos spread narrower than dm_control's at coordinates {np.flatnonzero(narrow)}: "
        f"ours {np.ptp(ours, axis=0)[narrow]} vs {(hi - lo)[narrow]}")


def test_reset_states_spread_as_dm_control_resets(task_and_physics):
    task, physics = task_and_physics
    keys = jax.random.split(jax.random.key(3), physics.num_worlds)  # one per world
    ours = np.asarray(jax.jit(task.initialize, static_argnums=0)(physics, keys).qpos)
    _assert_resets_match_dm_control(task, ours, ref.reset_states(task.suite, N_STATES))


# MJX's JAX implementation (Config.physics="jax", state-based training on a CPU), checked on
# domains with contacts: hopper's floor, finger's spinner and its contact-free resets,
# quadruped's four feet (its resets: the quadruped tests below).
JAX_PHYSICS_TASKS = ["hopper_stand", "finger_spin", "quadruped_walk"]


@pytest.mark.parametrize("task_name,impl", [(t, "warp") for t in ALL_TASKS] + [(t, "jax") for t in JAX_PHYSICS_TASKS])
def test_dynamics_track_mujoco_c(task_name, impl):
    n_worlds, n_steps = 4, 20
    task = envs.make_task(task_name)
    model = task.model
    physics = core.Physics(task, n_worlds, impl)
    states = ref.rollout_states(task.suite, n_worlds)
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange.T
    actions = rng.uniform(lo, hi, (n_steps, n_worlds, model.nu)).astype(np.float32)

    want = np.zeros((n_steps, n_worlds, model.nq))
    data = mujoco.MjData(model)
    for w in range(n_worlds):
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = states["qpos"][w], states["qvel"][w]
        if model.na:
            data.act[:] = states["act"][w]
        for t in range(n_steps):
            data.ctrl[:] = actions[t, w]
            mujoco.mj_step(model, data, task.n_substeps)
            want[t, w] = data.qpos

    @jax.jit
    def ours(s, actions):
        d = physics.set_state(jnp.asarray(s["qpos"]), jnp.asarray(s["qvel"]),
                              jnp.asarray(s["act"]) if model.na else None)

        def body(d, a):
            d = physics.step(d.replace(ctrl=a), task.n_substeps)
            return d, d.qpos

        return jax.lax.scan(body, d, actions)[1]

    got = np.asarray(ours(states, jnp.asarray(actions)))
    tol = DYNAMICS_QPOS_TOL[task.suite[0]]
    err = np.abs(got - want).max()
    assert err <= tol, f"{task_name} ({impl}): max |qpos - mj_step qpos| = {err:.2e} > {tol:.0e} after {n_steps} steps"


@pytest.mark.parametrize("task_name", ["hopper_stand", "finger_spin"])
def test_jax_physics_contacts_and_resets(task_name):
    """The JAX implementation finds contact where Warp does (rejection-sampled resets rely
    on it), and its episode starts spread as dm_control's do."""
    task = envs.make_task(task_name)
    warp, jaxp = core.Physics(task, N_STATES, "warp"), core.Physics(task, N_STATES, "jax")
    states = ref.rollout_states(task.suite, N_STATES)

    def contact(physics, qpos, qvel):
        d = physics.set_state(jnp.asarray(qpos), jnp.asarray(qvel))
        return np.asarray(jax.jit(lambda d: physics.in_contact(physics.forward(d)))(d))

    want = contact(warp, states["qpos"], states["qvel"])
    assert 0 < want.sum() < N_STATES  # some states touch, some do not
    np.testing.assert_array_equal(contact(jaxp, states["qpos"], states["qvel"]), want)
    keys = jax.random.split(jax.random.key(3), N_STATES)
    start = jax.jit(task.initialize, static_argnums=0)(jaxp, keys)
    # where dm_control's resets reject contact (finger's), ours never start touching;
    # hopper's accept it, and start touching now and then
    theirs = ref.reset_states(task.suite, N_STATES)
    if not contact(warp, theirs, np.zeros((N_STATES, task.model.nv))).any():
        assert not np.asarray(jaxp.in_contact(start)).any()
    _assert_resets_match_dm_control(task, np.asarray(start.qpos), theirs)


def test_jax_physics_on_a_cpu_steps_worlds_in_groups_below_lapack_splitting(monkeypatch):
    """Batches whose [worlds, nv, nv] factorisations would make jaxlib split them over the
    thread pool (and hang, see core.LAPACK_PARALLEL_FLOPS) run in equal groups, the last one
    padded, with the same episodes as all worlds vmapped at once."""
    assert core.Physics(envs.make_task("quadruped_walk"), 100, "jax").world_group == 18  # nv 22: 100 hung
    assert core.Physics(envs.make_task("quadruped_walk"), 100, "warp").world_group == 100
    assert core.Physics(envs.make_task("hopper_stand"), 100, "jax").world_group == 100  # nv 7

    def episodes(env):
        actions = jax.random.uniform(jax.random.key(1), (30, env.num_worlds, env.action_size), minval=-1, maxval=1)
        s = env.reset(jax.random.key(0))
        rewards = []
        for a in actions:
            s = env.step(s, a)
            rewards.append(s.reward)
        return np.asarray(s.obs), np.asarray(rewards)

    whole = envs.make("hopper_stand", 5, render=False, episode_steps=20, physics_impl="jax")
    monkeypatch.setattr(core, "LAPACK_PARALLEL_FLOPS", 2 * whole.task.model.nv ** 3)
    grouped = envs.make("hopper_stand", 5, render=False, episode_steps=20, physics_impl="jax")
    assert (whole.physics.world_group, grouped.physics.world_group) == (5, 2)
    for got, want in zip(episodes(grouped), episodes(whole)):  # 30 steps: a reset on the way
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("impl", ["warp", "jax"])
def test_quadruped_contact_flips_at_dm_control_reset_heights(impl):
    """dm_control raises the body in 1 cm steps until it touches nothing, so at its reset
    heights the contact test the search relies on finds no contact, and 1 cm lower it does."""
    task = envs.make_task("quadruped_walk")
    theirs = ref.reset_states(task.suite, 8)
    assert np.ptp(theirs[:, 2]) > 0.1  # orientations that need different heights
    physics = core.Physics(task, len(theirs), impl)
    touching = jax.jit(lambda q: physics.in_contact(physics.forward(physics.set_state(qpos=q))))
    lowered = theirs.copy()
    lowered[:, 2] -= quadruped.HEIGHT_STEP
    assert not np.asarray(touching(jnp.asarray(theirs, jnp.float32))).any()
    assert np.asarray(touching(jnp.asarray(lowered, jnp.float32))).all()


def test_quadruped_height_search_matches_dm_control():
    """Given dm_control's random orientations, the reset search lands on its heights."""
    task = envs.make_task("quadruped_walk")
    theirs = ref.reset_states(task.suite, 8)
    physics = core.Physics(task, len(theirs))  # Warp: the JAX search finds the same (contact test above)
    quat = jnp.asarray(theirs[:, 3:7], jnp.float32)
    ours = jax.jit(lambda q: quadruped.find_non_contacting_height(physics, q, task._root_qpos))(quat)
    np.testing.assert_allclose(np.asarray(ours.qpos[:, 2]), theirs[:, 2], atol=1e-5)


def test_rendering_needs_warp_physics():
    with pytest.raises(ValueError, match="physics_impl='warp'"):
        envs.make("cartpole_swingup", 2, render=True, physics_impl="jax")
    with pytest.raises(ValueError, match="Physics impl must be one of"):
        core.Physics(envs.make_task("cartpole_swingup"), 2, "c")


def test_warp_stays_quiet_at_the_solver_cap_and_warns_of_overflows():
    """finger.xml caps the solver at 200 iterations, where MuJoCo C stops silently; Warp
    printed a line per world that did. Overflowing buffers, which drop contacts, still warn."""
    overflow = core.mjw.OverflowType
    warn = core.Physics(envs.make_task("finger_spin"), 2, "warp").mx.opt._impl.warn_overflow  # pylint: disable=protected-access
    assert not warn & (overflow.ITERATIONS | overflow.LS_ITERATIONS)
    for kept in (overflow.NEFC, overflow.BROADPHASE, overflow.NARROWPHASE):
        assert warn & kept, kept


# A humanoid lying curled on the floor, from a rollout at full actuation (each actuator
# +-1, held 20 steps) in one Warp world: 34 of its geom pairs passed the broadphase there,
# 33 at these joint positions rounded to 3 decimals.
CROWDED_HUMANOID_QPOS = [
    -0.015, 0.060, 0.183, -0.378, 0.447, -0.607, -0.538, -0.800, -0.298, -0.637, -0.426, -1.055, -1.929, -2.802,
    -0.882, 0.882, -0.328, 0.630, -2.129, -2.571, 0.881, 0.886, 0.996, -0.255, 0.831, 1.492, -0.663, 0.851]


def test_warp_keeps_every_broadphase_pair_of_a_world_alone_in_its_buffer():
    """A LAIfO lane steps one world, whose share of the contact buffer no other world
    can make up for: Warp drops candidate pairs past naconmax, and the contacts they
    would have made, with nothing but a printed warning."""
    task = envs.make_task("humanoid_walk")
    physics = core.Physics(task, 1, "warp")
    qpos = jnp.asarray(CROWDED_HUMANOID_QPOS, jnp.float32)
    qpos = qpos.at[3:7].set(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))  # the quaternion, unit again after rounding
    d = jax.jit(physics.forward)(physics.set_state(qpos[None]))
    pairs = int(d._impl.ncollision[0])  # pylint: disable=protected-access
    assert pairs > task.contacts_per_world  # as crowded as meant: more pairs than the task's contact bound
    assert pairs <= physics.naconmax
    assert not np.asarray(d._impl.overflow).any()  # pylint: disable=protected-access
