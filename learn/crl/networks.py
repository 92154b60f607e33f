"""CRL networks: the contrastive critic ``phi(s, a)``, ``psi(g)`` and the goal-conditioned actor (paper A.3).

Vector observations go into the MLPs as they are; image observations (rank 3) first through one Nature CNN
(``learn/nets.py``) whose features all three share (trained by the critic's loss only). Discrete actions enter
``phi`` one-hot; the discrete actor outputs categorical logits, the continuous one the mean and log-std of a
tanh-squashed Gaussian.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs.core import BoxActions, DiscreteActions
from learn.crl.config import NetworkConfig
from learn.nets import MLP, NatureCNN

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class ObsFeatures(nn.Module):
    """Observation features shared by ``phi``, the actor and (observational image goals) ``psi``: the identity
    for vectors, the Nature CNN for images (``obs_rank`` 3), so that a batch's CNN runs once per observation."""

    obs_rank: int
    image_features: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.obs_rank == 3:
            return NatureCNN(self.image_features)(obs)
        return obs.astype(jnp.float32)


class StateActionEncoder(nn.Module):
    """``phi(s, a)``: observation features ``f32[..., F]``, action (one-hot or vector) ``f32[..., A]`` ->
    ``f32[..., K]``."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, features: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([features, action.astype(jnp.float32)], axis=-1)
        return MLP(tuple(self.config.critic_hidden) + (self.config.repr_dim,))(x)


class GoalEncoder(nn.Module):
    """``psi(g)``: goal features ``f32[..., G]`` (latent goals, or observation features) -> ``f32[..., K]``."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, goal: jax.Array) -> jax.Array:
        return MLP(tuple(self.config.critic_hidden) + (self.config.repr_dim,))(goal)


class Actor(nn.Module):
    """``pi(a | s, g)`` of observation and goal features: categorical logits ``f32[..., n]`` or Gaussian
    ``(mean, log_std)`` ``f32[..., A]`` each."""

    config: NetworkConfig
    num_outputs: int
    discrete: bool

    @nn.compact
    def __call__(self, features: jax.Array, goal: jax.Array):
        x = jnp.concatenate([features, goal], axis=-1)
        width = self.num_outputs if self.discrete else 2 * self.num_outputs
        out = MLP(tuple(self.config.actor_hidden) + (width,))(x)
        if self.discrete:
            return out
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def energy(phi: jax.Array, psi: jax.Array, kind: str) -> jax.Array:
    """Critic logits between ``phi: f32[..., K]`` and ``psi: f32[..., K]`` (broadcast): ``f32[...]``."""
    if kind == "dot":
        return jnp.sum(phi * psi, axis=-1)
    return -jnp.sqrt(jnp.sum((phi - psi) ** 2, axis=-1) + 1e-12)


def pairwise_energy(phi: jax.Array, psi: jax.Array, kind: str) -> jax.Array:
    """All-pairs critic logits ``f32[B, B]`` of ``phi: f32[B, K]`` and ``psi: f32[B, K]`` (row: phi)."""
    if kind == "dot":
        return phi @ psi.T
    sq = jnp.sum(phi**2, -1)[:, None] + jnp.sum(psi**2, -1)[None, :] - 2.0 * phi @ psi.T  # f32[B, B]
    return -jnp.sqrt(jnp.maximum(sq, 0.0) + 1e-12)


def action_features(actions: DiscreteActions | BoxActions, action: jax.Array) -> jax.Array:
    """What ``phi`` sees of an action: one-hot ``f32[..., n]`` for discrete ``int32[...]``, else the vector."""
    if isinstance(actions, DiscreteActions):
        return jax.nn.one_hot(action, actions.n, dtype=jnp.float32)
    return action.astype(jnp.float32)


def tanh_gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample of ``tanh(N(mean, std))`` in (-1, 1): action ``f32[..., A]``, log-prob ``f32[...]``."""
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)  # f32[..., A]
    logp = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)
    # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)), numerically stable.
    logp = logp - jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    return jnp.tanh(u), logp


def scale_action(actions: BoxActions, squashed: jax.Array) -> jax.Array:
    """Map ``f32[..., A]`` in (-1, 1) to ``[low, high]``."""
    return actions.low + 0.5 * (squashed + 1.0) * (actions.high - actions.low)


def unscale_action(actions: BoxActions, action: jax.Array) -> jax.Array:
    """Inverse of :func:`scale_action`: env actions in ``[low, high]`` to ``[-1, 1]``."""
    return 2.0 * (action - actions.low) / (actions.high - actions.low) - 1.0
