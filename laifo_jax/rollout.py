"""Roll a policy out in the pixel envs and record episodes in the expert-data format.

All episodes run in parallel, one world each, through the same `envs` code (and so the
same renderer) as the agent. `python -m laifo_jax.rollout --env cartpole_swingup
--policy random --out experts/cartpole_swingup.npz` writes random-policy episodes,
marked `policy="random"`: a stand-in to exercise the pipeline, not an expert.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

import envs
from laifo_jax.expert_data import ExpertData, save_expert_data
from laifo_jax.provenance import code_version

# policy(state_obs [N, S], pixels [N, H, W, 3*stack], key) -> actions [N, A] in [-1, 1]
Policy = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
Progress = Callable[[str], None]


def random_policy(action_size: int) -> Policy:
    return lambda obs, pixels, key: jax.random.uniform(key, (obs.shape[0], action_size), jnp.float32, -1, 1)


def saved_policy(path, task: str) -> Policy:
    """The mean action of a policy saved by train.py (on states or on frame stacks)."""
    from laifo_jax.policy import load_policy

    policy = load_policy(path, task=task)
    on_states = policy.config.observation == "states"
    return lambda obs, pixels, key: policy(obs if on_states else pixels)


CHUNK_STEPS = 100  # env steps per jitted call: a progress line after each


def _run(env, policy: Policy, key: jax.Array, episode_steps: int, record, progress: Optional[Progress],
         label: str):
    """One episode per world: (reset state, `record(state, action)` of every step stacked
    time-major, on the host). Runs in jitted chunks of CHUNK_STEPS steps, reporting each."""
    k_reset, k_act = jax.random.split(key)
    s0 = env.reset(k_reset)
    step_keys = jax.random.split(k_act, episode_steps)

    @jax.jit
    def advance(s, keys):
        def body(s, k):
            action = policy(s.obs, s.pixels, k)
            s = env.step(s, action)
            return s, record(s, action)

        return jax.lax.scan(body, s, keys)

    s, chunks, start = s0, [], time.perf_counter()
    for t in range(0, episode_steps, CHUNK_STEPS):
        s, out = advance(s, step_keys[t:t + CHUNK_STEPS])
        chunks.append(jax.device_get(out))
        if progress is not None:
            done, elapsed = min(t + CHUNK_STEPS, episode_steps), time.perf_counter() - start
            rate = done * env.num_worlds / elapsed
            progress(f"{label}: step {done:,}/{episode_steps:,} of {env.num_worlds} episodes, "
                     f"{rate:,.0f} frames/s, ETA {(episode_steps - done) * env.num_worlds / rate:.0f} s")
    return s0, jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *chunks)


def rollout(task: str, policy: Policy, num_episodes: int, key: jax.Array, episode_steps: int = 1000,
            frame_size: int = 84, policy_name: str = "unknown", progress: Optional[Progress] = None) -> ExpertData:
    """`num_episodes` episodes of `policy`: frames, actions, rewards and states.
    `progress(line)`: called after every CHUNK_STEPS steps (default: silent)."""
    env = envs.make(task, num_episodes, frame_size=frame_size, episode_steps=episode_steps)
    record = lambda s, action: (s.last_frame, action, s.reward, s.last_obs)
    s0, (frames, actions, rewards, states) = _run(env, policy, key, episode_steps, record, progress,
                                                  f"rollout {task}")
    frames = np.concatenate([np.asarray(s0.pixels[None, ..., -3:]), frames])
    states = np.concatenate([np.asarray(s0.obs[None]), states])
    frames, actions, rewards, states = (np.swapaxes(x, 0, 1) for x in (frames, actions, rewards, states))
    return ExpertData(frames=frames, task=task, camera=env.task.camera, actions=actions, rewards=rewards,
                      states=states, policy=policy_name, code_version=code_version())


def episode_returns(task: str, policy: Policy, num_episodes: int, key: jax.Array,
                    episode_steps: int = 1000, progress: Optional[Progress] = None,
                    physics_impl: str = "warp") -> np.ndarray:
    """[num_episodes] returns of a state-based `policy`, without rendering (with Warp physics,
    the same episodes as `rollout` with the same key: rendering does not touch the physics)."""
    env = envs.make(task, num_episodes, render=False, episode_steps=episode_steps, physics_impl=physics_impl)
    _, rewards = _run(env, policy, key, episode_steps, lambda s, action: s.reward, progress, f"episodes {task}")
    return rewards.sum(axis=0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, choices=sorted(envs.TASKS), metavar="TASK")
    p.add_argument("--policy", default="random",
                   help="'random' (uniform actions: a pipeline stand-in, not an expert) or a policy "
                        ".npz saved by train.py (its mean action)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--episode-steps", type=int, default=1000)
    p.add_argument("--frame-size", type=int, default=84)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output .npz (written atomically)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    if args.policy == "random":
        policy = random_policy(envs.make_task(args.env).model.nu)
    else:
        from laifo_jax.policy import PolicyError
        try:
            policy = saved_policy(args.policy, args.env)
        except PolicyError as e:
            raise SystemExit(f"rollout: {e}")
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    data = rollout(args.env, policy, args.episodes, jax.random.key(args.seed),
                   args.episode_steps, args.frame_size, policy_name=args.policy, progress=say)
    save_expert_data(args.out, data)
    print(f"wrote {args.out}: {data.num_episodes} episodes x {data.episode_steps} steps, "
          f"mean return {data.returns.mean():.1f} ({args.policy} policy)")


if __name__ == "__main__":
    main()
