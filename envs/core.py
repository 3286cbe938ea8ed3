"""Batched pixel DeepMind Control environments on MJX (MuJoCo Warp).

One `Env` steps N worlds of one task with one jitted function. Physics runs through
`mjx.step` with the Warp implementation; pixels come from MuJoCo Warp's batch ray
tracer (`mjx.refit_bvh` / `mjx.render`), so the whole step, render included, stays on
the device and inside `jax.jit` / `lax.scan`. An env that does not render can step
with MJX's JAX implementation instead (`physics_impl="jax"`): on a CPU, Warp's kernels
step these models 10-25x slower than it.

A `Task` supplies what differs between dm_control tasks: the model, the reset
distribution, the flat state observation and the reward. Each domain module
(`envs/cheetah.py`, ...) mirrors its dm_control original.
"""

import abc
import atexit
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx import mjxw_types
from mujoco.mjx.third_party import mujoco_warp as mjw

FRAME_SIZE = 84
FRAME_STACK = 3
EPISODE_STEPS = 1000
PHYSICS_IMPLS = ("warp", "jax")
# jaxlib's CPU LAPACK kernels split a batch of matrices over the intra-op thread pool once the
# batch's work passes ~2e5 flops (`ParallelBatchMap`), then block a pool thread until the chunks
# are done; two such kernels at once can leave no thread free to run them. MJX's JAX solver
# factors a [worlds, nv, nv] batch every step: on 2 cores, 100 quadruped worlds (nv 22) hung for
# good in two `lapack_spotrf` waits, 32 did not. So on a CPU the JAX implementation steps its
# worlds in groups below that size.
LAPACK_PARALLEL_FLOPS = 200_000


class Task(abc.ABC):
    """One dm_control task re-implemented in JAX.

    Subclasses set `name`, `n_substeps` (physics steps per control step, i.e.
    dm_control's control_timestep / physics timestep) and implement `initialize`,
    `observation` and `reward`. `observation` and `reward` see one world's `mjx.Data`
    (they are vmapped over worlds) after a full forward pass, as dm_control's task code
    sees `physics` after `mj_forward`; `initialize` sees the whole batch, with one key
    per world: a world's episode start depends on its own key only, not on how many
    worlds share its batch.
    """

    name: str
    suite: tuple[str, str]  # the dm_control (domain, task) this task mirrors
    n_substeps: int
    camera: int = 0
    # Upper bounds for MuJoCo Warp's preallocated buffers: contacts per world (the
    # contact buffer is shared by all worlds; Physics gives each world at least a slot
    # per collidable geom pair as well) and constraint rows per world (njmax).
    contacts_per_world: int = 16
    constraints_per_world: int = 64

    def __init__(self):
        self.model = self.build_model()

    def build_model(self) -> mujoco.MjModel:
        """The MuJoCo model, with options MJX lacks switched off."""
        return load_suite_model(self.suite[0])

    @abc.abstractmethod
    def initialize(self, physics: "Physics", keys: jax.Array) -> mjx.Data:
        """Episode-start states of every world, already forwarded. keys: [N], one per world."""

    @abc.abstractmethod
    def observation(self, data: mjx.Data) -> dict[str, jax.Array]:
        """dm_control's observation dict for one world, in dm_control's key order."""

    @abc.abstractmethod
    def reward(self, data: mjx.Data) -> jax.Array:
        """dm_control's reward for one world."""

    def flat_observation(self, data: mjx.Data) -> jax.Array:
        """The observation dict flattened in key order, as dm_control's flatten does."""
        parts = self.observation(data).values()
        return jnp.concatenate([jnp.ravel(p) for p in parts]).astype(jnp.float32)


def load_suite_model(domain: str, xml_filter: Callable[[str], str] | None = None) -> mujoco.MjModel:
    """Compile a dm_control suite model from the XML files of the installed package."""
    import importlib

    module = importlib.import_module(f"dm_control.suite.{domain}")
    xml, assets = module.get_model_and_assets()
    if isinstance(xml, bytes):
        xml = xml.decode()
    if xml_filter is not None:
        xml = xml_filter(xml)
    return mujoco.MjModel.from_xml_string(xml, assets)


