"""Network shapes/init on real 84x84x9 inputs, and the random-shift augmentation."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from laifo_jax import augment
from laifo_jax.networks import Actor, Critic, Discriminator, Encoder

B, A = 2, 6


@pytest.fixture(scope="module")
def obs():
    return jax.random.randint(jax.random.key(0), (B, 84, 84, 9), 0, 256).astype(jnp.uint8)


@pytest.fixture(scope="module")
def encoder(obs):
    enc = Encoder(50)
    return enc, enc.init(jax.random.key(1), obs)


def test_conv_output_is_32x35x35(encoder, obs):
    enc, params = encoder
    h = enc.apply(params, obs, method=Encoder.conv_features)
    assert h.shape == (B, 35, 35, 32)
    assert params["params"]["trunk"]["linear"]["kernel"].shape == (32 * 35 * 35, 50)


def test_encoder_matches_manual_convolutions(encoder, obs):
    """x/255 - 0.5, four VALID 3x3 convs (stride 2, 1, 1, 1) + ReLU, flatten, Linear, LN, tanh."""
    enc, params = encoder
    p = params["params"]
    x = obs.astype(jnp.float32) / 255.0 - 0.5
    for i, s in enumerate((2, 1, 1, 1)):
        c = p["convnet"][f"conv{i}"]
        x = jax.lax.conv_general_dilated(x, c["kernel"], (s, s), "VALID",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC")) + c["bias"]
        x = jnp.maximum(x, 0)
    h = x.reshape(B, -1) @ p["trunk"]["linear"]["kernel"] + p["trunk"]["linear"]["bias"]
    mu, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
    h = (h - mu) / jnp.sqrt(var + 1e-5) * p["trunk"]["norm"]["scale"] + p["trunk"]["norm"]["bias"]
    want = jnp.tanh(h)
    got = enc.apply(params, obs)
    assert got.shape == (B, 50)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=2e-5)


def _assert_orthogonal(kernel, gain):
    k = np.asarray(kernel).reshape(-1, kernel.shape[-1])  # (fan_in, out)
    gram = k.T @ k if k.shape[0] >= k.shape[1] else k @ k.T
    np.testing.assert_allclose(gram, gain ** 2 * np.eye(gram.shape[0]), atol=1e-4)


def test_orthogonal_init_and_zero_bias(encoder, obs):
    _, params = encoder
    p = params["params"]
    for i in range(4):
        _assert_orthogonal(p["convnet"][f"conv{i}"]["kernel"], np.sqrt(2.0))
        assert not np.any(np.asarray(p["convnet"][f"conv{i}"]["bias"]))
    _assert_orthogonal(p["trunk"]["linear"]["kernel"], 1.0)
    np.testing.assert_array_equal(np.asarray(p["trunk"]["norm"]["scale"]), 1.0)
    z = jnp.zeros((B, 50))
    actor_p = Actor(A, 1024).init(jax.random.key(2), z)["params"]["policy"]
    for name in ("fc0", "fc1", "out"):
        _assert_orthogonal(actor_p[name]["kernel"], 1.0)
        assert not np.any(np.asarray(actor_p[name]["bias"]))


def test_heads_shapes(encoder, obs):
    enc, params = encoder
    z = enc.apply(params, obs)
    actor = Actor(A, 1024)
    ap = actor.init(jax.random.key(2), z)
    mu = actor.apply(ap, z)
    assert mu.shape == (B, A) and bool(jnp.all(jnp.abs(mu) < 1))
    assert ap["params"]["policy"]["fc0"]["kernel"].shape == (50, 1024)
    assert ap["params"]["policy"]["fc1"]["kernel"].shape == (1024, 1024)
    critic = Critic(1024)
    cp = critic.init(jax.random.key(3), z, mu)
    q1, q2 = critic.apply(cp, z, mu)
    assert q1.shape == (B,) and q2.shape == (B,)
    assert cp["params"]["q1"]["fc0"]["kernel"].shape == (50 + A, 1024)
    assert not np.allclose(np.asarray(q1), np.asarray(q2))  # two independent heads
    disc = Discriminator(1024)
    x = jnp.concatenate([z, z], -1)
    dp = disc.init(jax.random.key(4), x)
    assert disc.apply(dp, x).shape == (B,)
    assert dp["params"]["net"]["fc0"]["kernel"].shape == (100, 1024)
    assert dp["params"]["net"]["out"]["kernel"].shape == (1024, 1)


# ---------------------------------------------------------------------------------------
# augmentation


def test_shift_is_exact_crop_of_replicate_padded_image():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (4, 84, 84, 9), dtype=np.uint8)
    shifts = np.array([[0, 0], [8, 8], [3, 7], [8, 0]], np.int32)
    got = np.asarray(augment.shift_crop(jnp.asarray(x), jnp.asarray(shifts), 4))
    assert got.dtype == np.uint8 and got.shape == x.shape
    padded = np.pad(x, ((0, 0), (4, 4), (4, 4), (0, 0)), mode="edge")
    for i, (dy, dx) in enumerate(shifts):
        np.testing.assert_array_equal(got[i], padded[i, dy:dy + 84, dx:dx + 84])
    np.testing.assert_array_equal(got[0, 0, 0], x[0, 0, 0])  # top-left corner replicated


def test_random_shift_draws_independent_shifts_in_range():
    key = jax.random.key(1)
    shifts = np.asarray(augment.sample_shifts(key, 4000, 4))
    assert shifts.min() == 0 and shifts.max() == 8
    assert set(np.unique(shifts)) == set(range(9))
    assert abs(np.corrcoef(shifts[:, 0], shifts[:, 1])[0, 1]) < 0.1  # dy, dx independent
    x = jnp.asarray(np.random.default_rng(1).integers(0, 256, (4, 84, 84, 9), dtype=np.uint8))
    out = augment.random_shift(key, x, 4)
    want = augment.shift_crop(x, augment.sample_shifts(key, 4, 4), 4)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(want))


def _grid_sample_reference(x, shift, pad):
    """NumPy bilinear grid_sample (align_corners=False, zeros padding) on the DrQ grid."""
    n, h, w, c = x.shape
    xp = np.pad(x.astype(np.float64), ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    size = h + 2 * pad
    eps = 1.0 / size
    base = np.linspace(-1.0 + eps, 1.0 - eps, size)[:h]
    out = np.zeros((n, h, w, c))
    for i in range(n):
        gx = base + shift[i, 0] * 2.0 / size  # shift[..., 0] moves x (width)
        gy = base + shift[i, 1] * 2.0 / size
        px = ((gx + 1) * size - 1) / 2  # unnormalise, align_corners=False
        py = ((gy + 1) * size - 1) / 2
        x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
        wx, wy = px - x0, py - y0
        for yy in range(h):
            for dy, wgt_y in ((0, 1 - wy[yy]), (1, wy[yy])):
                r = y0[yy] + dy
                if wgt_y == 0 or not 0 <= r < size:
                    continue
                for dx, wgt_x in ((0, 1 - wx), (1, wx)):
                    cols = x0 + dx
                    ok = (cols >= 0) & (cols < size) & (wgt_x != 0)
                    out[i, yy, ok] += (wgt_y * wgt_x[ok])[:, None] * xp[i, r, cols[ok]]
    return out


def test_crop_equals_drq_bilinear_grid_sample():
    rng = np.random.default_rng(2)
    x = rng.integers(0, 256, (3, 84, 84, 3), dtype=np.uint8)
    shift_xy = np.array([[0, 0], [5, 2], [8, 8]])
    ref = _grid_sample_reference(x, shift_xy, 4)
    got = np.asarray(augment.shift_crop(jnp.asarray(x), jnp.asarray(shift_xy[:, ::-1].copy()), 4))
    np.testing.assert_allclose(got.astype(np.float64), ref, atol=1e-6)


def test_bfloat16_convolutions_keep_float32_parameters_and_stay_close(encoder, obs):
    """Config.conv_dtype="bfloat16": same parameters (float32), bf16 conv compute, float32 z
    within bf16 rounding of the float32 encoder's."""
    enc, params = encoder
    fast = Encoder(50, "bfloat16")
    assert jax.tree_util.tree_structure(fast.init(jax.random.key(1), obs)) == jax.tree_util.tree_structure(params)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(fast.init(jax.random.key(1), obs)))
    h32 = enc.apply(params, obs, method=Encoder.conv_features)
    h16 = fast.apply(params, obs, method=Encoder.conv_features)
    assert h16.dtype == jnp.float32 and not np.array_equal(h16, h32)  # it did compute in bf16
    np.testing.assert_allclose(h16, h32, atol=0.05 * float(jnp.abs(h32).max()))
    z16, z32 = fast.apply(params, obs), enc.apply(params, obs)
    assert z16.dtype == jnp.float32
    np.testing.assert_allclose(z16, z32, atol=0.05)


def test_importing_the_package_leaves_jax_unstarted():
    """An array made at import starts JAX's backend, which on a GPU takes 75% of its memory at once:
    benchmarks/reference.py's PyTorch side (which imports laifo_jax for its config) then ran out of it."""
    code = ("import jax._src.xla_bridge as xb, laifo_jax, envs, train, benchmarks.common; "
            "print('started' if xb._backends else 'unstarted')")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split()[-1] == "unstarted"
