"""End-to-end training throughput: frames/s of the on-device LAIfO loop, K lanes at once.

    python benchmarks/training.py                       # cheetah_run, K in {1, 4}
    python benchmarks/training.py --task walker_walk --lanes 1 2 4 8 --worlds 1
    python benchmarks/training.py --lanes 8 --devices 1 2    # 8 seeds on 1 GPU, then split over 2
    python benchmarks/training.py --lanes 1 --worlds 1 2 --processes 1 2  # 1 or 2 envs per seed; 1 or 2
                                                                          # such processes on one card

Each K runs in its own process (so that peak device memory is its own): a Trainer with
K vmapped lanes and W worlds per lane at the paper's sizes (batch 256, hidden 1024, 84x84x9,
100 expert episodes of random frames: a throughput test, not a result). One chunk of
`seed_frames` frames without updates compiles the loop and fills the buffer; the timed
chunk is the same length, now with one update per 2 frames, as in the paper's steady state.
One evaluation (10 episodes of 1000 steps per lane, in parallel) is timed too; the
1M-frame wall-clock adds 100 of them (eval every 10k frames).

With P processes, P copies of the same configuration run side by side on one card (as
results/run.sh runs LAIfO beside LAIL); each waits for the others to finish compiling, so
that their timed chunks start together, and the table gives each one's frames/s (the mean
over the P) and their sum.
"""

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import common  # first: puts the repository root on sys.path
import jax
import jax.numpy as jnp

import laifo_jax as lj
from laifo_jax import loop


TINY = dict(frame_size=32, batch_size=8, hidden_dim=32, feature_dim=8, seed_frames=40,
            num_expl_steps=20, num_expert_episodes=2, episode_steps=30, num_eval_episodes=2)


def wait_for_all(barrier: pathlib.Path, parties: int, timeout_s: float = 900.0) -> None:
    """Mark this process ready in `barrier` and wait until `parties` processes are."""
    (barrier / str(os.getpid())).touch()
    deadline = time.monotonic() + timeout_s
    while len(list(barrier.iterdir())) < parties:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{barrier}: only {len(list(barrier.iterdir()))} of {parties} processes compiled "
                               f"within {timeout_s:.0f} s; one of them probably failed (see its output)")
        time.sleep(0.05)


