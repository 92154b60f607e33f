"""The lattice goal space: an order embedding (Vendrov et al. 2016) over min-pooled sets of observations.

This project's own goal space, beyond the paper (whose GRU + discrete latent collapsed in this project's
first runs; ``docs/results/paper_space.md``). Each observation maps to a non-negative vector ``f(o)`` (softplus); a
sequence's goal is the element-wise min over its valid observations, so a larger set lies lower (is more abstract).
``E(x, y) = exp(-|max(0, y - x)|^2)`` says "x is more concrete than y": a true subset scores exactly 1 by construction.
Join (the least abstract goal above a set) is the element-wise min, meet the element-wise max: both exact.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from learn.goals.base import GoalSpace, bce_from_log, masked_or_all, pair_metrics
from learn.goals.config import LatticeConfig
from learn.goals.pairs import PairSampler
from learn.nets import MLP, ObsEncoder

BIG = 1e9  # "no observation": the neutral element of the min


class LatticeNet(nn.Module):
    """``[..., *obs_shape] -> f32[..., D]``, non-negative."""

    config: LatticeConfig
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


def log_parts(v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(log E, log (1 - E))`` of ``E = exp(-v)``, stable for small violations ``v``."""
    return -v, jnp.log(-jnp.expm1(-jnp.maximum(v, 1e-6)))


class LatticeGoalSpace(GoalSpace):
    """The lattice; see the module docstring. Its per-observation features are its single-observation goals."""

    kind = "lattice"
    exact_join = True

    def __init__(self, config: LatticeConfig, obs_shape: tuple[int, ...]):
        super().__init__(config, obs_shape)
        self.goal_dim = config.lattice_dim
        self.net = LatticeNet(config, self.obs_rank)
        self.sampler = PairSampler(config.pairs)

    def init(self, key: jax.Array):
        return self.net.init(key, jnp.zeros((1,) + self.obs_shape, jnp.float32))

    def features(self, params, obs: jax.Array) -> jax.Array:
        return self.net.apply(params, obs)

    def pool(self, params, feats: jax.Array, mask: jax.Array) -> jax.Array:
        return jnp.min(jnp.where(mask[..., None], feats, BIG), axis=-2)

    def encode_single(self, params, obs: jax.Array) -> jax.Array:
        return self.features(params, obs)

    def log_energy(self, params, x, y):
        return log_parts(violation(x, y))

    def energy(self, params, x, y):
        return jnp.exp(-violation(x, y))

    def join(self, params, goals, key=None, mask=None):
        inside = masked_or_all(goals, mask)
        top = jnp.min(jnp.where(inside[:, None], goals, jnp.inf), axis=0)  # f32[G]
        return top, self.energy(params, goals, top[None])

    def meet(self, params, goals, key=None, mask=None):
        inside = masked_or_all(goals, mask)
        bottom = jnp.max(jnp.where(inside[:, None], goals, -jnp.inf), axis=0)  # f32[G]
        return bottom, self.energy(params, bottom[None], goals)

    def loss(self, params, traj_obs, traj_ids, key, step):
        cfg = self.config
        pairs = self.sampler(key, traj_ids, cfg.batch_size)
        emb = self.features(params, traj_obs).reshape(-1, cfg.lattice_dim)  # f32[B*L, D], each observation once
        x = self.pool(params, emb[pairs.x_idx], pairs.x_mask)  # f32[N, D]
        y = self.pool(params, emb[pairs.y_idx], pairs.y_mask)
        v = violation(x, y)  # f32[N]
        bce = bce_from_log(*log_parts(v), pairs.label)
        l2 = cfg.embed_l2 * jnp.mean(jnp.sum(jnp.square(emb), axis=-1))
        metrics = {"loss_bce": bce, "loss_l2": l2, "embed_norm": jnp.mean(jnp.linalg.norm(emb, axis=-1))}
        metrics.update(pair_metrics(jnp.exp(-v), pairs))
        return bce + l2, metrics

    def generator_head(self, raw, key, scale):
        return nn.softplus(raw) * scale

    def generator_scale(self, goals):
        return jax.lax.stop_gradient(jnp.mean(goals)) / jnp.log(2.0)  # softplus(0) * scale = the mean goal value
