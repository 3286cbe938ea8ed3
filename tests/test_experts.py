"""Experts: shipping a run's best policy, the experts table, rendering expert videos from a
shipped expert, and the policies shipped in the package."""

import dataclasses
import json
import os
import shutil

import jax
import numpy as np
import pytest

import envs
import train
from laifo_jax import experts, loop, provenance, rollout
from laifo_jax.config import Config
from laifo_jax.expert_data import ExpertDataNotFound, load_expert_data
from laifo_jax.policy import load_policy
from tests.test_train import TASK, TINY

quiet = lambda msg: None


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("expert_run") / "run"
    train.main(["--env", TASK, "--algo", "expert", "--num-seeds", "2", "--out-dir", str(run), *TINY])
    return run


@pytest.fixture(scope="module")
def shipped_once(tmp_path_factory, expert_run):
    directory = tmp_path_factory.mktemp("shipped")
    experts.ship(str(expert_run), episodes=3, out=str(directory / f"{TASK}.npz"), progress=quiet)
    return directory


@pytest.fixture
def shipped(tmp_path, shipped_once, monkeypatch):
    """A package expert directory holding one expert shipped from `expert_run`."""
    directory = tmp_path / "expert_policies"
    shutil.copytree(shipped_once, directory)
    monkeypatch.setattr(experts, "SHIPPED_DIR", directory)
    return directory


def test_ship_stores_the_best_lane_with_its_measured_return(expert_run, shipped):
    meta = load_policy(shipped / f"{TASK}.npz", task=TASK).meta
    best = max(load_policy(p).meta["eval_return"] for p in expert_run.glob("policies/lane*_best.npz"))
    assert meta["eval_return"] == best
    assert meta["expert_episodes"] == 3 and np.isfinite(meta["expert_return_mean"])
    assert meta["train_seconds"] >= 0 and meta["train_frames"] == meta["frames"]
    run = json.loads((expert_run / "config.json").read_text())
    assert meta["train_device"] == run["device"] and meta["train_command"].startswith("python train.py")
    assert meta["code_version"].startswith("laifo-jax ")
    assert meta["dm_control_episodes"] == 3 and np.isfinite(meta["dm_control_return_mean"])


def test_an_expert_earns_the_same_return_in_dm_control_as_in_our_envs():
    # cartpole_swingup's shipped expert: 856.1 +- 0.3 in dm_control, 856.0 +- 0.2 in ours
    # over 100 episodes; the first 150 steps of 3 episodes measured 21.33 and 21.37 (2% allowed).
    task, steps = "cartpole_swingup", 150
    path = experts.shipped_policy_path(task)
    theirs = experts.dm_control_returns(task, load_policy(path, task), 3, episode_steps=steps)
    ours = rollout.episode_returns(task, rollout.saved_policy(path, task), 3, jax.random.key(0), episode_steps=steps)
    assert theirs.shape == ours.shape == (3,)
    np.testing.assert_allclose(theirs.mean(), ours.mean(), rtol=0.02)
    assert theirs.mean() > 15  # swinging up: uniform random actions earn 4-11 in these 150 steps


def test_ship_refuses_to_replace_a_better_expert_and_rejects_other_runs(expert_run, shipped, tmp_path):
    path = shipped / f"{TASK}.npz"
    policy = load_policy(path)
    policy.save(path, expert_return_mean=1e6)
    with pytest.raises(FileExistsError, match="holds a better expert"):
        experts.ship(str(expert_run), episodes=3, progress=quiet)
    assert load_policy(path).meta["expert_return_mean"] == 1e6  # untouched
    experts.ship(str(expert_run), episodes=3, force=True, progress=quiet)
    assert load_policy(path).meta["expert_return_mean"] < 1e6
    not_a_run = tmp_path / "not_a_run"
    not_a_run.mkdir()
    (not_a_run / "config.json").write_text(json.dumps({"config": {"task_name": TASK, "algo": "rl",
                                                                  "observation": "states", "augment": False,
                                                                  "frame_stack": 1}}))
    with pytest.raises(SystemExit, match="has no policies/lane"):
        experts.main(["ship", str(not_a_run)])
    (not_a_run / "config.json").write_text(json.dumps({"config": {"task_name": TASK, "algo": "laifo"}}))
    with pytest.raises(SystemExit, match="'laifo' run on 'pixels'; experts come from"):
        experts.main(["ship", str(not_a_run)])


