"""Network building blocks shared by the goal model (``learn/energy``) and contrastive RL (``learn/crl``)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """Dense layers with ReLU between them (none after the last). ``features`` lists every layer's width."""

    features: Sequence[int]
    activate_last: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            x = nn.Dense(width)(x)
            if i < len(self.features) - 1 or self.activate_last:
                x = nn.relu(x)
        return x


class NatureCNN(nn.Module):
    """The Nature-DQN encoder (Mnih et al. 2015) for ``uint8[..., 64, 64, 3]`` (or float in [0, 1]) images.

    Conv 32x8x8/4, 64x4x4/2, 64x3x3/1, then Dense ``features`` (256), ReLU throughout. Leading axes are kept.
    """

    features: int = 256

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        lead = images.shape[:-3]
        x = images.reshape((-1,) + images.shape[-3:])
        if x.dtype == jnp.uint8:
            x = x.astype(jnp.float32) / 255.0
        x = nn.relu(nn.Conv(32, (8, 8), strides=(4, 4), padding="VALID")(x))
        x = nn.relu(nn.Conv(64, (4, 4), strides=(2, 2), padding="VALID")(x))
        x = nn.relu(nn.Conv(64, (3, 3), strides=(1, 1), padding="VALID")(x))
        x = nn.relu(nn.Dense(self.features)(x.reshape((x.shape[0], -1))))
        return x.reshape(lead + (self.features,))


class ObsEncoder(nn.Module):
    """Observation encoder by modality: the Nature CNN for images (rank-3 observations), an MLP for vectors."""

    features: int = 256
    hidden: int = 256

    @nn.compact
    def __call__(self, obs: jax.Array, obs_rank: int) -> jax.Array:
        if obs_rank == 3:
            return NatureCNN(self.features)(obs)
        if obs_rank != 1:
            raise ValueError(f"observations must be vectors or HxWxC images, got rank {obs_rank}")
        return MLP((self.hidden, self.features), activate_last=True)(obs)


class ImageDecoder(nn.Module):
    """Vector -> ``f32[N, 64, 64, 3]`` in [0, 1] by transposed convolutions (the Nature CNN reversed)."""

    @nn.compact
    def __call__(self, g: jax.Array) -> jax.Array:
        x = nn.relu(nn.Dense(8 * 8 * 64)(g)).reshape((-1, 8, 8, 64))
        x = nn.relu(nn.ConvTranspose(64, (4, 4), strides=(2, 2))(x))  # 16x16
        x = nn.relu(nn.ConvTranspose(32, (4, 4), strides=(2, 2))(x))  # 32x32
        return nn.sigmoid(nn.ConvTranspose(3, (8, 8), strides=(2, 2))(x))  # 64x64
