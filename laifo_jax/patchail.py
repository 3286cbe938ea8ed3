"""PatchAIL-W (Liu et al. 2023) as configured in the reference (`agents/patchAIL.py`):
adversarial imitation on *pixels*, the baseline LAIfO is compared with.

What differs from LAIfO is the discriminator and the reward; the critic, actor, target
and encoder steps are LAIfO's (`laifo_jax.agent`), so the comparison is of what the
discriminator sees:

- `PatchDiscriminator` on the channel-concatenated pixel pair (x_t, x_{t+n}) (18 channels
  for 3-frame stacks): conv4x4/32 stride 2, conv4x4/64, conv4x4/128, conv4x4/1, padding 1,
  LeakyReLU(0.2) between; 84x84 -> 39x39 patch logits.
- Loss: BCE with logits over every patch (expert 1, agent 0), summed and divided by
  B * patches, plus 10 * the gradient penalty on the logits at alpha * expert + (1 - alpha)
  * agent pixels. The reference reshapes the input gradient to [channels, -1] before
  taking norms (`grads.view(len(grads[0]), -1)`, where len(grads[0]) is the channel
  count): we reproduce that, to stand for the numbers the paper reports.
- Reward (AIRL): the patch-mean logit of the updated D on the discriminator's augmented
  pair, times the similarity weight ("W"): exp(-KL(agent patch distribution || expert
  patch distribution)) on the un-augmented pairs, scaled so that its mean on the first
  update's batch is 1.3 (`sim_rate: auto-1.3`), a scale kept for the rest of training.
- Its own Adam for D at `discriminator_lr` (4e-4), its own random shifts for D.

One deviation, by design: the reference's PatchAIL uses DrQ-v2's network layout (conv
encoder, a trunk in each of actor and critic); here the trunk is in the shared encoder, as
in LAIfO, so that only the imitation part differs between the two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from laifo_jax import agent as agent_lib
from laifo_jax.augment import random_shift
from laifo_jax.distributions import stddev

SIM_RATE_AUTO = 1.3  # the reference's sim_rate 'auto-1.3'


def init_extra() -> dict:
    """PatchAIL's own state in `AgentState.extra`: the similarity scale (NaN: not set yet)."""
    return {"sim_rate": jnp.full((), jnp.nan, jnp.float32)}


def pair(obs: jax.Array, next_obs: jax.Array) -> jax.Array:
    """What D sees: the two stacks concatenated along channels (float, 0..255)."""
    return jnp.concatenate([obs, next_obs], axis=-1).astype(jnp.float32)


def reference_gradient_penalty(logit_fn, agent_x, expert_x, alpha, lam):
    """lam * sum_rows (||row||_2 - 1)^2 of d sum(D(x)) / dx at x = alpha * expert + (1 - alpha) *
    agent, with the gradient laid out NCHW and reshaped to [C, -1] as the reference does."""
    a = alpha[:, None, None, None]
    x = jax.lax.stop_gradient(a * expert_x + (1.0 - a) * agent_x)
    grads = jax.grad(lambda v: jnp.sum(logit_fn(v)))(x)
    rows = jnp.transpose(grads, (0, 3, 1, 2)).reshape(grads.shape[-1], -1)
    return lam * jnp.sum((jnp.sqrt(jnp.sum(rows ** 2, axis=-1)) - 1.0) ** 2)


def discriminator_loss(logit_fn, agent_x, expert_x, alpha, lam):
    """(loss, metrics): patch BCE + gradient penalty, both divided by B * patches."""
    expert_logits, agent_logits = logit_fn(expert_x), logit_fn(agent_x)
    b, patches = expert_logits.shape[0], expert_logits[0].size
    expert_bce = -jnp.sum(jax.nn.log_sigmoid(expert_logits)) / (b * patches)
    agent_bce = -jnp.sum(jax.nn.log_sigmoid(-agent_logits)) / (b * patches)
    gp = reference_gradient_penalty(logit_fn, agent_x, expert_x, alpha, lam) / (b * patches)
    loss = expert_bce + agent_bce + gp
    return loss, {
        "discriminator_loss": loss, "discriminator_expert_bce": expert_bce,
        "discriminator_agent_bce": agent_bce, "discriminator_grad_penalty": gp,
        "discriminator_expert_accuracy": jnp.mean((expert_logits > 0).astype(jnp.float32)),
        "discriminator_agent_accuracy": jnp.mean((agent_logits < 0).astype(jnp.float32)),
    }


