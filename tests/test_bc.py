"""Behaviour cloning: the loss falls on a fixed batch, only encoder and actor learn, the target
actor follows and acts, and a tiny run through train.py gives finite metrics and a saved policy."""

import csv
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train
from laifo_jax import agent as agent_lib
from laifo_jax import bc, loop
from laifo_jax.augment import random_shift
from laifo_jax.config import Config, upgrade_config_dict
from laifo_jax.distributions import truncated_normal_sample
from laifo_jax.policy import load_policy
from laifo_jax.replay import ExpertTransition, create_expert
from tests.test_train import TASK, TINY, expert_file  # noqa: F401  (fixture)

A = 2


def tiny_state(**overrides):
    """A tiny BC agent, unshifted unless `augment=True` is passed: its steps can be checked by hand."""
    cfg = Config(algo="bc", frame_size=16, feature_dim=8, hidden_dim=32, batch_size=8, lr=1e-3,
                 **{"augment": False, **overrides})
    return cfg, agent_lib.init(cfg, jax.random.key(0), cfg.obs_shape, A)


def fixed_batch():
    k1, k2 = jax.random.split(jax.random.key(1))
    return ExpertTransition(
        obs=jax.random.randint(k1, (8, 16, 16, 9), 0, 256).astype(jnp.uint8), next_obs=None,
        action=jax.random.uniform(k2, (8, A), minval=-0.8, maxval=0.8))


def fit(state, batch, steps=100):
    """`steps` BC steps on one batch: (final state, action MSE per step, BC loss per step)."""
    step = jax.jit(bc.bc_step)
    mse, loss = [], []
    for i in range(steps):
        state, m = step(state, batch, jax.random.key(100 + i))
        mse.append(float(m["action_mse"]))
        loss.append(float(m["bc_loss"]))
    return state, mse, loss


def test_bc_loss_falls_on_a_fixed_batch_and_only_encoder_and_actor_learn():
    _, before = tiny_state()
    state, mse, loss = fit(before, fixed_batch())
    assert np.mean(mse[-5:]) < 0.5 * np.mean(mse[:5])
    # the loss is of a noisy action: once the mean fits, it stays near the noise's variance, STD^2
    assert np.mean(loss[-20:]) > np.mean(mse[-20:]) and np.mean(loss[-20:]) < 2 * bc.STD ** 2
    changed = lambda a, b: any(bool(jnp.any(x != y)) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                                      jax.tree_util.tree_leaves(b)))
    assert changed(before.encoder, state.encoder) and changed(before.actor, state.actor)
    for name in ("critic", "critic_target", "discriminator"):
        assert not changed(getattr(before, name), getattr(state, name)), name


def test_bc_loss_is_the_squared_error_of_the_actor_s_clipped_sample():
    # the reference's BcAgent: mse(actor(z).sample(clip=stddev_clip), expert action), std 0.1
    cfg, state = tiny_state()
    batch, key = fixed_batch(), jax.random.key(5)
    _, m = bc.bc_step(state, batch, key)
    nets = state.networks
    mu = nets.actor.apply(state.actor, nets.encoder.apply(state.encoder, batch.obs))
    action = truncated_normal_sample(jax.random.split(key)[1], mu, bc.STD, clip=cfg.stddev_clip)
    np.testing.assert_allclose(m["bc_loss"], jnp.mean((action - batch.action) ** 2), rtol=1e-6)
    np.testing.assert_allclose(m["action_mse"], jnp.mean((mu - batch.action) ** 2), rtol=1e-6)
    _, other = bc.bc_step(state, batch, jax.random.key(6))
    assert other["bc_loss"] != m["bc_loss"] and other["action_mse"] == m["action_mse"]  # noise, not shifts


def test_bc_nll_objective_is_the_scaled_squared_error_of_the_mean():
    # bc_objective="nll" (our BC before 2026-12-23): under N(mu, STD^2) the NLL is the MSE scaled by
    # 1 / (2 STD^2), plus a constant, per action dim; it has no noise
    cfg, state = tiny_state()
    state = state.replace(config=cfg.replace(bc_objective="nll"))
    _, m = bc.bc_step(state, fixed_batch(), jax.random.key(1))
    _, m2 = bc.bc_step(state, fixed_batch(), jax.random.key(2))
    const = A * (np.log(bc.STD) + 0.5 * np.log(2 * np.pi))
    np.testing.assert_allclose(m["bc_loss"], A * m["action_mse"] / (2 * bc.STD ** 2) + const, rtol=1e-5)
    assert m2["bc_loss"] == m["bc_loss"]
    with pytest.raises(ValueError, match="bc_objective"):
        Config(algo="bc", bc_objective="mse")


