"""Exploration noise: the std schedule and the reference's `TruncatedNormal`.

`utils.TruncatedNormal(mu, std)` of the reference (DrQ-v2) is not a true truncated
normal: `sample(clip)` draws eps ~ N(0, 1) * std, clips eps to [-clip, clip] if a clip
is given, and clamps mu + eps to [-1 + 1e-6, 1 - 1e-6] with a straight-through gradient
(the clamp's gradient is the identity). Its mean is mu; log_prob and entropy are those
of N(mu, std) (used for logging only).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def linear_schedule(init: float, final: float, duration: float, step) -> jax.Array:
    """The reference's `linear(init, final, duration)`: clip(step/duration, 0, 1) mix."""
    mix = jnp.clip(jnp.asarray(step, jnp.float32) / duration, 0.0, 1.0)
    return (1.0 - mix) * init + mix * final


def stddev(config, step) -> jax.Array:
    """Exploration std at env step `step` for this config."""
    return linear_schedule(config.stddev_init, config.stddev_final, config.stddev_duration, step)


def _clamp_straight_through(x, low, high, eps=1e-6):
    clamped = jnp.clip(x, low + eps, high - eps)
    return x - jax.lax.stop_gradient(x) + jax.lax.stop_gradient(clamped)


def truncated_normal_sample(key, mean, std, clip=None, low=-1.0, high=1.0):
    """mean + clip(N(0,1)*std, -clip, clip), clamped to (low, high) straight-through."""
    eps = jax.random.normal(key, jnp.shape(mean), jnp.result_type(mean)) * std
    if clip is not None:
        eps = jnp.clip(eps, -clip, clip)
    return _clamp_straight_through(mean + eps, low, high)


def normal_log_prob(x, mean, std):
    std = jnp.broadcast_to(std, jnp.shape(mean))
    return -((x - mean) ** 2) / (2 * std ** 2) - jnp.log(std) - 0.5 * math.log(2 * math.pi)


def normal_entropy(mean, std):
    std = jnp.broadcast_to(std, jnp.shape(mean))
    return 0.5 + 0.5 * math.log(2 * math.pi) + jnp.log(std)
