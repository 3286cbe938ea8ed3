"""Render a strip of pixel observations of random-action rollouts to a PNG.

    python -m envs.demo --task cheetah_run --worlds 3 --out demo.png

Rows are worlds, columns are frames every `--every` env steps: a quick look at what
the agent sees (84x84 RGB from the task's camera, rendered by MuJoCo Warp).
"""

import argparse
import pathlib
import time

import jax
import numpy as np
from PIL import Image

import envs


def rollout_frames(task: str, worlds: int, columns: int, every: int, seed: int = 0) -> np.ndarray:
    """[worlds, columns, 84, 84, 3] uint8 frames of a uniform-random-action rollout."""
    env = envs.make(task, worlds)

    @jax.jit
    def advance(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (worlds, env.action_size), minval=-1, maxval=1)
            return env.step(s, a), None
        return jax.lax.scan(body, state, jax.random.split(key, every))[0]

    key = jax.random.key(seed)
    state = env.reset(key)
    frames = [np.asarray(state.last_frame)]
    for k in jax.random.split(key, columns - 1):
        state = advance(state, k)
        frames.append(np.asarray(state.last_frame))
    return np.stack(frames, axis=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="cheetah_run", choices=sorted(envs.TASKS))
    p.add_argument("--worlds", type=int, default=3)
    p.add_argument("--columns", type=int, default=8)
    p.add_argument("--every", type=int, default=10)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("demo.png"))
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    frames = rollout_frames(args.task, args.worlds, args.columns, args.every)
    w, c, h, wd, _ = frames.shape
    strip = frames.transpose(0, 2, 1, 3, 4).reshape(w * h, c * wd, 3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(strip).save(args.out)
    print(f"{args.task}: wrote {args.out} ({w} worlds x {c} frames, every {args.every} steps) "
          f"in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