def test_bc_target_actor_follows_the_actor_and_is_the_one_that_acts():
    cfg, state = tiny_state()
    tau = cfg.actor_target_tau
    assert tau == 0.01
    after, _ = bc.bc_step(state, fixed_batch(), jax.random.key(1))
    for t, a, old in zip(*(jax.tree_util.tree_leaves(x) for x in (after.extra["actor_target"], after.actor,
                                                                  state.actor))):
        np.testing.assert_allclose(t, tau * a + (1 - tau) * old, rtol=1e-5, atol=1e-7)
    assert bc.acting(after).actor is after.extra["actor_target"]
    online, _ = bc.bc_step(state.replace(config=cfg.replace(actor_target_tau=1.0)), fixed_batch(), jax.random.key(1))
    for t, a in zip(jax.tree_util.tree_leaves(online.extra["actor_target"]), jax.tree_util.tree_leaves(online.actor)):
        np.testing.assert_array_equal(t, a)


def test_bc_train_evaluates_and_hands_on_the_target_actor():
    # the evaluations and the saved policies (on_eval) see the target actor, not the online one
    cfg, _ = tiny_state()
    cfg = cfg.replace(bc_steps=4)
    frames = jax.random.randint(jax.random.key(2), (2, 9, 16, 16, 3), 0, 256).astype(jnp.uint8)
    expert = create_expert(frames, jax.random.uniform(jax.random.key(3), (2, 8, A), minval=-0.8, maxval=0.8))
    seen = []
    trainer = types.SimpleNamespace(obs_shape=cfg.obs_shape, action_dim=A, lane_updates="vmap",
                                    evaluate=lambda s, key: loop.Evaluation(jnp.zeros((1, 2)), jnp.zeros((1,))))
    final, history = bc.train(cfg, trainer, expert, jax.random.key(0), [{"seed": 0}],
                              on_eval=lambda s, step, returns: seen.append((step, s)))
    assert [h["frame"] for h in history] == [0, 1, 2, 3, 4] and [step for step, _ in seen] == [0, 1, 2, 3, 4]
    last = seen[-1][1]
    for x, y in zip(jax.tree_util.tree_leaves(last.actor), jax.tree_util.tree_leaves(final.extra["actor_target"])):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(last.actor),
                                                         jax.tree_util.tree_leaves(final.actor)))


def test_bc_step_with_shifts_clones_the_key_s_shifted_stacks():
    # Config.augment (the paper's default), as the reference's BcAgent: the step is the unshifted one
    # on the stacks shifted by the key's offsets (its first half; the action noise draws from the second).
    assert Config(algo="bc").augment and Config(algo="bc").aug_pad == 4
    cfg, state = tiny_state(augment=True)
    batch = fixed_batch()
    key = jax.random.key(1)
    shifted, m = bc.bc_step(state, batch, key)
    unshifted = state.replace(config=cfg.replace(augment=False))
    by_hand, m_hand = bc.bc_step(unshifted, batch._replace(obs=random_shift(jax.random.split(key)[0], batch.obs, 4)),
                                 key)
    for x, y in zip(jax.tree_util.tree_leaves((shifted, m)), jax.tree_util.tree_leaves((by_hand, m_hand))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    other, _ = bc.bc_step(state, batch, jax.random.key(2))
    assert any(not np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(other.actor), jax.tree_util.tree_leaves(shifted.actor)))


def test_records_from_before_bc_followed_the_reference_read_as_what_they_ran():
    # BC then shifted only with bc_augment, acted with its online actor (tau 1) and descended the NLL
    old = {**vars(Config(algo="bc")), "bc_augment": True}
    del old["actor_target_tau"], old["bc_objective"]
    assert upgrade_config_dict(old) == vars(Config(algo="bc", augment=True, actor_target_tau=1.0, bc_objective="nll"))
    assert Config.from_record(old) == Config(algo="bc", augment=True, actor_target_tau=1.0, bc_objective="nll")
    assert upgrade_config_dict({**old, "bc_augment": False})["augment"] is False
    unshifted = {k: v for k, v in old.items() if k != "bc_augment"}  # before bc_augment existed
    assert upgrade_config_dict(unshifted)["augment"] is False
    laifo = {**vars(Config(algo="laifo")), "bc_augment": False}
    del laifo["actor_target_tau"], laifo["bc_objective"]
    assert Config.from_record(laifo) == Config(algo="laifo")
    today = vars(Config(algo="bc"))
    assert upgrade_config_dict(today) == today
    with pytest.raises(ValueError, match="aug_pad"):  # shifts of 0 pixels would silently be none
        Config(algo="bc", aug_pad=0)


