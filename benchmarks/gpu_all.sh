#!/bin/bash
# Every GPU figure of BENCHMARKS.md, one script after the other (about 15 minutes on an
# H100, most of it compiling). Run from the repository root; each script rewrites its own
# section of BENCHMARKS.md with the card and date.
set -u
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # peak memory = what the run needs
python benchmarks/training.py --task cheetah_run --lanes 1 4  # lanes' updates by lax.map (the default)
python benchmarks/training.py --task cheetah_run --lanes 4 --lane-updates vmap
python benchmarks/update_step.py --lanes 2 4
python benchmarks/env_steps.py --worlds 1 16 256 1024 --steps 100
# The reference PyTorch agent against ours, where REFERENCE_DIR names a checkout of it. Its env
# renders through MuJoCo's OpenGL: EGL on the GPU (MUJOCO_GL=egl, the default) where the host makes
# an EGL context, else Mesa's software OSMesa (MUJOCO_GL=osmesa); with neither, its frame is timed
# without the render and its loop not at all (the table says so). .gl holds the GL packages where
# `bash benchmarks/gl.sh download` put them (carried here; the lent hosts have none of their own).
[ -n "${REFERENCE_DIR:-}" ] && (
  [ -d .gl ] && source benchmarks/gl.sh unpack .gl
  python benchmarks/reference.py --reference-dir "$REFERENCE_DIR" --env-frames 500 --loop-frames 500)
# Several GPUs: 8 seeds on one GPU, then split over all of them (issue 8).
gpus=$(python -c "import jax; print(jax.local_device_count())")
[ "$gpus" -gt 1 ] && python benchmarks/training.py --task cheetah_run --lanes 8 --devices 1 "$gpus"
