"""Pixel DeepMind Control Suite tasks on MJX, batched and rendered by MuJoCo Warp.

    import envs
    env = envs.make("cheetah_run", num_worlds=16)
    state = env.reset(jax.random.key(0))
    state = env.step(state, actions)   # actions: [16, env.action_size] in [-1, 1]
    state.pixels                        # [16, 84, 84, 9] uint8, last 3 frames
"""

import warp as _wp

from envs.core import EPISODE_STEPS, FRAME_SIZE, FRAME_STACK, Env, EnvState, Task

_wp.config.log_level = _wp.LOG_WARNING  # Warp otherwise prints a line per kernel it loads

_DOMAINS = ("cartpole", "pendulum", "ball_in_cup", "finger", "walker", "hopper", "cheetah",
            "quadruped", "humanoid")


def _registry() -> dict[str, type[Task]]:
    import importlib

    tasks = {}
    for domain in _DOMAINS:
        try:
            module = importlib.import_module(f"envs.{domain}")
        except ModuleNotFoundError as e:
            if e.name != f"envs.{domain}":
                raise
            continue
        tasks.update(module.TASKS)
    return tasks


TASKS = _registry()


def make_task(name: str) -> Task:
    """The `Task` called `name` (e.g. "cheetah_run")."""
    if name not in TASKS:
        raise ValueError(f"Unknown task {name!r}. Valid tasks: {', '.join(sorted(TASKS))}.")
    return TASKS[name]()


def make(name: str, num_worlds: int, render: bool = True, **kwargs) -> Env:
    """A batched env of `num_worlds` worlds of task `name` (see `envs.core.Env`)."""
    return Env(make_task(name), num_worlds, render=render, **kwargs)


__all__ = ["EPISODE_STEPS", "FRAME_SIZE", "FRAME_STACK", "Env", "EnvState", "Task", "TASKS",
           "make", "make_task"]
