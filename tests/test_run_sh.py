"""results/run.sh carries a run from one lent machine to the next: `carry` hands out its
newest checkpoint and small files in parts, a few per call; `bring` joins them here;
`send` splits the run again and each part's `place.sh` rebuilds it, byte for byte. `watch`
stops once no run is left, `bc`/`experts` hand the options after `--` to every run, and
`ratio` starts LAIfO and PatchAIL-W together only after the expert videos are rendered (and
`alone` its runs one after another, `versus` one algo under two settings side by side; `ppo`
a PPO expert that `watch` waits for); a `collect` neither fails nor packs half-written files
while runs write, counts Warp's overflow warnings in each log, and a failed one does not end a
`watch`. Here, `recut` cuts the package bundle into parts that fit a call."""

import contextlib
import filecmp
import hashlib
import os
import shutil
import subprocess
import time

import pytest

RUN_SH = os.path.join(os.path.dirname(__file__), "..", "results", "run.sh")


def sh(cmd, base, cwd=None):
    # watch: a minute of 1 s; ingest: the expert runs to ship under base, not in the machine's /tmp
    env = {**os.environ, "LAIFO_RUNS": str(base), "LAIFO_WATCH_S": "1", "LAIFO_INGEST": f"{base}/ingest"}
    out = subprocess.run(["bash", "-c", cmd], env=env, cwd=cwd, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout


def same_tree(a, b):
    cmp = filecmp.dircmp(a, b)
    assert not cmp.left_only and not cmp.right_only and not cmp.diff_files, (cmp.left_only, cmp.right_only)
    for sub in cmp.common_dirs:
        same_tree(os.path.join(a, sub), os.path.join(b, sub))


def test_a_carried_run_is_rebuilt_byte_for_byte_with_only_its_newest_checkpoint(tmp_path):
    gpu, later = tmp_path / "gpu", tmp_path / "next_gpu"
    run = gpu / "runs" / "r1"
    (run / "checkpoints" / "frame_000000010000").mkdir(parents=True)
    (run / "checkpoints" / "frame_000000020000").mkdir()
    (run / "policies").mkdir()
    (run / "checkpoints" / "frame_000000010000" / "older").write_bytes(b"old")
    (run / "checkpoints" / "frame_000000020000" / "d").write_bytes(os.urandom(40 << 20))  # 3 parts of 15 MiB
    (run / "metrics.csv").write_text("frame,lane\n0,0\n")
    first = sh(f"bash {RUN_SH} carry r1 {tmp_path}/call1 2", gpu)
    assert "frame_000000020000, 3 parts" in first and "1 parts still to carry" in first
    assert "0 parts still to carry" in sh(f"bash {RUN_SH} carry r1 {tmp_path}/call2 2", gpu)
    assert sorted(os.listdir(tmp_path / "call2")) == ["r1.SHA256", "r1.part_02"]

    sh(f"bash {RUN_SH} bring {tmp_path}/here {tmp_path}/call1 {tmp_path}/call2", gpu)
    want = tmp_path / "want"
    (want / "checkpoints").mkdir(parents=True)
    sh(f"cp -r {run}/metrics.csv {run}/policies {want}/ && cp -r {run}/checkpoints/frame_000000020000 "
       f"{want}/checkpoints/", gpu)
    same_tree(want, tmp_path / "here" / "r1")

    sent = sh(f"bash {RUN_SH} send {tmp_path}/here/r1 {tmp_path}/parts", gpu)
    assert "1 part(s)" in sent
    placed = sh(f"source {tmp_path}/parts/1/place.sh", later)
    assert "placed" in placed
    same_tree(want, later / "runs" / "r1")


def test_bring_refuses_parts_that_do_not_make_the_run(tmp_path):
    gpu = tmp_path / "gpu"
    (gpu / "runs" / "r1" / "checkpoints" / "frame_000000010000").mkdir(parents=True)
    (gpu / "runs" / "r1" / "checkpoints" / "frame_000000010000" / "d").write_bytes(os.urandom(20 << 20))
    sh(f"bash {RUN_SH} carry r1 {tmp_path}/call1 1", gpu)  # the second of two parts never came
    out = subprocess.run(["bash", RUN_SH, "bring", str(tmp_path / "here"), str(tmp_path / "call1")],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "parts missing or mixed" in out.stderr
    assert not (tmp_path / "here" / "r1").exists()


def test_watch_stops_once_no_run_is_left(tmp_path):
    """A watch call on a lent machine whose runs have died ends after one collect, instead of
    spending the rest of the call's device time; a collect before any run has made its
    directory (while the expert videos render) still writes the archive."""
    out = sh(f"bash {RUN_SH} watch {tmp_path}/out 5", tmp_path)
    assert "no run, expert render or ship is left: watch stops" in out and (tmp_path / "out" / "runs.tar.gz").exists()


@contextlib.contextmanager
def expert_render(command="render cup_catch"):
    """A process that `watch` takes for an expert render (`ratio` and `alone` run one before their
    runs) or, with `command="ship RUN"`, for shipping an expert before runs that render from it."""
    render = subprocess.Popen(["bash", "-c", f'exec -a "python -m laifo_jax.experts {command}" sleep 120'])
    try:
        yield
    finally:
        render.kill()


def stand_in(tmp_path, name, script):
    """`name` on PATH as a bash `script`: the PATH setting that puts it before the real one."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    (bin_dir / name).write_text(f"#!/bin/bash\n{script}\n")
    (bin_dir / name).chmod(0o755)
    return f"PATH={bin_dir}:$PATH"


@pytest.mark.parametrize("command", ["render cup_catch", "ship /tmp/laifo_runs/runs/humanoid_walk_expert_gpu_1"])
def test_watch_goes_on_while_the_expert_videos_render(tmp_path, command):
    """`ratio` renders the expert videos before any train.py starts: a watch begun then keeps
    watching (it stopped at its first look, on an H100, and the machine nearly went back). So it
    does while a PPO expert, its run over, is shipped for the runs that follow."""
    with expert_render(command):
        out = sh(f"bash {RUN_SH} watch {tmp_path}/out 1", tmp_path)
    assert "watch stops" not in out and (tmp_path / "out" / "runs.tar.gz").exists()


def tar_on_path(tmp_path, status):
    """A `tar` that does the real one's work, then exits with `status` (1: "file changed as we read it")."""
    real = subprocess.run(["bash", "-c", "command -v tar"], capture_output=True, text=True).stdout.strip()
    return stand_in(tmp_path, "tar", f'{real} "$@"\nexit {status}')


def test_collect_keeps_an_archive_while_runs_write_and_leaves_out_half_written_files(tmp_path):
    """On an H200 a policy mid-save (`.lane1_best.npz.XXXX.tmp`) changed as tar read it: tar's status
    1 failed the collect, so that minute's archive was never renamed into place."""
    policies = tmp_path / "runs" / "r1" / "policies"
    policies.mkdir(parents=True)
    (tmp_path / "runs" / "r1" / "metrics.csv").write_text("frame,lane\n0,0\n")
    (policies / ".lane1_best.npz.vtf9yyth.tmp").write_bytes(b"half a policy")
    sh(f"{tar_on_path(tmp_path, 1)} bash {RUN_SH} collect {tmp_path}/out", tmp_path)
    names = sh(f"tar -tzf {tmp_path}/out/runs.tar.gz", tmp_path).split()
    assert "runs/r1/metrics.csv" in names and not any(n.endswith(".tmp") for n in names)
    assert not (tmp_path / "out" / "runs.tar.gz.tmp").exists()


def test_a_failed_collect_does_not_end_the_watch(tmp_path):
    """The watch that met that failure ended its call there, minutes early, and the machine goes
    back 30 s after a call ends: a collect that fails is reported and the watch goes on."""
    with expert_render():
        out = sh(f"{tar_on_path(tmp_path, 2)} bash {RUN_SH} watch {tmp_path}/out 2", tmp_path)
    assert out.count("collect failed (exit 2), watch goes on") == 2


def test_bc_and_experts_pass_options_after_the_tasks_to_every_run(tmp_path):
    """`bc TASK ... -- OPTIONS` (an ablation such as --no-augment) and `experts` start one
    detached train.py per task with the options; a `python` on PATH stands in for train.py."""
    path = stand_in(tmp_path, "python", 'echo "$@" > "$LAIFO_RUNS/args_$3_$5"')  # train.py --env TASK --algo ALGO
    sh(f"{path} bash {RUN_SH} bc cup_catch walker_walk -- --no-augment --replay-capacity 100000", tmp_path)
    sh(f"{path} bash {RUN_SH} experts hopper_stand -- --frames 2000", tmp_path)
    sh(f"{path} bash {RUN_SH} bc cartpole_swingup", tmp_path)
    want = {"args_cup_catch_bc": "--num-seeds 3 --no-augment --replay-capacity 100000",
            "args_walker_walk_bc": "--num-seeds 3 --no-augment --replay-capacity 100000",
            "args_hopper_stand_expert": "--num-eval-episodes 20 --frames 2000",
            "args_cartpole_swingup_bc": "--num-seeds 3 --device gpu"}
    for _ in range(100):  # the runs are detached
        if all((tmp_path / name).exists() for name in want):
            break
        time.sleep(0.1)
    for name, options in want.items():
        assert options in (tmp_path / name).read_text(), (name, (tmp_path / name).read_text())


def python_calls(tmp_path, command, n, then=""):
    """The first `n` calls of `python` (a stand-in on PATH, which records its memory fraction and
    arguments, in order, then runs the bash `then`) that the detached runs of a run.sh `command`
    make (with any other stand-ins made before it)."""
    path = stand_in(tmp_path, "python", f'echo "$XLA_PYTHON_CLIENT_MEM_FRACTION $@" >> "$LAIFO_RUNS/calls"\n{then}')
    sh(f"{path} bash {RUN_SH} {command}", tmp_path)
    calls = tmp_path / "calls"
    for _ in range(100):  # detached
        if calls.exists() and len(calls.read_text().splitlines()) == n:
            break
        time.sleep(0.1)
    return calls.read_text().splitlines()


def test_ratio_renders_the_expert_videos_before_starting_laifo_and_patchail_together(tmp_path):
    """Both runs of the wall-clock ratio start after `experts render`, under one start time
    (their run names), with the options after `--`; a `python` on PATH stands in for both."""
    render, *runs = python_calls(tmp_path, "ratio cup_catch -- --seed 1 --num-worlds 2", 3)
    assert render == "0.5 -m laifo_jax.experts render cup_catch"
    runs = sorted(line.split()[1:] for line in runs if line.startswith("0.3 "))
    assert [r[:4] for r in runs] == [["train.py", "--env", "cup_catch", "--algo"]] * 2
    assert [r[4] for r in runs] == ["laifo", "patchail"]
    for r in runs:
        assert " ".join(r[5:9]) == "--seed 1 --num-worlds 2", r
    out_dirs = [r[r.index("--out-dir") + 1] for r in runs]
    assert out_dirs[0].split("_gpu_")[1] == out_dirs[1].split("_gpu_")[1], out_dirs


def test_versus_runs_one_algo_under_two_settings_side_by_side_after_the_expert_videos(tmp_path):
    """`versus TASK ALGO "A" "B"` (an ablation): the videos first, then two runs of ALGO started in the
    same minute, one with each set of options, each under a name and log of its own."""
    render, *runs = python_calls(tmp_path, 'versus cartpole_balance laifo "--num-seeds 4 --num-worlds 1" '
                                 '"--num-seeds 4 --num-worlds 2"', 3)
    assert render == "0.5 -m laifo_jax.experts render cartpole_balance"
    runs = sorted(r.split() for r in runs)
    assert [r[:7] for r in runs] == [["0.4", "train.py", "--env", "cartpole_balance", "--algo", "laifo", "--num-seeds"]] * 2
    assert [" ".join(r[8:10]) for r in runs] == ["--num-worlds 1", "--num-worlds 2"]
    out_dirs = sorted(r[r.index("--out-dir") + 1] for r in runs)
    assert out_dirs[0][:-2] == out_dirs[1][:-2] and [d[-2:] for d in out_dirs] == ["_a", "_b"], out_dirs
    for d in out_dirs:  # the stand-in writes nothing, but the shell made each run's log
        assert (tmp_path / "logs" / f"{os.path.basename(d)}.log").exists()


@pytest.mark.parametrize("options", [["--num-worlds", "1"], ["--num-worlds", "1", "--num-worlds", "2"]])
def test_versus_needs_each_set_of_options_quoted_as_one_argument(tmp_path, options):
    """Unquoted options start nothing: not even two words, which would pass as two sets."""
    out = subprocess.run(["bash", RUN_SH, "versus", "cartpole_balance", "laifo", *options],
                         env={**os.environ, "LAIFO_RUNS": str(tmp_path)}, capture_output=True, text=True)
    assert out.returncode == 2 and "each set of train.py options quoted as one argument" in out.stderr, out.stderr
    assert not (tmp_path / "logs").exists()


def test_alone_renders_the_expert_videos_then_gives_the_card_to_one_run(tmp_path):
    render, run = python_calls(tmp_path, "alone cup_catch lail -- --num-seeds 3 --num-worlds 2", 2)
    assert render == "0.5 -m laifo_jax.experts render cup_catch"
    assert run.startswith("0.85 train.py --env cup_catch --algo lail --num-seeds 3 --num-worlds 2 --device gpu"), run


def test_alone_runs_several_algos_one_after_another_each_with_the_options(tmp_path):
    """`alone TASK ALGO ALGO -- OPTIONS` (the wall-clock ratio from runs each alone on the card): the
    expert videos once, then each run starts only after the one before it has ended, even one that
    failed; the stand-in for train.py logs its end, and LAIfO's fails."""
    calls = python_calls(tmp_path, "alone cartpole_balance laifo patchail -- --frames 30000", 6,
                         then='sleep 0.3; echo "end $5" >> "$LAIFO_RUNS/calls"; [ "$5" != laifo ]')
    render, render_end, laifo, laifo_end, patchail, patchail_end = calls
    assert render == "0.5 -m laifo_jax.experts render cartpole_balance" and render_end == "end "
    assert laifo.startswith("0.85 train.py --env cartpole_balance --algo laifo --frames 30000 --device gpu"), laifo
    assert patchail.startswith("0.85 train.py --env cartpole_balance --algo patchail --frames 30000"), patchail
    assert (laifo_end, patchail_end) == ("end laifo", "end patchail")
    for _ in range(100):  # the failure is reported in the detached chain's log
        log = tmp_path / "logs" / "alone_cartpole_balance.log"
        if log.exists() and "failed" in log.read_text():
            break
        time.sleep(0.1)
    assert "cartpole_balance laifo: failed (exit 1)" in log.read_text()


def test_alone_needs_an_algo_and_the_options_after_a_double_dash(tmp_path):
    def alone(*args):
        return subprocess.run(["bash", RUN_SH, "alone", "cup_catch", *args], env={**os.environ, "LAIFO_RUNS": str(tmp_path)},
                              capture_output=True, text=True)
    out = alone("--", "--num-seeds", "3")
    assert out.returncode == 2 and "name at least one algo" in out.stderr, out.stderr
    out = alone("lail", "--num-seeds", "3")  # nothing started: the options would have run as algos
    assert out.returncode == 2 and "'--num-seeds' is not an algo; train.py's options go after --" in out.stderr, out.stderr
    assert not (tmp_path / "logs" / "alone_cup_catch.log").exists()


def test_alone_renders_no_expert_videos_for_an_agent_that_needs_none(tmp_path):
    """DrQ-v2 learns from the task reward alone: it starts at once, no expert videos rendered first."""
    run, = python_calls(tmp_path, "alone humanoid_walk drqv2 -- --num-seeds 1", 1)
    assert run.startswith("0.85 train.py --env humanoid_walk --algo drqv2 --num-seeds 1"), run


def test_ppo_starts_a_state_expert_that_watch_waits_for_and_collect_packs(tmp_path):
    """`ppo TASK... -- OPTIONS` starts laifo_jax.ppo alone on the card for each task in turn, in a
    run named like the DDPG experts' (so `collect` packs its best policy), then ships it there and
    renders its videos, before the next task; `watch` counts it as running, and `collect` packs the file
    shipped there, which `ingest` points to."""
    stand_in(tmp_path, "cp", "exit 0")  # the stand-in python ships nothing: the shipped file is made below
    calls = python_calls(tmp_path, "ppo humanoid_walk humanoid_run -- --num-worlds 1024", 6)
    assert [c.split()[2:4] for c in calls] == [["laifo_jax.ppo", "--env"], ["laifo_jax.experts", "ship"],
                                               ["laifo_jax.experts", "render"]] * 2, calls
    assert calls[3].startswith("0.85 -m laifo_jax.ppo --env humanoid_run --num-worlds 1024 --out-dir "), calls
    assert calls[5] == "0.5 -m laifo_jax.experts render humanoid_run", calls
    run, ship, render = calls[:3]
    assert run.startswith("0.85 -m laifo_jax.ppo --env humanoid_walk --num-worlds 1024 --out-dir "), run
    out_dir = run.split("--out-dir ")[1]
    assert out_dir.startswith(f"{tmp_path}/runs/humanoid_walk_expert_gpu_"), out_dir
    assert ship == f"0.3 -m laifo_jax.experts ship {out_dir}", ship
    assert render == "0.5 -m laifo_jax.experts render humanoid_walk", render
    name = os.path.basename(out_dir)
    best = tmp_path / "runs" / name / "policies" / "lane0_best.npz"
    best.parent.mkdir(parents=True)
    best.write_bytes(b"a policy")
    (tmp_path / "runs" / name / "metrics.csv").write_text("frame,lane\n0,0\n")
    (tmp_path / "runs" / name / "shipped").mkdir(exist_ok=True)  # ppo_ship may have made it
    (tmp_path / "runs" / name / "shipped" / "humanoid_walk.npz").write_bytes(b"the policy, measured")
    ppo = subprocess.Popen(["bash", "-c", f'exec -a "python -m laifo_jax.ppo --env humanoid_walk --out-dir {out_dir}" '
                                          "sleep 120"])
    try:
        out = sh(f"bash {RUN_SH} watch {tmp_path}/out 1", tmp_path)
    finally:
        ppo.kill()
    assert "watch stops" not in out
    listing = subprocess.run(["tar", "-tzf", str(tmp_path / "out" / "policies.tar.gz")], capture_output=True,
                             text=True).stdout
    assert f"{name}/policies/lane0_best.npz" in listing and f"{name}/shipped/humanoid_walk.npz" in listing
    here = tmp_path / "here"
    here.mkdir()
    (here / "results").mkdir()
    shutil.copy(RUN_SH, here / "results" / "run.sh")
    out = sh(f"bash results/run.sh ingest {tmp_path}/out", tmp_path, cwd=here)
    assert f"shipped there: {tmp_path}/ingest/{name}/shipped/humanoid_walk.npz" in out, out


def test_ppo_goes_on_to_the_next_task_when_one_fails(tmp_path):
    """A PPO run that fails (here humanoid_stand's) is neither shipped nor rendered, the log says so,
    and the next task still gets its expert."""
    stand_in(tmp_path, "cp", "exit 0")
    calls = python_calls(tmp_path, "ppo humanoid_stand humanoid_run", 4,
                         then='case "$*" in *"--env humanoid_stand"*) exit 3;; esac')
    assert [c.split()[2:5] for c in calls] == [["laifo_jax.ppo", "--env", "humanoid_stand"],
                                               ["laifo_jax.ppo", "--env", "humanoid_run"],
                                               ["laifo_jax.experts", "ship", calls[1].split("--out-dir ")[1]],
                                               ["laifo_jax.experts", "render", "humanoid_run"]], calls
    for _ in range(100):  # the log line follows the failed call
        log = (tmp_path / "logs" / "ppo.log").read_text()
        if log:
            break
        time.sleep(0.1)
    assert "humanoid_stand: PPO, ship or render failed (exit 3)" in log, log


def test_collect_counts_warp_overflow_warnings_and_keeps_them_out_of_the_tail(tmp_path):
    """Warp reports a dropped contact only by printing, once per step: in a humanoid log they
    filled five of the six tail lines collect showed, and were not counted."""
    (tmp_path / "logs").mkdir()
    warning = ("broadphase overflow - please increase nconmax beyond 32 or naconmax beyond 32\n"
               "To disable the print warning: m.opt.warn_overflow &= ~mjw.OverflowType.BROADPHASE (or = 0 for all)\n")
    (tmp_path / "logs" / "a.log").write_text("frame 10,000\n" + 3 * warning + "frame 20,000\n" + 2 * warning)
    (tmp_path / "logs" / "b.log").write_text("frame 10,000\n")
    out = sh(f"bash {RUN_SH} collect {tmp_path}/out", tmp_path)
    a, b = out.split("== ")[1:]
    assert "!! 5 Warp overflow warnings" in a and "frame 10,000\nframe 20,000" in a and "please increase" not in a
    assert "!!" not in b


def fake_bundle(root, n_parts, part_bytes):
    """A bundle as ../shared/device/bundle.sh leaves it: ROOT/pK/part_{K-1} with stage.sh, NPARTS and
    SHA256 beside each, the SHA256 of the joined parts also in ROOT; returns the joined bytes."""
    parts = [os.urandom(part_bytes) for _ in range(n_parts)]
    whole = b"".join(parts)
    digest = hashlib.sha256(whole).hexdigest()
    root.mkdir()
    (root / "SHA256").write_text(digest + "\n")
    for k, data in enumerate(parts, 1):
        d = root / f"p{k}"
        d.mkdir()
        (d / f"part_{k - 1}").write_bytes(data)
        (d / "stage.sh").write_text("# stage\n")
        (d / "NPARTS").write_text(f"{n_parts}\n")
        (d / "SHA256").write_text(digest + "\n")
    return whole


def test_recut_cuts_the_bundle_into_smaller_parts_that_join_into_it(tmp_path):
    """bundle.sh's 60-MiB parts do not fit a call beside the working tree: `recut` cuts them again,
    each new part with its stage.sh, the bundle's SHA256 and the new count. Ten parts: p10 must
    join last, though it sorts before p2."""
    dev = tmp_path / ".device"
    whole = fake_bundle(dev, 10, 700)
    sh(f"bash {RUN_SH} recut {dev} 2K", tmp_path)
    assert sorted(os.listdir(dev)) == ["SHA256", "p1", "p2", "p3", "p4"]  # 7000 bytes in 2-KiB parts
    joined = b""
    for k in range(1, 5):
        d = dev / f"p{k}"
        (part,) = [f for f in os.listdir(d) if f.startswith("part_")]
        assert sorted(os.listdir(d)) == ["NPARTS", "SHA256", part, "stage.sh"]
        assert (d / "NPARTS").read_text() == "4\n" and (d / "SHA256").read_text() == (dev / "SHA256").read_text()
        assert (d / "stage.sh").read_text() == "# stage\n"
        joined += (d / part).read_bytes()
    assert joined == whole


def test_recut_refuses_parts_that_do_not_make_the_bundle_and_keeps_them(tmp_path):
    dev = tmp_path / ".device"
    fake_bundle(dev, 3, 500)
    os.remove(dev / "p2" / "part_1")
    kept = tmp_path / "kept"
    shutil.copytree(dev, kept)
    out = subprocess.run(["bash", RUN_SH, "recut", str(dev), "200"], capture_output=True, text=True)
    assert out.returncode != 0 and "do not join into the bundle" in out.stderr and "bundle.sh" in out.stderr
    same_tree(kept, dev)  # nothing cut, nothing removed, no scratch folder left
