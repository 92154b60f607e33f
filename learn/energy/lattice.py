"""The lattice goal space: an order embedding (Vendrov et al. 2016) over min-pooled sets of observations.

Each observation maps to a non-negative vector ``f(o)`` (softplus); a sequence's goal is the element-wise min
over its valid observations, so a larger set lies lower (is more abstract). ``E(x, y) = exp(-|max(0, y - x)|^2)``
says "x is more concrete than y": a true subset scores exactly 1 by construction. Join (the least abstract goal
above a set) is the element-wise min, meet the element-wise max: both closed-form.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from learn.energy.base import bce_from_log, default_ids, pair_metrics
from learn.energy.config import GoalModelConfig
from learn.energy.pairs import PairSampler
from learn.nets import MLP, ObsEncoder

BIG = 1e9  # "no observation": the neutral element of the min


class LatticeNet(nn.Module):
    """``f32[..., *obs_shape] -> f32[..., D]``, non-negative."""

    config: GoalModelConfig
    obs_rank: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        cfg = self.config
        lead = obs.shape[: obs.ndim - self.obs_rank]
        flat = obs.reshape((-1,) + obs.shape[obs.ndim - self.obs_rank :])
        h = ObsEncoder(cfg.obs_features, cfg.hidden)(flat, self.obs_rank)
        e = nn.softplus(MLP((cfg.hidden, cfg.lattice_dim))(h))
        return e.reshape(lead + (cfg.lattice_dim,))


def violation(x: jax.Array, y: jax.Array) -> jax.Array:
    """``f32[...]``: ``|max(0, y - x)|^2``, zero exactly when ``y <= x`` element-wise."""
    return jnp.sum(jnp.square(jnp.maximum(y - x, 0.0)), axis=-1)


class LatticeGoalSpace:
    """Implements :class:`learn.goal_space.GoalSpace`; join / meet are exact."""

    def __init__(self, config: GoalModelConfig, obs_shape: tuple[int, ...]):
        self.config = config
        self.obs_shape = tuple(obs_shape)
        self.goal_dim = config.lattice_dim
        self.net = LatticeNet(config, len(self.obs_shape))
        self.sampler = PairSampler(config.pairs)

    def init(self, key: jax.Array):
        return self.net.init(key, jnp.zeros((1,) + self.obs_shape, jnp.float32))

    def embed(self, params, obs: jax.Array) -> jax.Array:
        """Single-observation goals ``f32[..., D]`` of ``obs: f32[..., *obs_shape]``."""
        return self.net.apply(params, obs)

    @staticmethod
    def pool(embeddings: jax.Array, mask: jax.Array) -> jax.Array:
        """The goal of a set: the min over its valid ``embeddings: f32[N, T, D]`` (``mask: bool[N, T]``)."""
        return jnp.min(jnp.where(mask[..., None], embeddings, BIG), axis=-2)

    def encode(self, params, obs: jax.Array, mask: jax.Array) -> jax.Array:
        return self.pool(self.embed(params, obs), mask)

    def energy(self, params, x: jax.Array, y: jax.Array) -> jax.Array:
        return jnp.exp(-violation(x, y))

    def join(self, params, goals: jax.Array, key: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """The least abstract goal above all of ``goals: f32[n, D]`` as ``f32[1, D]``, and ``E(g_i, join)``
        as ``f32[1, n]`` (all 1 by construction)."""
        top = jnp.min(goals, axis=0, keepdims=True)
        return top, self.energy(params, goals[None], top[:, None])

    def meet(self, params, goals: jax.Array, key: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """The most abstract goal below all of ``goals`` as ``f32[1, D]``, and ``E(meet, g_i)`` as ``f32[1, n]``."""
        bottom = jnp.max(goals, axis=0, keepdims=True)
        return bottom, self.energy(params, bottom[:, None], goals[None])

    def loss(self, params, traj_obs, key, step, traj_ids=None):
        cfg = self.config
        ids = default_ids(traj_obs) if traj_ids is None else traj_ids
        pairs = self.sampler(key, ids, cfg.batch_size)
        emb = self.embed(params, traj_obs).reshape(-1, cfg.lattice_dim)  # f32[B*L, D], each observation once
        x = self.pool(emb[pairs.x_idx], pairs.x_mask)  # f32[N, D]
        y = self.pool(emb[pairs.y_idx], pairs.y_mask)
        v = violation(x, y)  # f32[N]
        log_e = -v
        log_not_e = jnp.log(-jnp.expm1(-jnp.maximum(v, 1e-6)))
        bce = bce_from_log(log_e, log_not_e, pairs.label)
        l2 = cfg.embed_l2 * jnp.mean(jnp.sum(jnp.square(emb), axis=-1))
        metrics = {"loss_bce": bce, "loss_l2": l2, "embed_norm": jnp.mean(jnp.linalg.norm(emb, axis=-1))}
        metrics.update(pair_metrics(jnp.exp(-v), pairs))
        return bce + l2, metrics