def test_measure_rewrites_both_returns_and_keeps_the_weights_and_provenance(shipped):
    path = shipped / f"{TASK}.npz"
    before = load_policy(path)
    label = experts._shipped_label(path)  # pylint: disable=protected-access
    before.save(path, expert_return_mean=1e6, dm_control_return_mean=1e6)  # stale, as after an env fix
    experts.main(["measure", TASK, "--episodes", "2"])
    meta = load_policy(path).meta
    assert meta["expert_episodes"] == meta["dm_control_episodes"] == 2
    assert meta["expert_return_mean"] < 1e6 and meta["dm_control_return_mean"] < 1e6
    assert np.isfinite(meta["expert_return_std"]) and np.isfinite(meta["dm_control_return_std"])
    for key in ("train_frames", "train_seconds", "train_command", "shipped_date"):
        assert meta[key] == before.meta[key]
    # what the new returns were measured with, beside the training's own code_version
    assert meta["measured_code_version"].startswith("laifo-jax ")
    assert meta["code_version"] == before.meta["code_version"]
    assert meta["measured_packages"]["jax"] == jax.__version__ and meta["measured_packages"]["mujoco"]
    assert meta["measured_cpu"] == provenance.cpu_identity()
    assert experts._shipped_label(path) == label  # pylint: disable=protected-access
    with pytest.raises(SystemExit, match="no shipped expert for 'walker_run'"):
        experts.main(["measure", "walker_run"])


def test_cpu_identity_names_the_chip_and_its_widest_extension_or_none(tmp_path, monkeypatch):
    cpuinfo = tmp_path / "cpuinfo"
    monkeypatch.setattr(provenance, "_CPUINFO", str(cpuinfo))
    # "model" is read by its key, not mistaken for the "model name" line before it
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel name\t: AMD EPYC\n"
                       "model\t\t: 2\nflags\t\t: fpu sse4_2 avx fma avx2 bmi2\n")
    assert provenance.cpu_identity() == "AuthenticAMD family 26 model 2, avx2"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse4_2 avx avx2 avx512f\n")
    assert provenance.cpu_identity() == "avx512f"
    cpuinfo.write_text("processor\t: 0\nFeatures\t: fp asimd\nCPU part\t: 0xd0c\n")  # ARM: no x86 fields
    assert provenance.cpu_identity() is None
    cpuinfo.unlink()
    assert provenance.cpu_identity() is None


def test_returns_without_rendering_equal_the_rendered_rollout(shipped, monkeypatch):
    policy = rollout.saved_policy(shipped / f"{TASK}.npz", TASK)
    key = jax.random.key(3)
    rendered = rollout.rollout(TASK, policy, 3, key, episode_steps=30, frame_size=32)  # one chunk
    monkeypatch.setattr(rollout, "CHUNK_STEPS", 12)  # chunks of 12, 12 and 6 steps: the same episodes
    lines = []
    returns = rollout.episode_returns(TASK, policy, 3, key, episode_steps=30, progress=lines.append)
    np.testing.assert_allclose(returns, rendered.returns, rtol=1e-5)
    assert [line.split(" of ")[0] for line in lines] == [f"episodes {TASK}: step {t}/30" for t in (12, 24, 30)]
    assert all("frames/s, ETA" in line for line in lines)


def test_table_has_every_paper_task_and_marks_what_is_shipped(shipped):
    text = experts.table(shipped)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines()[2:]}
    assert set(rows) >= {"cheetah_run", "walker_walk", "cup_catch", TASK}
    assert "not yet" in rows["cheetah_run"]
    mean = load_policy(shipped / f"{TASK}.npz").meta["expert_return_mean"]
    dmc = load_policy(shipped / f"{TASK}.npz").meta["dm_control_return_mean"]
    assert f"| {mean:.1f} +-" in rows[TASK] and f"| {dmc:.1f} +-" in rows[TASK] and "| 881 |" in rows[TASK]
    assert ("done" if mean >= 0.9 * 881 else "short of 90%") in rows[TASK]
    assert "| DDPG (`train.py --algo expert`) |" in rows[TASK]  # the fixture's run is train.py's
    load_policy(shipped / f"{TASK}.npz").save(shipped / f"{TASK}.npz", train_command="python -m laifo_jax.ppo --task x")
    assert "| PPO (`laifo_jax.ppo`) |" in experts.table(shipped)
    shutil.copy(shipped / f"{TASK}.npz", shipped / "humanoid_walk.npz")  # the paper gives no humanoid expert
    rows = {line.split(" | ")[0].lstrip("| "): line for line in experts.table(shipped).splitlines()[2:]}
    assert "| - | - | no paper value |" in rows["humanoid_walk"], rows["humanoid_walk"]


