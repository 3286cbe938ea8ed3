"""Random-shift augmentation (DrQ / DrQ-v2 `RandomShiftsAug`, pad 4).

Each image of a batch is padded by `pad` pixels on every side by edge replication and
cropped back to its size at an independent integer offset (dy, dx), each uniform in
[0, 2*pad]. The reference implements this with `F.grid_sample` (bilinear,
align_corners=False) on the grid linspace(-1+eps, 1-eps, H+2p)[:H] + 2*s/(H+2p) with
eps = 1/(H+2p). That grid lands exactly on pixel centres j + s of the padded image, so
the bilinear weights are (1, 0) and the result is an integer crop; we compute the crop
directly (lax.dynamic_slice under vmap), which is exact and keeps uint8 inputs uint8.
All channels of a stack (its 3 frames) share one offset, as in the reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def sample_shifts(key: jax.Array, batch_size: int, pad: int = 4) -> jax.Array:
    """[B, 2] int32 (dy, dx) offsets, each uniform in [0, 2*pad]."""
    return jax.random.randint(key, (batch_size, 2), 0, 2 * pad + 1, dtype=jnp.int32)


def pad_replicate(images: jax.Array, pad: int = 4) -> jax.Array:
    """[B, H, W, C] -> [B, H+2p, W+2p, C] with edge replication."""
    return jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")


def shift_crop(images: jax.Array, shifts: jax.Array, pad: int = 4) -> jax.Array:
    """Crop of the replicate-padded images at the given [B, 2] (dy, dx) offsets."""
    b, h, w, c = images.shape
    padded = pad_replicate(images, pad)

    def crop(img, s):
        return jax.lax.dynamic_slice(img, (s[0], s[1], 0), (h, w, c))

    return jax.vmap(crop)(padded, shifts)


def random_shift(key: jax.Array, images: jax.Array, pad: int = 4) -> jax.Array:
    """Random shift of each image of a [B, H, W, C] batch (dtype preserved)."""
    return shift_crop(images, sample_shifts(key, images.shape[0], pad), pad)