def airl_reward(logits: jax.Array) -> jax.Array:
    """[B, P, P] patch logits -> [B] reward: the patch-mean logit (log D - log(1 - D))."""
    return jnp.mean(logits, axis=(1, 2))


def similarity(agent_logits: jax.Array, expert_logits: jax.Array) -> jax.Array:
    """[B] exp(-KL(p_agent || p_expert)) of the patch distributions (sigmoid, normalised over
    patches; the expert's averaged over its batch first), the reference's Eq. (7)."""
    b = agent_logits.shape[0]
    agent_p = jax.nn.sigmoid(agent_logits.reshape(b, -1))
    agent_p = agent_p / jnp.sum(agent_p, axis=1, keepdims=True)
    expert_p = jnp.mean(jax.nn.sigmoid(expert_logits.reshape(expert_logits.shape[0], -1)), axis=0, keepdims=True)
    expert_p = expert_p / jnp.sum(expert_p, axis=1, keepdims=True)
    return jnp.exp(-jnp.sum(agent_p * (jnp.log(agent_p) - jnp.log(expert_p)), axis=1))


def update(state, agent_batch, expert_batch, key, step=None):
    """One PatchAIL-W update (see the module docstring). Returns (state, metrics)."""
    cfg, nets = state.config, state.networks
    if expert_batch.obs.shape[0] != agent_batch.obs.shape[0]:
        raise ValueError("update: agent and expert batches must have the same size (the gradient "
                         "penalty pairs them up).")
    if step is None:
        step = cfg.seed_frames + state.step * cfg.update_every
    std = stddev(cfg, step)
    keys = iter(jax.random.split(key, 10))
    aug = (lambda x: random_shift(next(keys), x, cfg.aug_pad)) if cfg.augment else (lambda x: x)

    # discriminator on its own shifts of the four stacks
    agent_x = pair(aug(agent_batch.obs), aug(agent_batch.next_obs))
    expert_x = pair(aug(expert_batch.obs), aug(expert_batch.next_obs))
    alpha = jax.random.uniform(next(keys), (agent_x.shape[0],), jnp.float32)

    def loss_fn(params):
        return discriminator_loss(lambda x: nets.discriminator.apply(params, x), agent_x, expert_x, alpha,
                                  state.hparams["grad_penalty"])

    grads, metrics = jax.grad(loss_fn, has_aux=True)(state.discriminator)
    disc, disc_opt = agent_lib._apply_updates(grads, state.discriminator_opt, state.discriminator,
                                              state.hparams["discriminator_lr"])
    state = state.replace(discriminator=disc, discriminator_opt=disc_opt)

    # reward of the updated D, weighted by the similarity of the un-augmented pairs
    d = lambda x: jax.lax.stop_gradient(nets.discriminator.apply(disc, x))
    reward_d = airl_reward(d(agent_x))
    sim = similarity(d(pair(agent_batch.obs, agent_batch.next_obs)), d(pair(expert_batch.obs, expert_batch.next_obs)))
    rate = state.extra["sim_rate"]
    rate = jnp.where(jnp.isnan(rate), SIM_RATE_AUTO / jnp.mean(sim), rate)
    reward = rate * sim * reward_d
    if cfg.task_reward:
        reward = reward + agent_batch.reward
    state = state.replace(extra={**state.extra, "sim_rate": rate})
    metrics.update({"imitation_reward": jnp.mean(reward_d), "similarity": jnp.mean(rate * sim)})

    # critic + encoder, actor, target: LAIfO's steps on the agent's own shifts
    return agent_lib.rl_steps(state, agent_batch, reward, std, aug, keys, metrics)
