"""The observational-goal baseline: goals are observations, compared by cosine similarity.

Nothing is learned for the goal space itself; a sequence's goal is its last valid observation (flattened).
``energy`` maps cosine similarity to [0, 1] as ``(1 + cos) / 2`` so that it fits the shared interface; the
reward encoding trains its own calibration on top of the cosine (``learn/energy/reward_encoding.py``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from learn.energy.config import GoalModelConfig


def cosine(x: jax.Array, y: jax.Array) -> jax.Array:
    """``f32[...]`` cosine similarity of ``x, y: f32[..., D]`` (0 where either is zero)."""
    norm = lambda v: jnp.sqrt(jnp.sum(v * v, axis=-1) + 1e-12)  # differentiable at 0 too
    return jnp.sum(x * y, axis=-1) / (norm(x) * norm(y))


class ObservationalGoalSpace:
    """Implements :class:`learn.goal_space.GoalSpace` with goals in observation space."""

    def __init__(self, config: GoalModelConfig, obs_shape: tuple[int, ...]):
        self.config = config
        self.obs_shape = tuple(obs_shape)
        self.goal_dim = math.prod(self.obs_shape)

    def init(self, key: jax.Array):
        return {}

    def encode(self, params, obs, mask):
        last = jnp.maximum(mask.sum(axis=1) - 1, 0)  # int32[N]
        picked = jnp.take_along_axis(obs, last.reshape((-1, 1) + (1,) * (obs.ndim - 2)), axis=1)[:, 0]
        return picked.reshape(obs.shape[0], -1).astype(jnp.float32)

    def energy(self, params, x, y):
        return 0.5 * (1.0 + cosine(x, y))

    def join(self, params, goals, key=None):
        """The direction closest in cosine to all ``goals`` (their normalised mean), ``f32[1, D]``."""
        unit = goals / jnp.maximum(jnp.linalg.norm(goals, axis=-1, keepdims=True), 1e-8)
        top = jnp.mean(unit, axis=0, keepdims=True)
        return top, self.energy(params, goals[None], top[:, None])

    meet = join

    def loss(self, params, traj_obs, key, step, traj_ids=None):
        return jnp.float32(0.0), {}
