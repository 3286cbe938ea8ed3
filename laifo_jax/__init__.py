"""LAIfO / LAIL (Giammarino et al., TMLR 2024) in JAX/Flax, functional and jittable.

Example::

    import jax
    import laifo_jax as lj

    cfg = lj.Config.for_task("walker_walk")                 # n_step 1, batch 512, ...
    state = lj.init(cfg, jax.random.key(0), cfg.obs_shape, action_dim=6)

    buf = lj.replay.from_config(cfg, num_worlds=W, action_dim=6)
    buf = lj.replay.add_reset(buf, env_state.pixels[..., -3:])      # after env.reset
    # each env step:
    #   action = lj.act(state, env_state.pixels, key, frame, eval_mode=False)
    #   env_state = env.step(env_state, action)
    #   buf = lj.replay.add_env_step(buf, action, env_state)

    data = lj.load_expert_data("experts/walker_walk.npz", task="walker_walk")
    expert = lj.replay.expert_from_config(cfg, data.frames, data.actions)

    update = jax.jit(lj.update)
    k1, k2, k3 = jax.random.split(key, 3)
    state, metrics = update(state, lj.replay.sample(buf, k1, cfg.batch_size),
                            lj.replay.expert_sample(expert, k2, cfg.batch_size), k3, step=frame)

Many seeds at once: `jax.vmap(lambda k: lj.init(cfg, k, cfg.obs_shape, 6))(keys)` and
`jax.vmap(lj.update)(states, agent_batches, expert_batches, keys)`. The whole on-device
loop, seeds and sweeps as vmapped lanes: `laifo_jax.loop` (`Trainer`, `train`), which
`train.py` drives; `laifo_jax.rollout` records episodes of a policy as expert data and
`laifo_jax.policy` saves and loads trained policies. The baselines are pure steps over
the same `AgentState`: `laifo_jax.patchail.update` (PatchAIL-W) and `laifo_jax.bc.bc_step`.
"""

__version__ = "0.1.0"

from laifo_jax import augment, distributions, expert_data, losses, networks, replay
from laifo_jax.agent import (SWEEPABLE, ActorBatch, AgentState, CriticBatch, DiscriminatorBatch, act,
                             actor_step, critic_step, discriminator_step, imitation_reward, init,
                             random_action, target_update, update)
from laifo_jax.augment import random_shift
from laifo_jax.config import EXPERT_RETURNS, TASKS, Config
from laifo_jax.expert_data import (ExpertData, ExpertDataError, ExpertDataNotFound,
                                   load_expert_data, save_expert_data)
from laifo_jax.networks import Actor, Critic, Discriminator, Encoder, Networks
from laifo_jax.replay import (ExpertBuffer, ExpertTransition, ReplayBuffer, Transition)
from laifo_jax import bc, patchail  # noqa: E402  (the baselines, over the same AgentState)

__all__ = [
    "Config", "TASKS", "EXPERT_RETURNS", "SWEEPABLE",
    "AgentState", "init", "act", "update", "random_action",
    "discriminator_step", "critic_step", "actor_step", "target_update", "imitation_reward",
    "DiscriminatorBatch", "CriticBatch", "ActorBatch",
    "ReplayBuffer", "ExpertBuffer", "Transition", "ExpertTransition",
    "ExpertData", "ExpertDataError", "ExpertDataNotFound", "load_expert_data", "save_expert_data",
    "Encoder", "Actor", "Critic", "Discriminator", "Networks", "random_shift",
    "augment", "distributions", "expert_data", "losses", "networks", "replay", "bc", "patchail",
]
