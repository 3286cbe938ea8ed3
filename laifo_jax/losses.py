"""The losses and the reward of LAIfO/LAIL as plain functions (import them to ablate).

All of them take arrays or a `logit_fn(x) -> logits` closure, never module state, so
they work under jit, grad and vmap. Conventions follow the reference `agents/lail.py`
(GAN_loss='bce'):

- the discriminator D outputs a logit; expert label 1, agent label 0;
- loss = BCE(expert) + BCE(agent) (each a batch mean) + gradient penalty;
- gradient penalty = lambda * mean_i (||d sigmoid(D(x_i)) / d x_i||_2 - 1)^2 on
  x = alpha * agent + (1 - alpha) * expert, alpha ~ U(0, 1) per sample (the reference
  takes the gradient of the straight-through Bernoulli mode, whose gradient is that of
  sigmoid(D));
- imitation reward = round(sigmoid(D(x))) in {0, 1} (the Bernoulli mode), one per
  n-step transition;
- critic: y = r + discount * min(Q1', Q2'), loss = mse(Q1, y) + mse(Q2, y);
- actor: -mean(min(Q1, Q2)).
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp


def discriminator_input(algo: str, z: jax.Array, z_next: jax.Array,
                        action: Optional[jax.Array]) -> jax.Array:
    """What D sees: LAIfO [z, z'] (latent transition), LAIL [z, a]."""
    if algo == "laifo":
        return jnp.concatenate([z, z_next], axis=-1)
    if algo == "lail":
        if action is None:
            raise ValueError("algo='lail' needs actions in both batches (expert data without "
                             "actions? use algo='laifo' or load expert data with actions).")
        return jnp.concatenate([z, action.astype(z.dtype)], axis=-1)
    raise ValueError(f"unknown algo {algo!r}; use 'laifo' or 'lail'.")


def bce_loss(expert_logits: jax.Array, agent_logits: jax.Array):
    """(total, expert_bce, agent_bce): -mean log D(expert) and -mean log(1 - D(agent))."""
    expert_bce = -jnp.mean(jax.nn.log_sigmoid(expert_logits))
    agent_bce = -jnp.mean(jax.nn.log_sigmoid(-agent_logits))
    return expert_bce + agent_bce, expert_bce, agent_bce


def _safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """L2 norm whose gradient at 0 is 0 (as torch's), not NaN."""
    sq = jnp.sum(x * x, axis=axis)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def interpolate(agent_x: jax.Array, expert_x: jax.Array, alpha: jax.Array) -> jax.Array:
    """alpha * agent + (1 - alpha) * expert, alpha [B] (one per sample)."""
    a = alpha.reshape(alpha.shape + (1,) * (agent_x.ndim - alpha.ndim))
    return a * agent_x + (1.0 - a) * expert_x


def gradient_penalty(logit_fn: Callable[[jax.Array], jax.Array], agent_x: jax.Array,
                     expert_x: jax.Array, alpha: jax.Array, lam: float) -> jax.Array:
    """lam * mean_i (||grad_x sigmoid(logit_fn(x))_i||_2 - 1)^2 at the interpolates.

    `logit_fn` maps [B, D_in] -> [B] and must treat samples independently (an MLP does),
    so the gradient of the summed output gives every sample's own input gradient.
    """
    x = jax.lax.stop_gradient(interpolate(agent_x, expert_x, alpha))
    grads = jax.grad(lambda v: jnp.sum(jax.nn.sigmoid(logit_fn(v))))(x)
    norms = _safe_norm(grads.reshape(grads.shape[0], -1), axis=-1)
    return lam * jnp.mean((norms - 1.0) ** 2)


def discriminator_loss(logit_fn: Callable[[jax.Array], jax.Array], agent_x: jax.Array,
                       expert_x: jax.Array, alpha: jax.Array, lam: float):
    """BCE (expert 1, agent 0) + gradient penalty. Returns (loss, metrics dict)."""
    agent_logits = logit_fn(agent_x)
    expert_logits = logit_fn(expert_x)
    bce, expert_bce, agent_bce = bce_loss(expert_logits, agent_logits)
    # A Python 0 skips the penalty; a traced lam (a swept value) always computes it.
    skip = isinstance(lam, (int, float)) and lam == 0
    gp = jnp.zeros(()) if skip else gradient_penalty(logit_fn, agent_x, expert_x, alpha, lam)
    loss = bce + gp
    return loss, {
        "discriminator_loss": loss,
        "discriminator_expert_bce": expert_bce,
        "discriminator_agent_bce": agent_bce,
        "discriminator_grad_penalty": gp,
        "discriminator_expert_accuracy": jnp.mean((expert_logits > 0).astype(jnp.float32)),
        "discriminator_agent_accuracy": jnp.mean((agent_logits < 0).astype(jnp.float32)),
        "discriminator_expert_prob": jnp.mean(jax.nn.sigmoid(expert_logits)),
        "discriminator_agent_prob": jnp.mean(jax.nn.sigmoid(agent_logits)),
    }


def imitation_reward(logits: jax.Array) -> jax.Array:
    """round(sigmoid(D)) in {0., 1.} (round half to even, as torch.round)."""
    return jnp.round(jax.nn.sigmoid(logits))


def td_target(reward, discount, target_q1, target_q2) -> jax.Array:
    """r + discount * min(Q1', Q2') (no gradient)."""
    return jax.lax.stop_gradient(reward + discount * jnp.minimum(target_q1, target_q2))


def critic_loss(q1: jax.Array, q2: jax.Array, target: jax.Array) -> jax.Array:
    return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2)


def actor_loss(q1: jax.Array, q2: jax.Array) -> jax.Array:
    return -jnp.mean(jnp.minimum(q1, q2))


def soft_update(target, online, tau: float):
    """tau * online + (1 - tau) * target, leaf by leaf."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
