"""Env throughput: frames/s of physics + render + frame stacking, N worlds at once.

    python benchmarks/envs.py                       # CPU defaults: N in {1, 16}
    python benchmarks/envs.py --worlds 1 16 256 1024 --steps 200

Each measurement runs `--steps` env steps with uniform random actions inside one
jitted `lax.scan` (the shape the training loop has), after a warm-up call that
compiles it and Warp's kernels. frames/s = worlds * steps / seconds. The table is
printed and written into BENCHMARKS.md under a heading naming the device.
"""

import argparse
import datetime
import pathlib
import platform
import sys
import time

import jax

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Run as a script, this file's folder comes first on sys.path and its own name would
# shadow the `envs` package; look in the repository root instead.
sys.path[:] = [str(ROOT)] + [p for p in sys.path if pathlib.Path(p or ".").resolve() != ROOT / "benchmarks"]

import envs  # noqa: E402


def device_name() -> str:
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        cpu = platform.processor() or "CPU"
        try:
            for line in open("/proc/cpuinfo"):
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        return f"CPU: {cpu}, {jax.local_device_count()} JAX device, {len(__import__('os').sched_getaffinity(0))} cores"
    return f"GPU: {dev.device_kind}"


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


def write_section(path: pathlib.Path, heading: str, body: str) -> None:
    """Replace (or append) the section under `heading` in a markdown file, atomically."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    lines = text.splitlines()
    out, skipping, replaced = [], False, False
    for line in lines:
        if line == heading:
            out += [heading, *body.rstrip("\n").splitlines()]
            skipping = replaced = True
            continue
        if skipping and line.startswith("## "):
            skipping = False
        if not skipping:
            out.append(line)
    if not replaced:
        out += ["", heading, *body.rstrip("\n").splitlines()]
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(out).rstrip("\n") + "\n")
    tmp.replace(path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["cheetah_run", "walker_walk", "quadruped_walk"])
    p.add_argument("--worlds", nargs="+", type=int, default=[1, 16])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--output", type=pathlib.Path, default=ROOT / "BENCHMARKS.md")
    args = p.parse_args(argv)

    device = device_name()
    rows = []
    for task in args.tasks:
        cells = []
        for n in args.worlds:
            fps = measure(task, n, args.steps)
            print(f"{task:16s} N={n:5d}  {fps:10.1f} frames/s", flush=True)
            cells.append(f"{fps:,.0f}")
        rows.append(f"| {task} | " + " | ".join(cells) + " |")
    date = datetime.date.today().isoformat()
    cmd = "python benchmarks/envs.py " + " ".join(sys.argv[1:] if argv is None else argv)
    body = "\n".join([
        f"{date}, {device}; `{cmd.strip()}`. frames/s (physics + 84x84 render + stack),",
        f"{args.steps} steps in one jitted scan after a warm-up.", "",
        "| task | " + " | ".join(f"N={n}" for n in args.worlds) + " |",
        "|---|" + "---|" * len(args.worlds), *rows, ""])
    print(body)
    write_section(args.output, f"## envs: {device}", body)


if __name__ == "__main__":
    main()