def disable_energy(model: mujoco.MjModel) -> mujoco.MjModel:
    """MJX rejects mjENBL_ENERGY; it only fills diagnostics no task reads, so clear it."""
    model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    return model


def acceleration_sensor_mask(model: mujoco.MjModel) -> np.ndarray:
    """[nsensordata] bool: the entries of acceleration-stage sensors (touch, force,
    torque, accelerometer)."""
    mask = np.zeros(model.nsensordata, bool)
    for i in np.flatnonzero(model.sensor_needstage == mujoco.mjtStage.mjSTAGE_ACC):
        mask[model.sensor_adr[i]:model.sensor_adr[i] + model.sensor_dim[i]] = True
    return mask


def select_worlds(mask: jax.Array, new: mjx.Data, old: mjx.Data) -> mjx.Data:
    """Per-world `where(mask, new, old)` over a batched `Data`.

    Fields Warp shares across worlds (the contact and constraint buffers) are not
    per-world and are taken from `old`; the next forward pass rebuilds them. Every field
    of the JAX implementation's data is per-world.
    """
    shared = mjxw_types._BATCH_DIM["Data"] if new.impl == mjx.Impl.WARP else {}  # pylint: disable=protected-access

    def pick(path, n, o):
        field = mjx.tree_path_to_attr_str(path)
        if not shared.get(field, True):
            return o
        m = mask.reshape(mask.shape + (1,) * (n.ndim - mask.ndim))
        return jnp.where(m, n, o)

    return jax.tree_util.tree_map_with_path(pick, new, old)


def _finish_device_work():
    """Waits for the computations still in flight, while Python still runs their callbacks."""
    jax.block_until_ready(jax.live_arrays())


# A process that has stepped Warp physics (its kernels run as Python callbacks inside XLA's
# computations, mujoco.mjx.warp.ffi) could hang at exit for good, on a CPU, with steps still in
# flight when the script ended or raised: gdb found XLA's CPU client being destroyed in the
# interpreter's last garbage collection, waiting on a worker thread. Every such case tried
# exited once the work was waited for (tests/test_exit.py).
atexit.register(_finish_device_work)