def test_missing_expert_data_is_rendered_from_the_shipped_expert_once(shipped, tmp_path):
    cfg = Config.for_task(TASK, num_expert_episodes=2, episode_steps=30, frame_size=32)
    path = str(tmp_path / "cache" / "e.npz")
    lines = []
    assert experts.ensure_expert_data(cfg, path, progress=lines.append)
    assert any(f"rollout {TASK}: step 30/30 of 2 episodes" in line for line in lines)
    data = load_expert_data(path, task=TASK, frame_size=32)
    assert data.num_episodes == 2 and data.episode_steps == 30
    assert data.policy.startswith(f"shipped expert {TASK}.npz (weights sha256 ") and data.code_version.startswith("laifo-jax")
    before = os.stat(path).st_mtime_ns
    lines = []
    assert not experts.ensure_expert_data(cfg, path, progress=lines.append)
    loop.load_expert_buffer(cfg, path, progress=lines.append)
    assert os.stat(path).st_mtime_ns == before and lines == []
    # new metadata on the same weights (as `measure` writes) is the same expert: no note
    policy = load_policy(shipped / f"{TASK}.npz")
    policy.save(shipped / f"{TASK}.npz", expert_return_mean=123.0)
    loop.load_expert_buffer(cfg, path, progress=lines.append)
    assert lines == []
    # a newer shipped expert: the cache is kept as it is, and the user is told when it is loaded
    retrained = dataclasses.replace(policy, actor=jax.tree.map(lambda w: w + 1.0, policy.actor))
    retrained.save(shipped / f"{TASK}.npz", expert_return_mean=123.0)
    assert not experts.ensure_expert_data(cfg, path, progress=lines.append)
    loop.load_expert_buffer(cfg, path, progress=lines.append)
    assert os.stat(path).st_mtime_ns == before
    assert len(lines) == 1 and "return 123.0" in lines[0]
    assert f"was rendered from {data.policy}, not from the package's shipped" in lines[0]
    lines = []
    experts.note_if_rendered_from_another_expert(f"shipped expert {TASK}.npz", path, TASK, lines.append)
    assert f"rendered from a version of shipped expert {TASK}.npz that recorded no digest, not" in lines[0]
    with pytest.raises(ExpertDataNotFound, match="no shipped expert for 'walker_walk'.*--algo expert"):
        experts.ensure_expert_data(cfg.replace(task_name="walker_walk"), str(tmp_path / "w.npz"), progress=quiet)


def test_render_keeps_a_file_that_is_there_and_names_a_task_without_an_expert(shipped, tmp_path, monkeypatch,
                                                                              capsys):
    """`experts render` renders where train.py looks by default; it never remakes a file."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / loop.default_expert_path(Config.for_task(TASK))
    path.parent.mkdir()
    path.write_bytes(b"the user's")
    experts.main(["render", TASK])
    assert path.read_bytes() == b"the user's" and "is there already: kept" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="experts render: no expert data at .*no shipped expert for 'walker_walk'"):
        experts.main(["render", "walker_walk"])


def test_train_renders_and_caches_the_default_expert_data(shipped, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train.main(["--env", TASK, "--algo", "dacfo", "--out-dir", "run", *TINY])
    cached = tmp_path / "experts" / f"{TASK}_2x30_32px.npz"
    assert load_expert_data(cached, task=TASK).policy.startswith("shipped expert")
    assert (tmp_path / "run" / "metrics.csv").exists()


def test_the_quick_start_task_has_a_shipped_expert():
    assert "cartpole_swingup" in experts.shipped_tasks()  # README: `python train.py` renders from it


@pytest.mark.parametrize("task", experts.shipped_tasks())
def test_shipped_policies_load_and_act(task):
    policy = load_policy(experts.shipped_policy_path(task), task=task)
    env = envs.make(task, 2, render=False)
    assert policy.obs_shape == (env.observation_size,) and policy.action_dim == env.action_size
    state = env.reset(jax.random.key(0))
    action = np.asarray(policy(state.obs))
    assert action.shape == (2, env.action_size) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
    assert policy.meta["expert_episodes"] == 100 and np.isfinite(policy.meta["expert_return_mean"])
