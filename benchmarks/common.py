"""Shared by the benchmark scripts: import path, device name, BENCHMARKS.md sections."""

import datetime
import json
import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as `python benchmarks/x.py` from anywhere
    sys.path.insert(0, str(ROOT))

# Where the scripts write their sections; LAIFO_BENCHMARKS_MD redirects them (e.g. to a
# file outside a working tree that is being synced while a long benchmark runs).
BENCHMARKS_MD = pathlib.Path(os.environ.get("LAIFO_BENCHMARKS_MD", ROOT / "BENCHMARKS.md"))


def device_name() -> str:
    from laifo_jax.provenance import device_description

    return device_description()


def today() -> str:
    return datetime.date.today().isoformat()


def command(script: str, argv) -> str:
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join(["python", f"benchmarks/{script}", *args])


def timeit(fn, *args, n=20):
    """(mean ms of `n` calls of fn(*args) after one warm-up call, the last output)."""
    import time

    import jax

    out = jax.block_until_ready(fn(*args))
    t = time.perf_counter()
    for _ in range(n):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / n * 1e3, out


def peak_memory_gb():
    """Peak device memory in GB so far, or None where the backend does not report it."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 1e9


_RESULT = "RESULT "  # how a benchmark's child process hands its figures to the parent, one line of JSON


def print_result(result: dict) -> None:
    """In a benchmark's child process: print its figures as the line `read_result` finds."""
    print(_RESULT + json.dumps(result), flush=True)


def read_result(stdout: str):
    """The last `RESULT {json}` line a benchmark's child process printed, as a dict; None if none."""
    lines = [line for line in stdout.splitlines() if line.startswith(_RESULT)]
    return json.loads(lines[-1][len(_RESULT):]) if lines else None


def write_section(path: pathlib.Path, heading: str, body: str) -> None:
    """Replace (or append) the section under `heading` in a markdown file, atomically."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    out, skipping, replaced = [], False, False
    for line in text.splitlines():
        if line == heading:
            out += [heading, *body.rstrip("\n").splitlines(), ""]  # the blank line before the next section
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