class Physics:
    """The batched MJX model of one task: N worlds, stepped and forwarded together, by
    MuJoCo Warp (`impl="warp"`) or by MJX's JAX implementation (`impl="jax"`)."""

    def __init__(self, task: Task, num_worlds: int, impl: str = "warp"):
        if impl not in PHYSICS_IMPLS:
            raise ValueError(f"Physics impl must be one of {PHYSICS_IMPLS}, got {impl!r}.")
        self.model = task.model
        self.num_worlds = num_worlds
        self.impl = impl
        self.mx = mjx.put_model(self.model, impl=impl)
        if impl == "warp":
            self.mx = _quiet_solver_limits(self.mx)
        # Warp's broadphase writes its candidate pairs into the contact buffer and drops
        # those past naconmax, contacts with them: a slot per collidable geom pair in
        # every world means none is ever dropped, however crowded one world gets (a
        # LAIfO lane of one world shares its buffer with no other; a humanoid flailing
        # at full actuation reached 34 candidate pairs in one world).
        pairs = self.mx._impl.nxn_geom_pair_filtered.shape[0] if impl == "warp" else 0  # pylint: disable=protected-access
        self.naconmax = num_worlds * max(task.contacts_per_world, pairs)
        self.njmax = task.constraints_per_world
        self.world_group = num_worlds  # worlds one vmapped call of the physics steps at once
        if impl == "jax" and jax.default_backend() == "cpu":
            self.world_group = max(1, min(num_worlds, LAPACK_PARALLEL_FLOPS // self.model.nv ** 3))

    def blank(self) -> mjx.Data:
        """Fresh batched data at the model's default state (not forwarded)."""
        # only Warp preallocates contact and constraint buffers
        sizes = dict(naconmax=self.naconmax, njmax=self.njmax) if self.impl == "warp" else {}
        make = lambda _: mjx.make_data(self.model, impl=self.impl, **sizes)
        return jax.vmap(make)(jnp.arange(self.num_worlds))

    def set_state(self, qpos=None, qvel=None, act=None) -> mjx.Data:
        """Fresh batched data with the given joint state (not forwarded)."""
        d = self.blank()
        updates = {k: v for k, v in (("qpos", qpos), ("qvel", qvel), ("act", act)) if v is not None}
        return d.replace(**updates)

    def randomized_joints(self, keys: jax.Array) -> mjx.Data:
        """Fresh data, each world's joints drawn by dm_control's
        `randomize_limited_and_rotational_joints` from its key ([N] keys), at rest (not
        forwarded)."""
        qpos = jax.vmap(lambda k: randomize_limited_and_rotational_joints(self.model, k))(keys)
        return self.set_state(qpos=qpos)

    def per_world(self, f: Callable[[mjx.Data], mjx.Data], d: mjx.Data) -> mjx.Data:
        """`f` of one world's data, vmapped over the worlds in `world_group`-sized groups that
        run one after another (a single group unless the JAX implementation runs on a CPU)."""
        vf = jax.vmap(f)
        n = self.num_worlds
        if self.world_group >= n:
            return vf(d)
        groups = -(-n // self.world_group)
        size = -(-n // groups)  # equal groups, one compiled body
        pad = groups * size - n  # copies of the first worlds fill the last group, dropped after

        def split(a):
            a = jnp.concatenate([a, a[:pad]]) if pad else a
            return a.reshape((groups, size) + a.shape[1:])  # explicit sizes: some fields are empty

        out = jax.lax.map(vf, jax.tree.map(split, d))
        return jax.tree.map(lambda a: a.reshape((groups * size,) + a.shape[2:])[:n], out)

    def forward(self, d: mjx.Data) -> mjx.Data:
        return self.per_world(lambda x: mjx.forward(self.mx, x), d)

    def step(self, d: mjx.Data, n: int = 1) -> mjx.Data:
        one = lambda _, x: self.per_world(lambda w: mjx.step(self.mx, w), x)
        return jax.lax.fori_loop(0, n, one, d) if n > 1 else one(0, d)

    def in_contact(self, d: mjx.Data) -> jax.Array:
        """[N] bool: the world has at least one active contact (dm_control's `ncon > 0`)."""
        impl = d._impl  # pylint: disable=protected-access
        if self.impl == "jax":  # a slot per candidate pair, in contact within its margin
            return jnp.any(impl.contact.dist < impl.contact.includemargin, axis=-1)
        active = jnp.arange(impl.contact__worldid.shape[0]) < impl.nacon[0]
        counts = jnp.zeros(self.num_worlds, jnp.int32).at[impl.contact__worldid].add(active.astype(jnp.int32))
        return counts > 0

    def sample_without_contact(self, keys: jax.Array, propose: Callable[[jax.Array], mjx.Data],
                               max_tries: int = 100) -> mjx.Data:
        """Rejection sampling as dm_control's `while penetrating:` resets do.

        `propose(keys)` returns unforwarded batched data from [N] keys; each world keeps
        its first contact-free proposal, drawn from its own key's stream. After
        `max_tries` rounds a world keeps its last proposal (dm_control would loop on; the
        tasks here accept within a few tries).
        """
        keys, sub = split_per_world(keys)
        first = self.forward(propose(sub))

        def cond(carry):
            _, ok, _, i = carry
            return (~jnp.all(ok)) & (i < max_tries)

        def body(carry):
            d, ok, k, i = carry
            k, sub = split_per_world(k)
            cand = self.forward(propose(sub))
            take = ~ok
            d = select_worlds(take, cand, d)
            ok = ok | ~self.in_contact(cand)
            return self.forward(d), ok, k, i + 1

        d, _, _, _ = jax.lax.while_loop(cond, body, (first, ~self.in_contact(first), keys, 0))
        return d


@struct.dataclass
class EnvState:
    """State of N worlds. Per-world fields have a leading axis of size N."""

    data: mjx.Data
    obs: jax.Array  # [N, obs_dim] state observation to act on (of the new episode after a reset)
    pixels: jax.Array  # [N, 84, 84, 3*stack] uint8 frame stack to act on, oldest frame first
    reward: jax.Array  # [N] reward of the step just taken
    done: jax.Array  # [N] the step just taken ended its episode (time limit or physics NaN)
    nan: jax.Array  # [N] the step just taken produced a NaN in the physics (implies done)
    last_obs: jax.Array  # [N, obs_dim] observation the step just taken ended in (before any reset)
    last_frame: jax.Array  # [N, 84, 84, 3] frame the step just taken ended in (before any reset)
    last_qpos: jax.Array  # [N, nq] joint positions that frame shows: `render_positions` draws it again
    step_count: jax.Array  # [N] steps taken in the current episode
    nan_count: jax.Array  # [N] physics NaNs hit so far
    key: jax.Array  # [N] each world's key: its episode starts come from it alone


class Env:
    """N worlds of one task, stepped by one jitted function.

    `reset(key) -> EnvState` and `step(state, action) -> EnvState` are pure and
    jittable. An episode lasts `episode_steps` control steps (discount 1, truncation
    at the limit); a world whose episode ends is reset inside `step`, its NaN physics
    too (counted in `nan_count`, never propagated). dm_control tasks have no early
    termination, so all worlds reach the time limit together and the reset branch runs
    once per episode.

    The batch size `num_worlds` is fixed when the env is made: MuJoCo Warp's render
    context and contact buffer are allocated for exactly that many worlds, so `step`
    cannot be vmapped over an extra axis; batch more worlds instead.

    With `render=False` no render context is made and `pixels`/`last_frame` are empty
    (for state-based agents and experts). `physics_impl` picks MJX's implementation,
    "warp" or "jax" (rendering needs "warp").

    `devices`: the env is one shard of a `shard_map` over mesh axis `axis_name` of these
    JAX devices, each running `num_worlds` worlds of its own. A Warp render context's
    buffers belong to one device, so each device renders with a context of its own
    (picked by its index on the axis): on a CPU, all XLA host devices are Warp's one CPU
    device and would otherwise overwrite each other's frames.
    """

    def __init__(self, task: Task, num_worlds: int, render: bool = True,
                 frame_size: int = FRAME_SIZE, frame_stack: int = FRAME_STACK,
                 episode_steps: int = EPISODE_STEPS, devices=None, axis_name: str = "lanes",
                 physics_impl: str = "warp"):
        if num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}.")
        if render and physics_impl != "warp":
            raise ValueError(f"Rendering needs MuJoCo Warp's data: pass physics_impl='warp' "
                             f"(or render=False), not {physics_impl!r}.")
        self.task = task
        self.num_worlds = num_worlds
        self.frame_size = frame_size
        self.frame_stack = frame_stack
        self.episode_steps = episode_steps
        self.physics = Physics(task, num_worlds, physics_impl)
        model = task.model
        self.action_size = model.nu
        self.ctrl_low = jnp.asarray(model.actuator_ctrlrange[:, 0], jnp.float32)
        self.ctrl_high = jnp.asarray(model.actuator_ctrlrange[:, 1], jnp.float32)
        self._acc_sensors = jnp.asarray(acceleration_sensor_mask(model))
        self.observation_size = int(jax.eval_shape(
            lambda: self._observe(self.physics.blank())).shape[-1])
        self.axis_name = axis_name
        self.render_contexts = []  # one per device
        if render:
            has_skybox = any(model.tex_type[i] == mujoco.mjtTexture.mjTEXTURE_SKYBOX for i in range(model.ntex))
            for device in devices or [None]:
                self.render_contexts.append(mjx.create_render_context(
                    mjm=model, nworld=num_worlds, devices=[_warp_device(device)], cam_res=(frame_size, frame_size),
                    render_rgb=True, render_depth=False, use_textures=True, use_shadows=False,
                    cam_active=[task.camera], render_skybox=has_skybox))

    @property
    def name(self) -> str:
        return self.task.name

    def _observe(self, d: mjx.Data) -> jax.Array:
        return jax.vmap(self.task.flat_observation)(d)

    def render(self, d: mjx.Data) -> tuple[jax.Array, mjx.Data]:
        """[N, H, W, 3] uint8 frames from the task's camera, and the data to keep."""
        n = self.num_worlds
        if not self.render_contexts:
            return jnp.zeros((n, 0, 0, 3), jnp.uint8), d
        if len(self.render_contexts) == 1:
            return self._render_with(self.render_contexts[0], d)
        branches = [functools.partial(self._render_with, rc) for rc in self.render_contexts]
        return jax.lax.switch(jax.lax.axis_index(self.axis_name), branches, d)

    def _render_with(self, render_context, d: mjx.Data) -> tuple[jax.Array, mjx.Data]:
        n, s = self.num_worlds, self.frame_size
        rc = render_context.pytree()
        d = mjx.refit_bvh(self.physics.mx, d, rc)
        packed, _, d = mjx.render(self.physics.mx, d, rc)
        packed = packed[:, : s * s]  # one active camera: its pixels come first
        # Warp packs pixels as ABGR uint32; unpack straight to uint8 RGB.
        rgb = jnp.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=-1)
        return rgb.astype(jnp.uint8).reshape(n, s, s, 3), d

    @functools.partial(jax.jit, static_argnums=0)
    def render_positions(self, qpos: jax.Array) -> jax.Array:
        """[N, H, W, 3] frames of the worlds posed at joint positions `qpos` [N, nq]: the
        frames `render` drew of the states they came from. A frame depends on positions
        alone (body, camera and light poses are kinematics; no task here moves model
        elements per episode), so a replay can keep positions and draw its frames again."""
        d = self.physics.forward(self.physics.set_state(qpos=qpos))
        return self.render(d)[0]

    def _repeat(self, frame: jax.Array) -> jax.Array:
        return jnp.concatenate([frame] * self.frame_stack, axis=-1)

    @functools.partial(jax.jit, static_argnums=0)
    def reset(self, key: jax.Array) -> EnvState:
        """Fresh episodes. key: one key (split into one per world) or [N] per-world keys."""
        n = self.num_worlds
        keys = jax.random.split(key, n) if key.ndim == 0 else key
        if keys.shape != (n,):
            raise ValueError(f"Env.reset: need one key or {n} per-world keys, got shape {key.shape}.")
        key, sub = split_per_world(keys)
        d = self.task.initialize(self.physics, sub)
        frame, d = self.render(d)
        obs = self._observe(d)
        return EnvState(
            data=d, obs=obs, pixels=self._repeat(frame), reward=jnp.zeros(n, jnp.float32),
            done=jnp.zeros(n, bool), nan=jnp.zeros(n, bool), last_obs=obs, last_frame=frame,
            last_qpos=d.qpos, step_count=jnp.zeros(n, jnp.int32), nan_count=jnp.zeros(n, jnp.int32), key=key)

    @functools.partial(jax.jit, static_argnums=0)
    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        phys = self.physics
        action = jnp.clip(action.astype(jnp.float32), self.ctrl_low, self.ctrl_high)
        before = state.data.replace(ctrl=action)
        stepped = phys.step(before, self.task.n_substeps)
        d = phys.forward(stepped)
        # dm_control's step ends with mj_step1: position and velocity sensors are
        # refreshed at the new state, acceleration-stage ones keep the values of the
        # last substep (computed before its integration), which is what mjx.step left.
        d = d.replace(sensordata=jnp.where(self._acc_sensors, stepped.sensordata, d.sensordata))
        finite = lambda x: jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=-1)
        nan = ~(finite(d.qpos) & finite(d.qvel) & finite(d.qacc))
        # A diverged world keeps its pre-step data until its reset below, so no NaN
        # reaches the renderer; its transition ends in its last finite observation.
        d = select_worlds(nan, before, d)
        reward = jnp.where(nan, 0.0, jax.vmap(self.task.reward)(d)).astype(jnp.float32)
        last_obs = jnp.where(nan[:, None], state.obs, self._observe(d))
        last_frame, d = self.render(d)
        last_frame = jnp.where(nan[:, None, None, None], state.pixels[..., -3:], last_frame)
        step_count = state.step_count + 1
        done = (step_count >= self.episode_steps) | nan
        pixels = jnp.concatenate([state.pixels[..., 3:], last_frame], axis=-1)
        stepped = state.replace(
            data=d, obs=last_obs, pixels=pixels, reward=reward, done=done, nan=nan,
            last_obs=last_obs, last_frame=last_frame, last_qpos=d.qpos, step_count=step_count,
            nan_count=state.nan_count + nan.astype(jnp.int32))
        return jax.lax.cond(jnp.any(done), self._reset_done, lambda s: s, stepped)

    def _reset_done(self, s: EnvState) -> EnvState:
        key, sub = split_per_world(s.key)
        fresh = self.task.initialize(self.physics, sub)
        d = select_worlds(s.done, fresh, s.data)
        frame, d = self.render(d)
        w = s.done[:, None]
        return s.replace(
            data=d, key=jnp.where(s.done, key, s.key),  # only the worlds that reset draw
            obs=jnp.where(w, self._observe(d), s.obs),
            pixels=jnp.where(w[..., None, None], self._repeat(frame), s.pixels),
            step_count=jnp.where(s.done, 0, s.step_count))


def _quiet_solver_limits(mx: mjx.Model) -> mjx.Model:
    """Warp's model without its per-step print when the solver stops at its iteration cap.

    The caps are the model's own settings (finger.xml sets `iterations="200"`; the line
    search's `ls_iterations` likewise), and MuJoCo C stops there silently. Warp printed a
    warning each time a world did: on finger_spin, about 500 lines in 20 minutes, half of a
    run's log (H200, 2026-12-24). Warnings of overflowing buffers (contacts, constraints),
    which mean dropped contacts, are kept.
    """
    limits = mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS
    option = mx.opt._impl  # pylint: disable=protected-access
    return mx.replace(opt=mx.opt.replace(_impl=option.replace(warn_overflow=option.warn_overflow & ~limits)))


def _warp_device(device) -> str | None:
    """The Warp device of a JAX device (None: Warp's default)."""
    if device is None or device.platform == "cpu":
        return None
    return f"cuda:{device.id}"  # on one host, JAX's and Warp's CUDA ordinals agree


def split_per_world(keys: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[N] keys -> ([N] next keys, [N] subkeys): each world's stream on its own."""
    pairs = jax.vmap(jax.random.split)(keys)
    return pairs[:, 0], pairs[:, 1]


def randomize_limited_and_rotational_joints(model: mujoco.MjModel, key: jax.Array,
                                            qpos: jax.Array | None = None) -> jax.Array:
    """JAX version of dm_control's `randomizers.randomize_limited_and_rotational_joints`.

    Limited hinges and slides: uniform in range; unlimited hinges: uniform in [-pi, pi];
    ball joints: uniform on the 3-sphere (limited ones within their angle); free joints:
    orientation from a normalised `rand(4)` (dm_control's choice), position untouched.
    Returns one world's qpos.
    """
    qpos = jnp.asarray(model.qpos0 if qpos is None else qpos, jnp.float32)
    keys = jax.random.split(key, max(model.njnt, 1))
    for j in range(model.njnt):
        # as the enum: `in` compares from the enum's side, where a NumPy int never equals it
        adr, jtype = model.jnt_qposadr[j], mujoco.mjtJoint(model.jnt_type[j])
        lo, hi = model.jnt_range[j]
        k = keys[j]
        if model.jnt_limited[j]:
            if jtype in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                qpos = qpos.at[adr].set(jax.random.uniform(k, (), minval=lo, maxval=hi))
            elif jtype == mujoco.mjtJoint.mjJNT_BALL:
                ka, kb = jax.random.split(k)
                axis = jax.random.normal(ka, (3,))
                axis = axis / jnp.linalg.norm(axis)
                angle = jax.random.uniform(kb, ()) * hi
                quat = jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])
                qpos = qpos.at[adr:adr + 4].set(quat)
        elif jtype == mujoco.mjtJoint.mjJNT_HINGE:
            qpos = qpos.at[adr].set(jax.random.uniform(k, (), minval=-np.pi, maxval=np.pi))
        elif jtype == mujoco.mjtJoint.mjJNT_BALL:
            quat = jax.random.normal(k, (4,))
            qpos = qpos.at[adr:adr + 4].set(quat / jnp.linalg.norm(quat))
        elif jtype == mujoco.mjtJoint.mjJNT_FREE:
            quat = jax.random.uniform(k, (4,))
            qpos = qpos.at[adr + 3:adr + 7].set(quat / jnp.linalg.norm(quat))
    return qpos