def test_bc_lanes_mapped_match_lanes_vmapped():
    # BC runs its lanes as the trainer's updates do; lax.map (pixels' default) and vmap agree.
    _, state = tiny_state()
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), state)
    b = fixed_batch()
    batches = ExpertTransition(obs=jnp.stack([b.obs, b.obs[::-1]]), next_obs=None,
                               action=jnp.stack([b.action, -b.action]))
    keys = jax.random.split(jax.random.key(3), 2)
    mapped, m_map = jax.jit(loop.over_lanes(bc.bc_step, "map"))(states, batches, keys)
    vmapped, m_vmap = jax.jit(loop.over_lanes(bc.bc_step, "vmap"))(states, batches, keys)
    assert m_map["bc_loss"].shape == (2,) and m_map["bc_loss"][0] != m_map["bc_loss"][1]
    for x, y in zip(jax.tree_util.tree_leaves((mapped, m_map)), jax.tree_util.tree_leaves((vmapped, m_vmap))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_bc_needs_expert_actions():
    _, state = tiny_state()
    batch = ExpertTransition(obs=jnp.zeros((8, 16, 16, 9), jnp.uint8), next_obs=None, action=None)
    with pytest.raises(ValueError, match="needs expert actions"):
        bc.bc_step(state, batch, jax.random.key(0))


def test_tiny_bc_run_through_train_py(tmp_path, expert_file):  # noqa: F811
    out = tmp_path / "bc"
    train.main(["--env", TASK, "--algo", "bc", "--num-seeds", "2", "--bc-steps", "20", "--expert", str(expert_file),
                "--out-dir", str(out), *TINY,
                "--replay-capacity", "100000000000"])  # BC has no replay: a capacity no device fits is no error
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert sorted({int(r["frame"]) for r in rows}) == list(range(0, 21, 2))
    last = [r for r in rows if r["frame"] == "20"]
    assert len(last) == 2 and all(np.isfinite(float(r[name])) for r in last
                                  for name in ("bc_loss", "action_mse", "eval_return"))
    assert (out / "policies" / "lane1_latest.npz").exists()


def test_bc_on_states_clones_from_the_flat_states():
    # --algo bc_states: the identity encoder, so only the actor learns, from states, not stacks.
    cfg = Config.for_states(TASK, algo="bc", hidden_dim=32, batch_size=8, lr=1e-3)
    state = agent_lib.init(cfg, jax.random.key(0), (5,), A)
    assert not jax.tree_util.tree_leaves(state.encoder)  # nothing to learn before the actor
    k1, k2 = jax.random.split(jax.random.key(1))
    batch = ExpertTransition(obs=jax.random.normal(k1, (8, 5)), next_obs=None,
                             action=jax.random.uniform(k2, (8, A), minval=-0.8, maxval=0.8))
    _, mse, _ = fit(state, batch)
    assert np.mean(mse[-5:]) < 0.5 * np.mean(mse[:5])
    with pytest.raises(ValueError, match="PatchAIL's discriminator sees pixel patches"):
        Config.for_states(TASK, algo="patchail")


def test_tiny_bc_on_states_run_through_train_py(tmp_path, expert_file):  # noqa: F811
    out = tmp_path / "bc_states"
    train.main(["--env", TASK, "--algo", "bc_states", "--physics", "jax", "--bc-steps", "10",
                "--expert", str(expert_file), "--out-dir", str(out), *TINY])
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert sorted({int(r["frame"]) for r in rows}) == list(range(0, 11))
    assert all(np.isfinite(float(r["eval_return"])) for r in rows)
    policy = load_policy(out / "policies" / "lane0_latest.npz")
    assert policy.meta["obs_shape"] == [5]  # cartpole's flat state, not a frame stack
