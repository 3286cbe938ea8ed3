"""Roll a policy out in the pixel envs and record episodes in the expert-data format.

All episodes run in parallel, one world each, through the same `envs` code (and so the
same renderer) as the agent. `python -m laifo_jax.rollout --env cartpole_swingup
--policy random --out experts/cartpole_swingup.npz` writes random-policy episodes,
marked `policy="random"`: a stand-in to exercise the pipeline, not an expert.
"""

from __future__ import annotations

import argparse
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from laifo_jax.expert_data import ExpertData, save_expert_data
from laifo_jax.provenance import code_version

# policy(state_obs [N, S], pixels [N, H, W, 3*stack], key) -> actions [N, A] in [-1, 1]
Policy = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def random_policy(action_size: int) -> Policy:
    return lambda obs, pixels, key: jax.random.uniform(key, (obs.shape[0], action_size), jnp.float32, -1, 1)


def saved_policy(path, task: str) -> Policy:
    """The mean action of a policy saved by train.py (on states or on frame stacks)."""
    from laifo_jax.policy import load_policy

    policy = load_policy(path, task=task)
    on_states = policy.config.observation == "states"
    return lambda obs, pixels, key: policy(obs if on_states else pixels)


def _run(env, policy: Policy, key: jax.Array, episode_steps: int):
    """One episode per world: (reset state, per-step (frame, action, reward, state)), time-major."""
    k_reset, k_act = jax.random.split(key)
    s0 = env.reset(k_reset)

    def body(s, k):
        action = policy(s.obs, s.pixels, k)
        s = env.step(s, action)
        return s, (s.last_frame, action, s.reward, s.last_obs)

    _, steps = jax.lax.scan(body, s0, jax.random.split(k_act, episode_steps))
    return s0, steps


def rollout(task: str, policy: Policy, num_episodes: int, key: jax.Array, episode_steps: int = 1000,
            frame_size: int = 84, policy_name: str = "unknown") -> ExpertData:
    """`num_episodes` episodes of `policy`: frames, actions, rewards and states."""
    env = envs.make(task, num_episodes, frame_size=frame_size, episode_steps=episode_steps)

    @jax.jit
    def run(key):
        s0, (frames, actions, rewards, states) = _run(env, policy, key, episode_steps)
        frames = jnp.concatenate([s0.pixels[None, ..., -3:], frames], axis=0)
        states = jnp.concatenate([s0.obs[None], states], axis=0)
        return [jnp.swapaxes(x, 0, 1) for x in (frames, actions, rewards, states)]

    frames, actions, rewards, states = jax.device_get(run(key))
    return ExpertData(frames=np.asarray(frames), task=task, camera=env.task.camera,
                      actions=np.asarray(actions), rewards=np.asarray(rewards),
                      states=np.asarray(states), policy=policy_name, code_version=code_version())


def episode_returns(task: str, policy: Policy, num_episodes: int, key: jax.Array,
                    episode_steps: int = 1000) -> np.ndarray:
    """[num_episodes] returns of a state-based `policy`, without rendering (same episodes as
    `rollout` with the same key: rendering does not touch the physics)."""
    env = envs.make(task, num_episodes, render=False, episode_steps=episode_steps)
    run = jax.jit(lambda key: _run(env, policy, key, episode_steps)[1][2].sum(axis=0))
    return np.asarray(run(key))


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
    args = p.parse_args(argv)
    if args.policy == "random":
        policy = random_policy(envs.make_task(args.env).model.nu)
    else:
        from laifo_jax.policy import PolicyError
        try:
            policy = saved_policy(args.policy, args.env)
        except PolicyError as e:
            raise SystemExit(f"rollout: {e}")
    data = rollout(args.env, policy, args.episodes, jax.random.key(args.seed),
                   args.episode_steps, args.frame_size, policy_name=args.policy)
    save_expert_data(args.out, data)
    print(f"wrote {args.out}: {data.num_episodes} episodes x {data.episode_steps} steps, "
          f"mean return {data.returns.mean():.1f} ({args.policy} policy)")


if __name__ == "__main__":
    main()
