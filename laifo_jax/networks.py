"""Flax (linen) networks of LAIfO/LAIL, as in the reference `agents/lail.py`.

- `Encoder` phi: x/255 - 0.5; conv3x3/32 stride 2, then three conv3x3/32 stride 1,
  ReLU after each, VALID padding (84x84 -> 41 -> 39 -> 37 -> 35, so 32x35x35 = 39200
  features); flatten; then the trunk Linear(feature_dim) + LayerNorm + tanh.
  In the LAIfO reference the trunk is part of the *shared* encoder (unlike DrQ-v2,
  where actor and critic each own a trunk): z = phi(x) is a `feature_dim` vector and
  actor, critic and discriminator all read that same z. We follow the reference.
  On states (`Config.observation="states"`: DAC, DACfO, the expert) the encoder is
  the identity, z = s, as DAC/DACfO on fully observable states.
- `Actor`: MLP 1024-1024 -> tanh mean.
- `Critic`: two independent Q MLPs 1024-1024-1 on [z, a].
- `Discriminator`: MLP 1024-1024-1 logit on [z, z'] (LAIfO) or [z, a] (LAIL).
- `PatchDiscriminator`: PatchAIL's conv net on pixel pairs (laifo_jax/patchail.py).

Init is the reference's `utils.weight_init`: orthogonal with gain sqrt(2)
(calculate_gain('relu')) for convolutions, orthogonal with gain 1 for linear layers,
zero biases; LayerNorm scale 1, bias 0, eps 1e-5 (torch's default).

Layout: images are NHWC (torch is NCHW). The flatten order is therefore (H, W, C) instead
of torch's (C, H, W); it only matters when porting weights.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax.numpy as jnp

# A Python float, not jnp.sqrt: an array at import would start JAX's backend, which on a GPU takes
# its memory before the caller can choose where (or whether) to run.
conv_init = nn.initializers.orthogonal(scale=math.sqrt(2.0))
dense_init = nn.initializers.orthogonal(scale=1.0)
zeros = nn.initializers.zeros_init()


def _dense(features: int, name: str | None = None) -> nn.Dense:
    return nn.Dense(features, kernel_init=dense_init, bias_init=zeros, name=name)


class ConvNet(nn.Module):
    """uint8 (or float in [0, 255]) NHWC frame stacks -> float32 [B, 35, 35, 32] for 84x84.
    `dtype`: what the convolutions compute in (float32 parameters either way)."""

    channels: int = 32
    dtype: str = "float32"

    @nn.compact
    def __call__(self, obs):
        x = obs.astype(jnp.float32) / 255.0 - 0.5
        for i, stride in enumerate((2, 1, 1, 1)):
            x = nn.Conv(self.channels, (3, 3), strides=(stride, stride), padding="VALID", dtype=self.dtype,
                        kernel_init=conv_init, bias_init=zeros, name=f"conv{i}")(x)
            x = nn.relu(x)
        return x.astype(jnp.float32)


class Trunk(nn.Module):
    """Linear(feature_dim) + LayerNorm + tanh."""

    feature_dim: int

    @nn.compact
    def __call__(self, h):
        h = _dense(self.feature_dim, "linear")(h)
        h = nn.LayerNorm(epsilon=1e-5, name="norm")(h)
        return jnp.tanh(h)


class Encoder(nn.Module):
    """phi: [B, H, W, 3*stack] frames -> [B, feature_dim] latent z."""

    feature_dim: int
    conv_dtype: str = "float32"

    def setup(self):
        self.convnet = ConvNet(dtype=self.conv_dtype)
        self.trunk = Trunk(self.feature_dim)

    def conv_features(self, obs):
        return self.convnet(obs)

    def __call__(self, obs):
        h = self.convnet(obs)
        return self.trunk(h.reshape(h.shape[0], -1))


class StateEncoder(nn.Module):
    """Identity on flat state observations (DAC / DACfO / the state-based expert): z = s."""

    @nn.compact
    def __call__(self, obs):
        return obs.astype(jnp.float32)


class MLP(nn.Module):
    """Linear-ReLU-Linear-ReLU-Linear (the reference's 2-hidden-layer heads)."""

    hidden_dim: int
    out_dim: int

    @nn.compact
    def __call__(self, x):
        x = nn.relu(_dense(self.hidden_dim, "fc0")(x))
        x = nn.relu(_dense(self.hidden_dim, "fc1")(x))
        return _dense(self.out_dim, "out")(x)


class Actor(nn.Module):
    """z -> tanh mean action [B, action_dim] (the std comes from the schedule)."""

    action_dim: int
    hidden_dim: int = 1024

    @nn.compact
    def __call__(self, z):
        return jnp.tanh(MLP(self.hidden_dim, self.action_dim, name="policy")(z))


class Critic(nn.Module):
    """(z, a) -> (Q1 [B], Q2 [B])."""

    hidden_dim: int = 1024

    @nn.compact
    def __call__(self, z, action):
        h = jnp.concatenate([z, action], axis=-1)
        q1 = MLP(self.hidden_dim, 1, name="q1")(h)
        q2 = MLP(self.hidden_dim, 1, name="q2")(h)
        return q1[..., 0], q2[..., 0]


class Discriminator(nn.Module):
    """Discriminator input [B, D_in] -> logit [B] (expert = 1)."""

    hidden_dim: int = 1024

    @nn.compact
    def __call__(self, x):
        return MLP(self.hidden_dim, 1, name="net")(x)[..., 0]


class PatchDiscriminator(nn.Module):
    """[B, H, W, 2 * 3 * stack] pixel pairs (0..255) -> float32 [B, P, P] patch logits (expert = 1)."""

    dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        x = x.astype(jnp.float32) / 255.0 - 0.5
        for i, (channels, stride) in enumerate(((32, 2), (64, 1), (128, 1), (1, 1))):
            if i:
                x = nn.leaky_relu(x, 0.2)
            x = nn.Conv(channels, (4, 4), strides=(stride, stride), padding=((1, 1), (1, 1)), dtype=self.dtype,
                        kernel_init=conv_init, bias_init=zeros, name=f"conv{i}")(x)
        return x[..., 0].astype(jnp.float32)


class Networks:
    """The four modules of one agent, built from a Config and the action size."""

    def __init__(self, feature_dim: int, hidden_dim: int, action_dim: int, observation: str = "pixels",
                 algo: str = "laifo", conv_dtype: str = "float32"):
        self.encoder = Encoder(feature_dim, conv_dtype) if observation == "pixels" else StateEncoder()
        self.actor = Actor(action_dim, hidden_dim)
        self.critic = Critic(hidden_dim)
        self.discriminator = PatchDiscriminator(conv_dtype) if algo == "patchail" else Discriminator(hidden_dim)

    @classmethod
    def from_config(cls, config, action_dim: int) -> "Networks":
        return cls(config.feature_dim, config.hidden_dim, action_dim, config.observation, config.algo,
                   config.conv_dtype)
