"""The on-device training loop and train.py, end to end at tiny sizes (CPU).

Same code paths as a paper run: real pixel envs (cartpole, 32x32 frames), the replay,
expert buffer, fused update and evaluation, 2 vmapped lanes; only sizes are shrunk.
"""

import csv
import json

import jax
import numpy as np
import pytest

import laifo_jax as lj
import train
from laifo_jax import loop, provenance, rollout

TASK = "cartpole_swingup"
TINY = ["--frame-size", "32", "--batch-size", "8", "--hidden-dim", "32", "--feature-dim", "8",
        "--replay-capacity", "400", "--seed-frames", "60", "--num-expl-steps", "20", "--frames", "120",
        "--eval-every-frames", "40", "--num-eval-episodes", "2", "--num-worlds", "2",
        "--episode-steps", "30", "--num-expert-episodes", "2"]


@pytest.fixture(scope="module")
def expert_file(tmp_path_factory):
    data = rollout.rollout(TASK, rollout.random_policy(1), 2, jax.random.key(0), episode_steps=30,
                           frame_size=32, policy_name="random")
    path = tmp_path_factory.mktemp("experts") / f"{TASK}.npz"
    lj.save_expert_data(path, data)
    return path


def test_rollout_records_consistent_episodes(expert_file):
    data = lj.load_expert_data(expert_file, task=TASK, frame_size=32)
    assert data.frames.shape == (2, 31, 32, 32, 3) and data.actions.shape == (2, 30, 1)
    assert data.states.shape[:2] == (2, 31) and data.rewards.shape == (2, 30)
    assert data.policy == "random" and np.all(np.abs(data.actions) <= 1)
    assert np.all(np.isfinite(data.rewards)) and data.frames.std() > 0
    assert not np.array_equal(data.frames[0, 0], data.frames[0, -1])  # the pole moved


