"""Behaviour cloning from expert (frame stack, action) pairs: the paper's BC baseline.

As the reference's `BcAgent`: the DrQ-v2 encoder and the actor are trained together, by
Adam at `lr`, on MSE(mu(z) + clip(N(0, 0.1^2), +-stddev_clip), a_expert) over randomly
shifted expert stacks, for `Config.bc_steps` (1e4) gradient steps; the policy that acts
and is evaluated is a Polyak average of the actor (tau = critic_target_tau, 0.01). It
reuses the agent's networks, optimiser step, augmentation and expert buffer; only the
loss is its own. BC never touches the env while training, so `train` just alternates
jitted chunks of gradient steps with the same evaluation as the other algorithms.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from laifo_jax import agent as agent_lib
from laifo_jax.agent import AgentState
from laifo_jax.augment import random_shift
from laifo_jax.distributions import truncated_normal_sample
from laifo_jax.losses import soft_update
from laifo_jax.replay import ExpertBuffer, ExpertTransition, expert_sample

_STD = 0.1  # the reference's fixed BC noise


@struct.dataclass
class BCState:
    agent: AgentState  # encoder, actor and their Adam states are trained; the rest is unused
    actor_average: Any  # Polyak average of the actor: the policy that acts


def init(config, key: jax.Array, obs_shape, action_dim: int) -> BCState:
    agent = agent_lib.init(config, key, obs_shape, action_dim)
    return BCState(agent=agent, actor_average=jax.tree_util.tree_map(jnp.array, agent.actor))


def bc_step(state: BCState, batch: ExpertTransition, key: jax.Array):
    """One Adam step of encoder + actor on the BC loss, then the Polyak average."""
    agent = state.agent
    cfg, nets = agent.config, agent.networks
    if batch.action is None:
        raise ValueError("bc_step: behaviour cloning needs expert actions; load expert data with actions.")
    k_aug, k_noise = jax.random.split(key)
    obs = random_shift(k_aug, batch.obs, cfg.aug_pad) if cfg.augment else batch.obs

    def loss_fn(enc_params, actor_params):
        mu = nets.actor.apply(actor_params, nets.encoder.apply(enc_params, obs))
        action = truncated_normal_sample(k_noise, mu, _STD, clip=cfg.stddev_clip)
        return jnp.mean((action - batch.action) ** 2)

    loss, (g_enc, g_actor) = jax.value_and_grad(loss_fn, argnums=(0, 1))(agent.encoder, agent.actor)
    lr = agent.hparams["lr"]
    encoder, encoder_opt = agent_lib._apply_updates(g_enc, agent.encoder_opt, agent.encoder, lr)
    actor, actor_opt = agent_lib._apply_updates(g_actor, agent.actor_opt, agent.actor, lr)
    average = soft_update(state.actor_average, actor, agent.hparams["critic_target_tau"])
    agent = agent.replace(encoder=encoder, encoder_opt=encoder_opt, actor=actor, actor_opt=actor_opt,
                          step=agent.step + 1)
    return state.replace(agent=agent, actor_average=average), {"bc_loss": loss}


def policy(state: BCState) -> AgentState:
    """The agent that acts: the trained encoder with the averaged actor."""
    return state.agent.replace(actor=state.actor_average)


def train(config, trainer, expert: ExpertBuffer, key: jax.Array, lane_info: list[dict], log=None,
          progress: Optional[Callable[[str], None]] = None, on_eval=None):
    """`config.bc_steps` BC steps per lane (lanes vmapped), evaluated with `trainer.evaluate`
    at step 0 and 10 times along the way. Rows of `log` count gradient steps as frames.
    Returns (final vmapped BCState, history)."""
    from laifo_jax.loop import lane_keys_and_hparams

    k = len(lane_info)
    keys, hparams = lane_keys_and_hparams(key, lane_info)
    init_lane = jax.jit(lambda kk: init(config, kk, trainer.obs_shape, trainer.action_dim))
    state = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[init_lane(kk) for kk in keys])
    state = state.replace(agent=state.agent.replace(hparams={**state.agent.hparams, **hparams}))

    def one(carry, _):
        s, kk = carry
        ks = jax.vmap(lambda x: jax.random.split(x, 3))(kk)
        batch = jax.vmap(expert_sample, (None, 0, None))(expert, ks[:, 1], config.batch_size)
        s, metrics = jax.vmap(bc_step)(s, batch, ks[:, 2])
        return (s, ks[:, 0]), metrics

    chunk = jax.jit(lambda s, kk, n: jax.lax.scan(one, (s, kk), None, length=n), static_argnums=2)
    eval_key = jax.random.fold_in(key, 1 << 30)
    history, steps, start, summary = [], 0, time.perf_counter(), {}
    total = config.bc_steps
    eval_every = max(total // 10, 1)
    while True:
        eval_key, sub = jax.random.split(eval_key)
        acting = policy(state)
        returns = np.asarray(trainer.evaluate(acting, sub))
        if log is not None:
            log.write(steps, time.perf_counter() - start, float("nan"), returns, summary, ["bc_loss"])
        history.append({"frame": steps, "eval_return": returns.mean(axis=1), **summary})
        if on_eval is not None:
            on_eval(acting, steps, returns)
        if progress is not None:
            progress(f"BC step {steps:>6,}/{total:,}  eval return per lane: "
                     + " ".join(f"{r:.1f}" for r in returns.mean(axis=1)))
        if steps >= total:
            break
        n = min(eval_every, total - steps)
        (state, keys), metrics = chunk(state, keys, n)
        loss = np.asarray(metrics["bc_loss"])  # [n, K]
        if not np.all(np.isfinite(loss)):
            bad = [i for i in range(k) if not np.all(np.isfinite(loss[:, i]))]
            raise FloatingPointError(f"non-finite BC loss in lane(s) {bad}; lower the learning rate.")
        summary = {"bc_loss": loss.mean(axis=0)}
        steps += n
    return state, history

