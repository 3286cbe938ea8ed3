"""Behaviour cloning: the loss falls on a fixed batch, only encoder and actor learn, and a
tiny run through train.py gives finite metrics and a saved policy."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train
from laifo_jax import bc
from laifo_jax.config import Config
from laifo_jax.replay import ExpertTransition
from tests.test_train import TASK, TINY, expert_file  # noqa: F401  (fixture)

A = 2


def tiny_state():
    cfg = Config(algo="bc", frame_size=16, feature_dim=8, hidden_dim=32, batch_size=8, lr=1e-3,
                 augment=False)  # a fixed batch to fit: no random shifts
    return cfg, bc.init(cfg, jax.random.key(0), cfg.obs_shape, A)


def test_bc_loss_falls_on_a_fixed_batch_and_only_encoder_and_actor_learn():
    _, state = tiny_state()
    k1, k2 = jax.random.split(jax.random.key(1))
    batch = ExpertTransition(
        obs=jax.random.randint(k1, (8, 16, 16, 9), 0, 256).astype(jnp.uint8), next_obs=None,
        action=jax.random.uniform(k2, (8, A), minval=-0.8, maxval=0.8))
    step = jax.jit(bc.bc_step)
    before = state
    losses = []
    for i in range(100):
        state, m = step(state, batch, jax.random.key(100 + i))
        losses.append(float(m["bc_loss"]))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    changed = lambda a, b: any(bool(jnp.any(x != y)) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                                      jax.tree_util.tree_leaves(b)))
    assert changed(before.agent.encoder, state.agent.encoder) and changed(before.agent.actor, state.agent.actor)
    for name in ("critic", "critic_target", "discriminator"):
        assert not changed(getattr(before.agent, name), getattr(state.agent, name)), name
    # the acting actor is the Polyak average: between the initial and the trained actor
    first = jax.tree_util.tree_leaves(before.agent.actor)[0]
    avg, now = jax.tree_util.tree_leaves(state.actor_average)[0], jax.tree_util.tree_leaves(state.agent.actor)[0]
    assert float(jnp.abs(avg - first).max()) < float(jnp.abs(now - first).max())
    assert bc.policy(state).actor is state.actor_average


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
    assert len(last) == 2 and all(np.isfinite(float(r["bc_loss"])) and np.isfinite(float(r["eval_return"]))
                                  for r in last)
    assert (out / "policies" / "lane1_latest.npz").exists()
