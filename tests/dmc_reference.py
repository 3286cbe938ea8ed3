"""dm_control as the reference: its own physics and task code, driven from the tests."""

import functools

import numpy as np
from dm_control import suite
from dm_control.rl import control


@functools.lru_cache(maxsize=None)
def reference_env(suite_name: tuple[str, str], seed: int = 0):
    domain, task = suite_name
    return suite.load(domain, task, task_kwargs={"random": seed})


def rollout_states(suite_name, n_states: int = 100, seed: int = 0):
    """`n_states` physics states (qpos, qvel, act, ctrl) from uniform-random-action
    episodes of the dm_control env, spread over the episode (every 7th step)."""
    env = reference_env(suite_name, seed)
    spec = env.action_spec()
    rng = np.random.default_rng(seed)
    states = {k: [] for k in ("qpos", "qvel", "act", "ctrl")}
    t = 0
    ts = env.reset()
    while len(states["qpos"]) < n_states:
        if ts.last():
            ts = env.reset()
        ts = env.step(rng.uniform(spec.minimum, spec.maximum, spec.shape))
        t += 1
        if t % 7 == 0:
            d = env.physics.data
            for k in states:
                states[k].append(np.array(getattr(d, k), np.float32))
    return {k: np.stack(v) for k, v in states.items()}


def reference_values(suite_name, states):
    """dm_control's reward and flat observation at each state, after `mj_forward`.

    Uses the env `rollout_states` ran (already reset: some tasks edit the model at
    reset, e.g. finger's hinge damping), and forwards again after `reset_context`,
    whose own forward runs with actuation off, so that acceleration-stage sensors
    (touch, force) see the controls as they do during an episode.
    """
    env = reference_env(suite_name, 0)
    physics, task = env.physics, env.task
    rewards, observations = [], []
    for i in range(len(states["qpos"])):
        with physics.reset_context():
            for k in ("qpos", "qvel", "act", "ctrl"):
                getattr(physics.data, k)[:] = states[k][i]
        physics.forward()
        rewards.append(task.get_reward(physics))
        obs = control.flatten_observation(task.get_observation(physics))
        observations.append(obs[control.FLAT_OBSERVATION_KEY])
    return np.asarray(rewards, np.float64), np.stack(observations).astype(np.float64)


def reset_states(suite_name, n: int, seed: int = 1):
    """qpos at the start of `n` dm_control episodes."""
    env = reference_env(suite_name, seed)
    out = []
    for _ in range(n):
        env.reset()
        out.append(np.array(env.physics.data.qpos))
    return np.stack(out)