def one(task: str, k: int, w: int, capacity: int, tiny: bool, devices: int = 1, lane_updates: str = "map",
        barrier: pathlib.Path | None = None, parties: int = 1) -> dict:
    cfg = lj.Config.for_task(task, num_worlds=w, replay_capacity=capacity, **(TINY if tiny else {}))
    trainer = loop.Trainer(cfg, k, num_devices=devices, lane_updates=lane_updates)
    s = cfg.frame_size
    frames = jax.jit(lambda key: jax.random.randint(
        key, (cfg.num_expert_episodes, cfg.episode_steps + 1, s, s, 3), 0, 256).astype(jnp.uint8))(jax.random.key(1))
    expert = lj.replay.expert_from_config(cfg, frames)
    ts = trainer.init(jax.random.split(jax.random.key(0), k))
    steps = cfg.seed_frames // w
    t0 = time.perf_counter()
    ts, log = jax.block_until_ready(trainer.train_chunk(ts, expert, steps))
    compile_and_seed_s = time.perf_counter() - t0
    if barrier is not None:
        wait_for_all(barrier, parties)
    t0 = time.perf_counter()
    ts, log = jax.block_until_ready(trainer.train_chunk(ts, expert, steps))
    train_s = time.perf_counter() - t0
    updates = int(log.updated.sum()) * trainer.updates_per_step
    jax.block_until_ready(trainer.evaluate(ts.agent, jax.random.key(2)))
    t0 = time.perf_counter()
    returns = jax.block_until_ready(trainer.evaluate(ts.agent, jax.random.key(3)).returns)
    eval_s = time.perf_counter() - t0
    fps = steps * w / train_s
    return {"task": task, "lanes": k, "devices": devices, "lane_updates": lane_updates, "worlds": w, "capacity": capacity, "frames_per_s_per_lane": fps,
            "updates_per_s_per_lane": updates / train_s, "eval_s": eval_s,
            "compile_and_seed_s": compile_and_seed_s, "peak_gb": common.peak_memory_gb(),
            "finite": bool(jnp.all(jnp.isfinite(returns)) and jnp.all(jnp.isfinite(log.metrics["critic_loss"]))),
            "hours_1m": (1e6 / fps + 100 * eval_s) / 3600}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="cheetah_run")
    p.add_argument("--lanes", nargs="+", type=int, default=[1, 4])
    p.add_argument("--worlds", nargs="+", type=int, default=[1], help="envs per lane (paper: 1)")
    p.add_argument("--capacity", type=int, default=None,
                   help="replay slots per lane (default: 1M for one lane per device, 1.6M / L for L lanes "
                        "per device)")
    p.add_argument("--devices", nargs="+", type=int, default=[1],
                   help="local devices to split the lanes over (each K runs with each D that divides it)")
    p.add_argument("--lane-updates", choices=loop.LANE_UPDATES, default="map",
                   help="how each device runs its lanes' updates (Trainer(lane_updates=); map: train.py's "
                        "default for pixel agents)")
    p.add_argument("--processes", nargs="+", type=int, default=[1],
                   help="copies of each configuration run side by side on the same devices, timed together")
    p.add_argument("--tiny", action="store_true", help="tiny sizes: a CPU smoke test of this script, "
                   "writes nothing")
    p.add_argument("--one", type=int, nargs=3, default=None, help=argparse.SUPPRESS)  # K D W
    p.add_argument("--barrier", type=pathlib.Path, default=None, help=argparse.SUPPRESS)  # with --processes P
    args = p.parse_args(argv)
    if args.one is not None:
        k, d, w = args.one
        cap = args.capacity or min(1_000_000, 1_600_000 * d // k)
        parties = args.processes[0]  # in a child: how many copies, itself included, run side by side
        common.print_result(one(args.task, k, w, cap, args.tiny, d, args.lane_updates, args.barrier, parties))
        return
    device = common.device_name()
    # a table of processes side by side is a section of its own: it leaves the one-process figures standing
    side_by_side = ", processes side by side" if max(args.processes) > 1 else ""
    heading = f"## training loop, lane updates by {args.lane_updates}{side_by_side}: {device}"
    preamble = [
        f"{common.today()}, {device}; `{common.command('training.py', argv)}`. {args.task}, the whole "
        "loop on the device (act, physics, 84x84 render, replay write, one fused update per 2 frames "
        "per lane at batch 256), timed over one chunk of seed_frames frames after a compiling chunk. "
        "Expert frames are random (throughput only). 1M-frame minutes = 1M / frames/s + 100 evaluations. "
        "processes: copies of the configuration side by side on the card, timed together; frames/s per lane "
        "is the mean over them, total their sum, peak GB the largest one's.",
        "",
        "| lanes | devices | processes | lane updates | worlds/lane | replay slots/lane | frames/s per lane | "
        "frames/s total | updates/s per lane | one eval (s) | 1M frames (min) | peak GB (device 0) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    configs = [(k, d, w, n) for k in args.lanes for d in args.devices if k % d == 0 for w in args.worlds
               for n in args.processes]
    for k, d, w, n in configs:
        rows.append(measure_row(args, k, d, w, n))
        body = "\n".join([*preamble, *rows, ""])
        if not args.tiny:  # after every row: a run cut short (a lent machine taken back) keeps the rows it measured
            common.write_section(common.BENCHMARKS_MD, heading, body)
    print(body)


def run_together(cmd: list[str], n: int) -> list[tuple[tuple[str, str], int]]:
    """Run n copies of cmd at once; ((stdout, stderr), exit code) of each.

    If one copy fails, the others are stopped at once rather than left waiting at the barrier for it.
    """
    with tempfile.TemporaryDirectory() as logs:
        files = [(open(f"{logs}/{i}.out", "w+"), open(f"{logs}/{i}.err", "w+")) for i in range(n)]
        procs = [subprocess.Popen(cmd, stdout=out, stderr=err, text=True) for out, err in files]
        while any(proc.poll() is None for proc in procs):
            if any(proc.poll() for proc in procs):
                for proc in procs:
                    if proc.poll() is None:
                        proc.kill()
            time.sleep(1.0)
        outs = []
        for (out, err), proc in zip(files, procs):
            with out, err:
                out.seek(0)
                err.seek(0)
                outs.append(((out.read(), err.read()), proc.wait()))
    return outs


def measure_row(args, k: int, d: int, w: int, n: int) -> str:
    """One table row: n processes of K lanes on D devices with W worlds per lane, started together."""
    with tempfile.TemporaryDirectory() as barrier:
        cmd = [sys.executable, __file__, "--task", args.task, "--one", str(k), str(d), str(w),
               "--lane-updates", args.lane_updates, "--processes", str(n), "--barrier", barrier]
        cmd += ["--capacity", str(args.capacity)] if args.capacity else []
        cmd += ["--tiny"] if args.tiny else []
        outs = run_together(cmd, n)
    results = []
    for (stdout, stderr), code in outs:
        result = common.read_result(stdout)
        if code or result is None:
            print(stdout[-3000:], stderr[-3000:], file=sys.stderr)
        else:
            results.append(result)
    if len(results) < n:
        codes = ", ".join(str(code) for _, code in outs)
        return f"| {k} | {d} | {n} | {args.lane_updates} | {w} | failed (exits {codes}) | | | | | | |"
    print(results, flush=True)
    fps = [r["frames_per_s_per_lane"] for r in results]
    peaks = [r["peak_gb"] for r in results if r["peak_gb"] is not None]
    peak = f"{max(peaks):.1f}" if peaks else "n/a"
    return (f"| {k} | {d} | {n} | {args.lane_updates} | {w} | {results[0]['capacity']:,} | {sum(fps) / n:,.0f} | "
            f"{k * sum(fps):,.0f} | {sum(r['updates_per_s_per_lane'] for r in results) / n:,.0f} | "
            f"{max(r['eval_s'] for r in results):.1f} | {max(r['hours_1m'] for r in results) * 60:.0f} | {peak} |")


if __name__ == "__main__":
    main()
