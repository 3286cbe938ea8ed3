"""Checkpoints: a run stopped by a signal and resumed ends exactly as an uninterrupted
run, on states and on pixels (whose replay frames the checkpoint keeps as joint positions
and the resumed run renders again); a damaged newest checkpoint falls back to the one
before; a checkpoint of another run is refused by name; train.py --resume."""

import csv
import json
import os
import signal

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

import train
from laifo_jax import checkpoint, loop
from laifo_jax.config import Config
from tests.test_train import TASK, TINY, expert_file  # noqa: F401  (fixture)

LANES = [{"seed": 0}, {"seed": 1}]


TINY_RUN = dict(algo="laifo", batch_size=8, hidden_dim=32, replay_capacity=400, seed_frames=60, num_expl_steps=20,
                num_train_frames=120, eval_every_frames=40, num_eval_episodes=2, num_worlds=2, episode_steps=30,
                num_expert_episodes=2)


def tiny_config(pixels=False):
    if pixels:
        return Config.for_task(TASK, frame_size=32, feature_dim=8, **TINY_RUN)
    return Config.for_states(TASK, **TINY_RUN)


def run(run_dir, expert_path, resume=False, stop_at=None, checkpoint_every=0, pixels=False):
    cfg = tiny_config(pixels)
    expert = loop.load_expert_buffer(cfg, str(expert_path))

    def on_eval(agents, frame, returns):
        if frame == stop_at:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C or a scheduler's SIGTERM does

    log = loop.RunLog(str(run_dir), cfg, LANES, "test", resume=resume)
    try:
        return loop.train(cfg, expert, jax.random.key(0), LANES, log=log, progress=lambda m: None,
                          on_eval=on_eval, run_dir=str(run_dir), checkpoint_every=checkpoint_every,
                          resume=resume)
    finally:
        log.close()


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("pixels", [False, True], ids=["states", "pixels"])
def test_stopped_and_resumed_run_equals_an_uninterrupted_run(tmp_path, expert_file, pixels):  # noqa: F811
    full, _, stopped = run(tmp_path / "full", expert_file, pixels=pixels)
    assert not stopped
    _, _, stopped = run(tmp_path / "cut", expert_file, stop_at=40, pixels=pixels)
    assert stopped and checkpoint.frames_saved(str(tmp_path / "cut")) == [40]
    assert max(int(r["frame"]) for r in rows(tmp_path / "cut")) == 40
    if pixels:  # the checkpoint holds joint positions, not frames
        held = ocp.PyTreeCheckpointer().metadata(str(tmp_path / "cut" / "checkpoints" / "frame_000000000040"))
        assert "train.replay.qpos" in held.item_metadata.tree and "train.replay.frames" not in held.item_metadata.tree
    resumed, history, stopped = run(tmp_path / "cut", expert_file, resume=True, pixels=pixels)
    assert not stopped and [h["frame"] for h in history] == [80, 120]
    # the frames drawn again are the frames the run rendered, bit for bit: the replay never
    # wraps, so the slots written before the checkpoint are still there at the end
    assert np.asarray(full.replay.filled).max() < full.replay.slots_per_world
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(resumed)):
        a, b = (jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x for x in (a, b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(jax.random.key_data(full.key), jax.random.key_data(resumed.key))
    want, got = rows(tmp_path / "full"), rows(tmp_path / "cut")
    assert [(r["frame"], r["lane"]) for r in got] == [(r["frame"], r["lane"]) for r in want]  # no duplicates
    for a, b in zip(want, got):
        assert a["eval_return"] == b["eval_return"] and a["critic_loss"] == b["critic_loss"]


def test_damaged_newest_checkpoint_falls_back_to_the_previous(tmp_path, expert_file):  # noqa: F811
    final, _, _ = run(tmp_path / "r", expert_file, checkpoint_every=40)
    assert checkpoint.frames_saved(str(tmp_path / "r")) == [80, 120]  # the newest two are kept
    newest = tmp_path / "r" / "checkpoints" / "frame_000000000120"
    for root, _, files in os.walk(newest):
        for name in files:
            if name != "_METADATA" and os.path.getsize(os.path.join(root, name)) > 100:
                with open(os.path.join(root, name), "r+b") as f:
                    f.truncate(10)
    like = {"train": final, "eval_key": jax.random.key(0), "elapsed_s": np.float32(0)}
    with pytest.warns(UserWarning, match="frame_000000000120 could not be restored.*previous one"):
        frame, _ = checkpoint.restore_latest(str(tmp_path / "r"), like)
    assert frame == 80


def test_train_py_resume_takes_the_runs_own_settings(tmp_path, expert_file):  # noqa: F811
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="no checkpoint to resume from"):
        train.main(["--env", TASK, "--algo", "dacfo", "--expert", str(expert_file), "--out-dir", str(out), *TINY,
                    "--checkpoint-every", "0"])
        train.main(["--resume", str(out)])
    finished = tmp_path / "finished"  # small scale checkpoints at every evaluation, the last one too
    train.main(["--env", TASK, "--algo", "dacfo", "--expert", str(expert_file), "--out-dir", str(finished), *TINY])
    with pytest.raises(SystemExit, match="is complete .*frame 120 of 120.*nothing to resume"):
        train.main(["--resume", str(finished)])
    with pytest.raises(SystemExit, match="--resume takes the run's own settings; drop --frames"):
        train.main(["--resume", str(out), "--frames", "10"])
    with pytest.raises(SystemExit, match="no .*config.json; is it a train.py run directory"):
        train.main(["--resume", str(tmp_path / "nothing")])


def test_a_checkpoint_of_another_state_is_refused_by_name(tmp_path):
    checkpoint.save(str(tmp_path), 10, {"a": np.ones(2), "b": {"c": np.zeros(3)}})
    path = str(tmp_path / "checkpoints" / "frame_000000000010")
    restored = checkpoint.restore(path, {"a": np.zeros(2), "b": {"c": np.ones(3)}})
    np.testing.assert_array_equal(restored["a"], np.ones(2))
    with pytest.raises(ValueError, match=r"does not match this run: it lacks d and holds b\.c beside"):
        checkpoint.restore(path, {"a": np.ones(2), "d": np.zeros(3)})
    ocp.PyTreeCheckpointer().save(str(tmp_path / "numbered"), {"000000": np.ones(2)})  # as before 2026-12-20
    with pytest.raises(ValueError, match="numbers its arrays.*with the code version that wrote it"):
        checkpoint.restore(str(tmp_path / "numbered"), {"a": np.ones(2)})


def test_a_run_on_the_default_expert_renders_it_again_where_it_resumes(tmp_path, monkeypatch):
    """A run carried to a fresh machine finds no expert file there: on the default path it is
    rendered again from the shipped expert; a file the user passed is never remade."""
    monkeypatch.chdir(tmp_path)  # the default expert path is relative: experts/...
    write = loop.RunLog.write

    def stop_after_80(self, frame, *args, **kwargs):
        write(self, frame, *args, **kwargs)
        if frame == 80:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(loop.RunLog, "write", stop_after_80)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stopped:
        train.main(["--env", TASK, "--algo", "dacfo", "--out-dir", str(out), *TINY, "--checkpoint-every", "40"])
    assert stopped.value.code == 128 + signal.SIGINT
    monkeypatch.setattr(loop.RunLog, "write", write)
    assert checkpoint.frames_saved(str(out))[-1] == 80
    (rendered,) = (tmp_path / "experts").iterdir()
    rendered.unlink()  # as on the next machine
    config_path = out / "config.json"
    saved = config_path.read_text()
    config_path.write_text(saved.replace(json.dumps(str(rendered.relative_to(tmp_path))), '"mine/expert.npz"'))
    with pytest.raises(SystemExit, match="expert data file 'mine/expert.npz' does not exist"):
        train.main(["--resume", str(out)])  # as if started with --expert mine/expert.npz
    assert not (tmp_path / "mine").exists()
    config_path.write_text(saved)
    train.main(["--resume", str(out)])
    assert rendered.exists() and [r["frame"] for r in rows(out)] == ["0", "40", "80", "120"]
