"""Lanes split over several devices (laifo_jax/loop.py, `Trainer(num_devices=D)`).

The CPU stands in for a multi-GPU host: a subprocess starts JAX with
XLA_FLAGS=--xla_force_host_platform_device_count=4 and trains 4 LAIfO lanes from pixels
once on one device (vmapped), once on one device with the lanes' updates one after the
other (`lane_updates="map"`) and sharded over 4 devices both ways (one lane, its worlds
and its renderer per device). All must end with the same parameters, metrics and returns.
"""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import laifo_jax as lj
from laifo_jax import loop
from tests.test_train import expert_file  # noqa: F401  (the fixture: 2 random 30-step episodes)

TASK = "cartpole_swingup"
CONFIG = dict(frame_size=32, batch_size=8, hidden_dim=32, feature_dim=8, replay_capacity=400, seed_frames=40,
              num_expl_steps=20, num_worlds=2, episode_steps=30, num_eval_episodes=2, num_expert_episodes=2)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _floats(tree):
    return [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(jax.device_get(tree))
            if np.issubdtype(np.asarray(x).dtype, np.floating)]


def _assert_same_run(a, b) -> None:
    """Two (TrainState, StepLog, returns, action_at_bound) runs: same parameters, metrics and evaluations."""
    (ts_a, log_a, *eval_a), (ts_b, log_b, *eval_b) = a, b
    for x, y in zip(_floats(ts_a.agent), _floats(ts_b.agent)):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    for name in log_a.metrics:
        np.testing.assert_allclose(log_a.metrics[name], log_b.metrics[name], rtol=1e-4, atol=1e-5, err_msg=name)
    for x, y in zip(eval_a, eval_b):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)


def compare_one_and_four_devices(expert_path: str) -> None:
    """Run in a process that sees 4 devices: 4 lanes vmapped on one vs mapped on one vs
    sharded over 4 (vmapped and mapped)."""
    assert len(jax.devices()) == 4, jax.devices()
    cfg = lj.Config.for_task(TASK, **CONFIG)
    expert = loop.load_expert_buffer(cfg, expert_path)
    keys, hparams = loop.lane_keys_and_hparams(jax.random.key(3), loop.lanes(4))
    runs = {}
    for d, lane_updates in ((1, "vmap"), (1, "map"), (4, "vmap"), (4, "map")):  # (D, map): pixels' default
        trainer = loop.Trainer(cfg, 4, num_devices=d, lane_updates=lane_updates)
        ts = trainer.init(keys, hparams)
        ts, log = trainer.train_chunk(ts, expert, 30)  # 60 frames per lane
        evaluation = trainer.evaluate(ts.agent, jax.random.key(4))
        runs[d, lane_updates] = (ts, jax.device_get(log), np.asarray(evaluation.returns),
                                 np.asarray(evaluation.action_at_bound))
    (one, log1, *_), (four, *_) = runs[1, "vmap"], runs[4, "vmap"]
    leaf = jax.tree_util.tree_leaves(four.agent)[0]
    assert len(leaf.sharding.device_set) == 4 and leaf.addressable_shards[0].data.shape[0] == 1
    assert jax.tree_util.tree_leaves(four.env)[0].shape[0] == 4  # each device's own worlds
    assert np.asarray(log1.updated).sum() == 11  # after frames 40, 42, ..., 60
    np.testing.assert_array_equal(np.asarray(one.replay.frames), np.asarray(four.replay.frames))
    _assert_same_run(runs[1, "vmap"], runs[4, "vmap"])
    _assert_same_run(runs[1, "vmap"], runs[1, "map"])
    _assert_same_run(runs[1, "vmap"], runs[4, "map"])
    print("sharded and mapped runs equal the vmapped run")


def test_four_sharded_lanes_equal_four_vmapped_lanes(expert_file):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    code = f"import tests.test_sharding as t; t.compare_one_and_four_devices({str(expert_file)!r})"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-6000:]
    assert "sharded and mapped runs equal the vmapped run" in done.stdout


def test_lanes_must_split_evenly_over_the_devices():
    cfg = lj.Config.for_task(TASK, **CONFIG)
    with pytest.raises(ValueError, match="JAX sees 1 local device"):
        loop.Trainer(cfg, 4, num_devices=2)
    with pytest.raises(ValueError, match="use one of vmap, map"):
        loop.Trainer(cfg, 4, lane_updates="scan")
    assert loop.default_num_devices(3) == 1  # this process sees one device
    # lax.map for agents with convolutions, vmap for the MLP-only state agents (BENCHMARKS.md)
    assert loop.default_lane_updates(cfg) == "map"
    assert loop.default_lane_updates(cfg.replace(observation="states", augment=False, frame_stack=1)) == "vmap"


def test_a_worlds_episodes_come_from_its_own_key_alone():
    """Per-world keys: world 1 of a 3-world env plays what a 1-world env with its key plays,
    through an episode end and the reset after it (what lets lanes be split freely)."""
    import envs

    keys = jax.random.split(jax.random.key(0), 3)
    three = envs.make(TASK, 3, frame_size=32, episode_steps=2)
    one = envs.make(TASK, 1, frame_size=32, episode_steps=2)
    s3, s1 = three.reset(keys), one.reset(keys[1:2])
    actions = np.linspace(-1, 1, 3)[:, None]
    for _ in range(3):  # the 2nd step ends the episodes and resets them
        np.testing.assert_array_equal(np.asarray(s3.pixels[1]), np.asarray(s1.pixels[0]))
        np.testing.assert_allclose(np.asarray(s3.obs[1]), np.asarray(s1.obs[0]), rtol=1e-6, atol=1e-6)
        s3, s1 = three.step(s3, actions), one.step(s1, actions[1:2])
    assert bool(s3.step_count[1] == 1)  # it did reset
