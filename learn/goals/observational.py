"""The observational-goal baseline: goals are observations, compared by cosine similarity.

Nothing is learned for the goal space itself; a sequence's goal is its last valid observation (flattened).
``energy`` maps cosine similarity to [0, 1] as ``(1 + cos) / 2`` so that it fits the protocol; ``score`` and
``rank_score`` are the cosine itself (paper section 2, "Goal Visualization"), and the reward encoding trains its
own calibration ``sigmoid(a cos + b)`` on top of the cosine (paper: "observational goals use cosine similarity").
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from learn.goals.base import GoalSpace, masked_or_all
from learn.goals.config import ObservationalConfig


def cosine(x: jax.Array, y: jax.Array) -> jax.Array:
    """``f32[...]`` cosine similarity of ``x, y: f32[..., D]`` (0 where either is zero)."""
    norm = lambda v: jnp.sqrt(jnp.sum(v * v, axis=-1) + 1e-12)  # differentiable at 0 too
    return jnp.sum(x * y, axis=-1) / (norm(x) * norm(y))


class ObservationalGoalSpace(GoalSpace):
    """Goals in observation space (see the module docstring)."""

    kind = "observational"
    trainable = False

    def __init__(self, config: ObservationalConfig, obs_shape: tuple[int, ...]):
        super().__init__(config, obs_shape)
        self.goal_dim = math.prod(self.obs_shape)
        self.generator_image = self.obs_rank == 3

    def init(self, key: jax.Array):
        return {}

    def features(self, params, obs):
        """The flattened observation as floats (``uint8`` images scaled to [0, 1], as the CNNs see them)."""
        lead = obs.shape[: obs.ndim - self.obs_rank]
        flat = obs.reshape(lead + (self.goal_dim,))
        return flat.astype(jnp.float32) / 255.0 if flat.dtype == jnp.uint8 else flat.astype(jnp.float32)

    def pool(self, params, feats, mask):
        last = jnp.maximum(mask.sum(axis=1) - 1, 0)  # int32[N]
        return jnp.take_along_axis(feats, last[:, None, None], axis=1)[:, 0]

    def encode_single(self, params, obs):
        return self.features(params, obs)

    def log_energy(self, params, x, y):
        c = cosine(x, y)
        return jnp.log(0.5 * (1.0 + c) + 1e-12), jnp.log(0.5 * (1.0 - c) + 1e-12)

    def energy(self, params, x, y):
        return 0.5 * (1.0 + cosine(x, y))

    def score(self, params, goals, target):
        return cosine(goals, target[None])

    rank_score = score  # the cosine already ranks without saturating

    def _centre(self, goals, mask):
        inside = masked_or_all(goals, mask)[:, None]
        if self.config.normalise_join:
            goals = goals / jnp.maximum(jnp.linalg.norm(goals, axis=-1, keepdims=True), 1e-8)
        return jnp.sum(jnp.where(inside, goals, 0.0), axis=0) / jnp.maximum(inside.sum(), 1)

    def join(self, params, goals, key=None, mask=None):
        """The direction closest in cosine to the goals in ``mask`` (their normalised mean), ``f32[G]``."""
        top = self._centre(goals, mask)
        return top, self.energy(params, goals, top[None])

    def meet(self, params, goals, key=None, mask=None):
        """As :meth:`join`: cosine similarity has no order, so the join and the meet coincide."""
        bottom = self._centre(goals, mask)
        return bottom, self.energy(params, bottom[None], goals)

    def loss(self, params, traj_obs, traj_ids, key, step):
        return jnp.float32(0.0), {}

    def reward_log_energy(self, params, goals, target, calibration):
        scale, bias = calibration
        logit = scale * cosine(goals, target) + bias
        return jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit)
