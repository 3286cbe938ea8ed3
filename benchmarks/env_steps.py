"""Env throughput: frames/s of physics + render + frame stacking, N worlds at once.

    python benchmarks/env_steps.py                       # CPU defaults: N in {1, 16}
    python benchmarks/env_steps.py --worlds 1 16 256 1024 --steps 200

Each measurement runs `--steps` env steps with uniform random actions inside one
jitted `lax.scan` (the shape the training loop has), after a warm-up call that
compiles it and Warp's kernels. frames/s = worlds * steps / seconds. The table is
printed and written into BENCHMARKS.md under a heading naming the device after every
measurement, so a run stopped by a time limit keeps what it measured ("-": not reached).
"""

import argparse
import pathlib
import time

import common  # first: puts the repository root on sys.path
import jax

import envs


def measure(task: str, worlds: int, steps: int) -> float:
    env = envs.make(task, worlds)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (worlds, env.action_size), minval=-1, maxval=1)
            s = env.step(s, a)
            return s, s.pixels[:, 0, 0, 0]
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    state = env.reset(jax.random.key(0))
    state, _ = jax.block_until_ready(run(state, jax.random.key(1)))  # compile + warm up
    t0 = time.perf_counter()
    state, out = jax.block_until_ready(run(state, jax.random.key(2)))
    return worlds * steps / (time.perf_counter() - t0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["cheetah_run", "walker_walk", "quadruped_walk"])
    p.add_argument("--worlds", nargs="+", type=int, default=[1, 16])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--output", type=pathlib.Path, default=common.BENCHMARKS_MD)
    args = p.parse_args(argv)

    device = common.device_name()
    head = [f"{common.today()}, {device}; `{common.command('env_steps.py', argv)}`. frames/s (physics + 84x84 "
            f"render + stack), {args.steps} steps in one jitted scan after a warm-up.", "",
            "| task | " + " | ".join(f"N={n}" for n in args.worlds) + " |", "|---|" + "---|" * len(args.worlds)]
    cells = {task: ["-"] * len(args.worlds) for task in args.tasks}

    def section() -> str:  # the fixed head, then the rows measured so far
        return "\n".join([*head, *(f"| {t} | " + " | ".join(c) + " |" for t, c in cells.items()), ""])

    for task in args.tasks:
        for i, n in enumerate(args.worlds):
            fps = measure(task, n, args.steps)
            print(f"{task:16s} N={n:5d}  {fps:10.1f} frames/s", flush=True)
            cells[task][i] = f"{fps:,.0f}"
            common.write_section(args.output, f"## envs: {device}", section())
    print(section())


if __name__ == "__main__":
    main()
