"""Expert .npz format: round trip, atomic writes and every validation error."""

import os

import numpy as np
import pytest

from laifo_jax.expert_data import (ExpertData, ExpertDataError, ExpertDataNotFound, load_expert_data,
                                   save_expert_data)

E, T, S, A, H = 2, 5, 4, 3, 8


def make_data(**changes):
    rng = np.random.default_rng(0)
    fields = dict(
        frames=rng.integers(0, 256, (E, T + 1, H, H, 3), dtype=np.uint8),
        task="walker_walk", camera=0,
        actions=rng.uniform(-1, 1, (E, T, A)).astype(np.float32),
        rewards=rng.uniform(0, 1, (E, T)).astype(np.float32),
        states=rng.normal(size=(E, T + 1, S)).astype(np.float32))
    fields.update(changes)
    return ExpertData(**fields)


def raw_arrays(**changes):
    d = make_data()
    arrays = dict(frames=d.frames, actions=d.actions, rewards=d.rewards, states=d.states,
                  task=np.array(d.task), frame_size=np.array(H), camera=np.array(0), format_version=np.array(1))
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def write_raw(path, **changes):
    np.savez(path, **raw_arrays(**changes))
    return str(path)


@pytest.mark.parametrize("compress", [False, True])
def test_round_trip(tmp_path, compress):
    path = tmp_path / "sub" / "walker_walk.npz"
    data = make_data()
    save_expert_data(path, data, compress=compress)
    got = load_expert_data(path, task="walker_walk", frame_size=H, require_actions=True)
    assert got.task == "walker_walk" and got.camera == 0 and got.frame_size == H
    assert got.num_episodes == E and got.episode_steps == T
    for name in ("frames", "actions", "rewards", "states"):
        np.testing.assert_array_equal(getattr(got, name), getattr(data, name))
        assert getattr(got, name).dtype == getattr(data, name).dtype
    np.testing.assert_allclose(got.returns, data.rewards.sum(1))
    assert sorted(os.listdir(path.parent)) == ["walker_walk.npz"]  # no temp file left


def test_metadata_is_written_and_checked(tmp_path):
    path = tmp_path / "w.npz"
    save_expert_data(path, make_data(policy="expert.npz", code_version="laifo-jax 0.1.0 (git abc)"))
    with np.load(path) as z:
        np.testing.assert_allclose(z["episode_returns"], make_data().rewards.sum(1), rtol=1e-6)
        np.testing.assert_allclose(z["expert_return"], make_data().rewards.sum(1).mean(), rtol=1e-6)
    got = load_expert_data(path)
    assert got.policy == "expert.npz" and got.code_version == "laifo-jax 0.1.0 (git abc)"


def test_frames_only_and_float64_is_stored_as_float32(tmp_path):
    path = tmp_path / "x.npz"
    save_expert_data(path, make_data(actions=None, rewards=None, states=None, camera=2))
    got = load_expert_data(path)
    assert got.actions is None and got.rewards is None and got.states is None and got.camera == 2
    save_expert_data(path, make_data(actions=make_data().actions.astype(np.float64)))  # overwrite
    assert load_expert_data(path).actions.dtype == np.float32


def test_failed_save_leaves_existing_file_and_no_temp(tmp_path):
    path = tmp_path / "x.npz"
    save_expert_data(path, make_data())
    before = path.read_bytes()
    with pytest.raises(ExpertDataError, match="uint8"):
        save_expert_data(path, make_data(frames=np.zeros((E, T + 1, H, H, 3), np.float32)))
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["x.npz"]


def test_missing_file(tmp_path):
    path = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_expert_data(path)
    with pytest.raises(ExpertDataNotFound, match="does not exist"):
        load_expert_data(path)


def test_truncated_and_garbage_files(tmp_path):
    good = tmp_path / "good.npz"
    save_expert_data(good, make_data())
    blob = good.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ExpertDataError, match=r"cut\.npz.*corrupt or truncated"):
        load_expert_data(cut)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all" * 10)
    with pytest.raises(ExpertDataError, match="corrupt or truncated"):
        load_expert_data(junk)
    # a flipped byte inside the frames' data: the zip CRC check catches it
    flipped = bytearray(blob)
    i = blob.index(b"frames.npy") + 400
    flipped[i] ^= 0xFF
    bad = tmp_path / "flip.npz"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ExpertDataError, match="corrupt or truncated"):
        load_expert_data(bad)


@pytest.mark.parametrize("changes,match", [
    (dict(frames=np.zeros((E, T + 1, H, H, 3), np.float32)), "'frames' must be uint8"),
    (dict(frames=np.zeros((E, H, H, 3), np.uint8)), r"'frames' must be \[E, T\+1, H, W, 3\]"),
    (dict(frames=np.zeros((E, T + 1, H, H, 4), np.uint8)), r"'frames' must be \[E, T\+1, H, W, 3\]"),
    (dict(frames=np.zeros((E, 1, H, H, 3), np.uint8), actions=None, rewards=None, states=None), "no transition"),
    (dict(frame_size=np.array(84)), "frame_size says 84"),
    (dict(actions=np.zeros((E, T + 1, A), np.float32)), "'actions' has shape"),
    (dict(actions=np.zeros((E, T, A), np.float64)), "'actions' must be float32"),
    (dict(actions=np.full((E, T, A), np.nan, np.float32)), "NaN"),
    (dict(rewards=np.zeros((E, T, 1), np.float32)), "'rewards' has shape"),
    (dict(states=np.zeros((E, T, S), np.float32)), "'states' has shape"),
    (dict(task=None), "required key 'task' is missing"),
    (dict(frames=None), "required key 'frames' is missing"),
    (dict(task=np.array(3)), "'task' must be a str"),
    (dict(camera=np.array("front")), "'camera' must be an int"),
    (dict(format_version=np.array(2)), "format_version 2"),
    (dict(episode_returns=np.zeros(E, np.float32)), "'episode_returns' do not match the sums of 'rewards'"),
    (dict(episode_returns=np.zeros(E + 1, np.float32)), "'episode_returns' has shape"),
    (dict(rewards=None, episode_returns=np.zeros(E, np.float32)), "'episode_returns' but no 'rewards'"),
    (dict(expert_return=np.array(5.0, np.float32)), "'expert_return' 5.0 is not the mean"),
    (dict(code_version=np.array(1)), "'code_version' must be a str"),
])
def test_validation_errors_name_the_file(tmp_path, changes, match):
    path = write_raw(tmp_path / "bad.npz", **changes)
    with pytest.raises(ExpertDataError, match=match) as err:
        load_expert_data(path)
    assert "bad.npz" in str(err.value)


def test_expectation_mismatches(tmp_path):
    path = tmp_path / "w.npz"
    save_expert_data(path, make_data(actions=None))
    with pytest.raises(ExpertDataError, match="holds task 'walker_walk', expected 'cheetah_run'"):
        load_expert_data(path, task="cheetah_run")
    with pytest.raises(ExpertDataError, match="agent expects 84x84"):
        load_expert_data(path, frame_size=84)
    with pytest.raises(ExpertDataError, match="LAIL"):
        load_expert_data(path, require_actions=True)
