"""Where a file came from: the code version and the device, recorded in what we write."""

from __future__ import annotations

import functools
import os
import platform
import subprocess


_CPUINFO = "/proc/cpuinfo"  # the CPU's name and flags (tests point it at a file of their own)


@functools.lru_cache(maxsize=None)
def code_version() -> str:
    """'laifo-jax 0.1.0' plus the git commit (and '+dirty') when run from a checkout."""
    from laifo_jax import __version__

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        commit = subprocess.run(["git", "-C", root, "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return f"laifo-jax {__version__}"
    return f"laifo-jax {__version__} (git {commit}{'+dirty' if dirty else ''})"


def _cpuinfo() -> dict:
    """{key: value} of /proc/cpuinfo's lines, the first of each key ({} if unreadable): one read
    for all the fields a caller needs."""
    try:
        with open(_CPUINFO) as f:
            lines = f.read().splitlines()
    except OSError:
        return {}
    fields = {}
    for key, _, value in (line.partition(":") for line in lines):
        fields.setdefault(key.strip(), value.strip())
    return fields


def device_description() -> str:
    """The card or CPU JAX runs on, e.g. 'GPU: NVIDIA H100 80GB HBM3'."""
    import jax

    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return f"GPU: {dev.device_kind}"
    cpu = _cpuinfo().get("model name") or platform.processor() or "CPU"
    n = jax.local_device_count()
    return f"CPU: {cpu}, {n} JAX device{'' if n == 1 else 's'}, {len(os.sched_getaffinity(0))} cores"


def cpu_identity() -> str | None:
    """The x86 CPU's vendor, family and model and the widest SIMD extension it offers to XLA's
    code generator, e.g. 'AuthenticAMD family 26 model 2, avx512f' (None where /proc/cpuinfo
    names none of them, as on ARM, or is unreadable). A cloud CPU's model name can be only
    'AMD EPYC', yet two such CPUs can round a policy's float32 matmuls, or JAX physics,
    differently, and with it move the 100-episode return of an expert whose episodes are
    chaotic (walker_stand: results/gaps.md)."""
    info = _cpuinfo()
    flags = info.get("flags", "").split()
    extension = next((ext for ext in ("avx512f", "avx2", "avx", "sse4_2") if ext in flags), None)
    vendor, family, model = (info.get(k) for k in ("vendor_id", "cpu family", "model"))
    chip = f"{vendor or 'x86'} family {family} model {model}" if family and model else None
    return ", ".join(part for part in (chip, extension) if part) or None


# What a run's numbers depend on; recorded in every run's config.json.
_PACKAGES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "chex", "mujoco", "mujoco-mjx", "warp-lang",
             "dm-control", "brax", "numpy")


def package_versions() -> dict:
    """{package: version} of the installed packages a run depends on, plus Python's."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