def read_rows(out_dir):
    with open(out_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


def tiny_two_seed_run(tmp_path, expert_file, algo):
    """train.py --algo ALGO with 2 seeds at the TINY sizes: (run dir, metrics rows)."""
    out = tmp_path / "run"
    train.main(["--env", TASK, "--algo", algo, "--num-seeds", "2", "--expert", str(expert_file),
                "--out-dir", str(out), *TINY])
    return out, read_rows(out)


def tensorboard_scalars(directory) -> dict:
    """{tag: [(step, value), ...]} of the TensorBoard event files in `directory` (TFRecord
    framing: length u64, its crc u32, the Event proto, its crc u32)."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    out = {}
    for path in sorted(directory.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            event = Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


@pytest.mark.parametrize("algo", ["laifo", "lail", "patchail"])
def test_tiny_run_with_two_vmapped_seeds_writes_a_log(tmp_path, expert_file, algo, capfd):
    out, rows = tiny_two_seed_run(tmp_path, expert_file, algo)
    progress = capfd.readouterr().err
    assert "frame       120/120" in progress and "frames/s per lane" in progress and "ETA" in progress
    assert "eval return per lane:" in progress
    assert [(int(r["frame"]), int(r["lane"])) for r in rows] == [(f, l) for f in (0, 40, 80, 120) for l in (0, 1)]
    assert [int(r["seed"]) for r in rows[:2]] == [0, 1]
    assert rows[2]["critic_loss"] == "nan" and int(rows[2]["train_episodes"]) == 0  # no update before frame 60
    for r in rows[4:]:  # updates from frame 60 on
        for name in ("critic_loss", "actor_loss", "discriminator_loss", "imitation_reward", "eval_return"):
            assert np.isfinite(float(r[name])), (name, r)
        if algo != "patchail":  # PatchAIL's AIRL reward is a logit, unbounded
            assert 0 <= float(r["imitation_reward"]) <= 1
    assert int(rows[-1]["train_episodes"]) > 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["config"]["algo"] == algo and saved["config"]["frame_size"] == 32
    assert f"--algo {algo}" in (out / "command.txt").read_text()
    # the two seeds learn differently
    last = [r for r in rows if int(r["frame"]) == 120]
    assert last[0]["critic_loss"] != last[1]["critic_loss"]
    if algo == "laifo":
        check_run_directory(out, rows, saved)


def check_run_directory(out, rows, saved):
    """What the quick start promises besides the CSV: TensorBoard events, videos, checkpoints
    (small scale: at every evaluation), package versions."""
    from laifo_jax import checkpoint, video

    for lane in (0, 1):
        scalars = tensorboard_scalars(out / "tensorboard" / f"lane{lane}")
        logged = [(int(r["frame"]), float(r["eval_return"])) for r in rows if int(r["lane"]) == lane]
        assert [s for s, _ in scalars["eval_return"]] == [f for f, _ in logged]
        np.testing.assert_allclose([v for _, v in scalars["eval_return"]], [v for _, v in logged], rtol=1e-5)
        assert {s for s, _ in scalars["critic_loss"]} == {80, 120}  # not before the first update
    names = sorted(p.name for p in (out / "videos").iterdir())
    assert names == ["expert.mp4", *(f"frame_{f:09d}_lane{k}.mp4" for f in (0, 120) for k in (0, 1))]
    for name in names:  # every video holds whole episodes: 30 steps + the first frame
        assert video.read_frame_count(str(out / "videos" / name)) == 31, name
    assert checkpoint.frames_saved(str(out)) == [80, 120]  # the newest two are kept
    assert saved["packages"]["jax"] == jax.__version__ and saved["packages"]["mujoco"]
    assert saved["cpu"] == provenance.cpu_identity()
    assert saved["run_options"] == {"num_devices": 1, "checkpoint_every": 40, "video_every": 120,
                                    "lane_updates": "map"}  # the default for pixel agents


def test_a_lane_of_a_two_seed_run_is_the_one_seed_run_of_its_seed(tmp_path, expert_file):
    """Seeds in one process are the runs each seed gives alone: lanes share no randomness, data or
    state, and `--seed 1` starts where lane 1 does. Equal up to float rounding (the lanes' programs
    are batched differently)."""
    short = [*TINY, "--frames", "80"]  # updates from frame 60, evaluations at 0, 40, 80
    runs = {}
    for name, seeds in (("two", ["--num-seeds", "2"]), ("one", ["--num-seeds", "1", "--seed", "1"])):
        train.main(["--env", TASK, *seeds, "--expert", str(expert_file), "--out-dir", str(tmp_path / name),
                    "--checkpoint-every", "0", "--video-every", "0", *short])
        runs[name] = read_rows(tmp_path / name)
    lane1 = [r for r in runs["two"] if r["lane"] == "1"]
    alone = runs["one"]
    assert [(r["frame"], r["seed"]) for r in lane1] == [(r["frame"], r["seed"]) for r in alone] == [
        ("0", "1"), ("40", "1"), ("80", "1")]
    timing = {"frame", "lane", "seed", "elapsed_s", "frames_per_s"}
    for together, by_itself in zip(lane1, alone):
        for name in sorted(set(together) - timing):
            np.testing.assert_allclose(float(together[name] or "nan"), float(by_itself[name] or "nan"),
                                       rtol=1e-4, atol=1e-6, err_msg=f"{name} at frame {together['frame']}")
    assert float(lane1[-1]["critic_loss"]) > 0  # frame 80 is after updates, so the losses were compared
    lane0_last = [r for r in runs["two"] if r["lane"] == "0"][-1]
    assert lane0_last["critic_loss"] != lane1[-1]["critic_loss"]  # and seed 0 is another run


def test_refuses_to_overwrite_a_run(tmp_path, expert_file):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.csv").write_text("frame\n0\n")
    with pytest.raises(SystemExit, match="already holds a run.*--overwrite"):
        train.main(["--expert", str(expert_file), "--out-dir", str(out), *TINY])
    assert (out / "metrics.csv").read_text() == "frame\n0\n"


@pytest.mark.parametrize("args, match", [
    (["--env", "cheetah_jump"], "unknown --env 'cheetah_jump'. Valid tasks: .*cheetah_run"),
    (["--algo", "gail"], "unknown --algo 'gail'. Valid algorithms: laifo, lail"),
    (["--sweep", "hidden_dim=1,2"], "cannot be swept; choose one of lr"),
    (["--sweep", "lr"], "NAME=V1,V2"),
    (["--num-worlds", "3"], "Config.num_worlds=3"),
    (["--device", "gpu"], "--device gpu, but JAX sees no GPU"),
    (["--devices", "2"], "num_devices=2, but JAX sees 1 local device"),
    (["--replay-capacity", "100000000000"], r"replay buffers need .* GB .* lower --replay-capacity \(to about"),
    (["--expert", "/nonexistent/x.npz"], "expert data file '/nonexistent/x.npz' does not exist.*laifo_jax.rollout"),
])
def test_bad_input_names_the_problem(tmp_path, args, match, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written into the repository
    with pytest.raises(SystemExit, match=match):
        train.main(["--out-dir", str(tmp_path / "r"), *TINY, *args])


def test_missing_ffmpeg_stops_the_run_before_the_expert_is_rendered(tmp_path, monkeypatch):
    import imageio_ffmpeg

    def no_ffmpeg():
        raise RuntimeError("No ffmpeg exe could be found.")

    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", no_ffmpeg)
    monkeypatch.chdir(tmp_path)  # the default expert path would be rendered here
    with pytest.raises(SystemExit, match="videos need ffmpeg.*No ffmpeg exe.*--video-every 0"):
        train.main(["--out-dir", str(tmp_path / "r"), *TINY])
    assert not (tmp_path / "experts").exists() and not (tmp_path / "r").exists()


def test_expert_task_and_frame_size_are_checked(tmp_path, expert_file):
    with pytest.raises(SystemExit, match="holds task 'cartpole_swingup', expected 'cartpole_balance'"):
        train.main(["--env", "cartpole_balance", "--expert", str(expert_file), "--out-dir", str(tmp_path / "r"), *TINY])
    with pytest.raises(SystemExit, match="frames are 32x32, the agent expects 84x84"):
        train.main(["--expert", str(expert_file), "--out-dir", str(tmp_path / "r"), *TINY, "--frame-size", "84"])


def test_lanes_are_seeds_times_swept_values():
    assert loop.lanes(2, {"lr": [1e-4, 3e-4]}) == [
        {"seed": 0, "lr": 1e-4}, {"seed": 0, "lr": 3e-4}, {"seed": 1, "lr": 1e-4}, {"seed": 1, "lr": 3e-4}]
    with pytest.raises(ValueError, match="cannot be swept"):
        loop.lanes(1, {"batch_size": [1]})


def test_sweep_reaches_the_lanes_and_lanes_of_one_seed_share_their_init(expert_file):
    cfg = lj.Config.for_task(TASK, frame_size=32, batch_size=8, hidden_dim=32, feature_dim=8,
                             replay_capacity=400, seed_frames=40, num_expl_steps=20, num_worlds=2,
                             episode_steps=30, num_eval_episodes=2)
    expert = loop.load_expert_buffer(cfg, str(expert_file))
    trainer = loop.Trainer(cfg, 2)
    key = jax.random.key(3)
    ts = trainer.init(jax.numpy.stack([key, key]), {"discriminator_lr": jax.numpy.asarray([1e-4, 1e-2])})
    np.testing.assert_allclose(np.asarray(ts.agent.hparams["discriminator_lr"]), [1e-4, 1e-2], rtol=1e-6)
    lane = lambda tree, i: jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tree)
    for a, b in zip(jax.tree_util.tree_leaves(lane(ts.agent.discriminator, 0)),
                    jax.tree_util.tree_leaves(lane(ts.agent.discriminator, 1))):
        np.testing.assert_array_equal(a, b)
    ts, log = trainer.train_chunk(ts, expert, 40)  # 80 frames per lane
    # one update per 2 frames from seed_frames on: after frames 40, 42, ..., 80
    assert int(ts.frame) == 80 and trainer.updates_per_step == 1
    np.testing.assert_array_equal(np.asarray(log.updated), np.arange(2, 81, 2) >= 40)
    # per world: the first frame, 40 steps and the reset frame of episode 2 (after 30 steps)
    np.testing.assert_array_equal(np.asarray(ts.replay.filled), [[42, 42], [42, 42]])
    d0, d1 = (jax.tree_util.tree_leaves(lane(ts.agent.discriminator, i)) for i in (0, 1))
    assert any(not np.allclose(a, b) for a, b in zip(d0, d1))
    evaluation = trainer.evaluate(ts.agent, jax.random.key(4))
    returns = np.asarray(evaluation.returns)
    assert returns.shape == (2, 2) and np.all(np.isfinite(returns))
    # recording the evaluation plays the same episodes: each lane's first 2, all 31 frames
    recorded, frames = trainer.evaluate_recording(ts.agent, jax.random.key(4))
    np.testing.assert_array_equal(np.asarray(recorded.returns), returns)
    np.testing.assert_array_equal(np.asarray(recorded.action_at_bound), np.asarray(evaluation.action_at_bound))
    assert frames.shape == (2, 2, 31, 32, 32, 3) and frames.dtype == np.uint8


def test_action_at_bound_counts_the_mean_action_components_at_plus_or_minus_one():
    """An actor of zeros acts 0 and is never at the bound; one scaled up by 1e4 acts +-1 throughout."""
    cfg = lj.Config.for_task(TASK, frame_size=32, hidden_dim=32, feature_dim=8, num_worlds=2, episode_steps=30,
                             num_eval_episodes=2)
    trainer = loop.Trainer(cfg, 3)
    agents = trainer.init(jax.random.split(jax.random.key(5), 3)).agent
    scale = jax.numpy.asarray([0.0, 1e4, 1.0])
    actor = jax.tree_util.tree_map(lambda x: x * scale.reshape(-1, *[1] * (x.ndim - 1)), agents.actor)
    at_bound = np.asarray(trainer.evaluate(agents.replace(actor=actor), jax.random.key(4)).action_at_bound)
    assert at_bound[0] == 0.0 and at_bound[1] == 1.0 and 0.0 <= at_bound[2] < 1.0, at_bound


@pytest.mark.parametrize("algo", ["dacfo", "dac", "expert"])
def test_state_based_algos_share_the_loop(tmp_path, expert_file, algo):
    """DACfO / DAC (expert states, + actions) and the state-based expert (task reward)."""
    out, rows = tiny_two_seed_run(tmp_path, expert_file, algo)
    assert len(rows) == 8
    for r in rows[4:]:
        assert np.isfinite(float(r["critic_loss"])) and np.isfinite(float(r["eval_return"]))
        assert ("imitation_reward" in r) == (algo != "expert")
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["observation"] == "states" and saved["augment"] is False and saved["frame_stack"] == 1


def test_saved_expert_policy_rolls_out_into_expert_data(tmp_path, expert_file):
    """train.py --algo expert -> policies/lane0_best.npz -> rollout --policy -> expert data with states."""
    from laifo_jax.policy import PolicyError, load_policy

    out = tmp_path / "run"
    train.main(["--env", TASK, "--algo", "expert", "--out-dir", str(out), *TINY])
    policy_path = out / "policies" / "lane0_best.npz"
    policy = load_policy(policy_path, task=TASK)
    assert policy.obs_shape == (5,) and policy.action_dim == 1 and np.isfinite(policy.meta["eval_return"])
    action = np.asarray(policy(np.zeros((3, 5), np.float32)))
    assert action.shape == (3, 1) and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match=r"observations must be \[N, 5\]"):
        policy(np.zeros((3, 4), np.float32))
    with pytest.raises(PolicyError, match="for task 'cartpole_swingup', not 'walker_walk'"):
        load_policy(policy_path, task="walker_walk")
    (tmp_path / "bad.npz").write_bytes(policy_path.read_bytes()[:100])
    with pytest.raises(PolicyError, match="corrupt or truncated"):
        load_policy(tmp_path / "bad.npz")
    rollout.main(["--env", TASK, "--policy", str(policy_path), "--episodes", "2", "--episode-steps", "30",
                  "--frame-size", "32", "--out", str(tmp_path / "exp.npz")])
    data = lj.load_expert_data(tmp_path / "exp.npz", task=TASK, frame_size=32)
    assert data.policy == str(policy_path) and data.states.shape == (2, 31, 5)
    # mean action, deterministic: replaying the recorded states through the policy gives the actions
    np.testing.assert_allclose(np.asarray(policy(data.states[0, :-1])), data.actions[0], atol=1e-5)
