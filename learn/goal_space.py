"""The interface every goal space implements, so that CRL, evaluation and the demo can use any of them.

Goal spaces (``learn/energy``): the paper's (GRU -> 16x16 discrete latent -> MLP energy), the lattice one
(min-pooled order embedding), and the observational baseline (goals in observation space, cosine similarity).

A goal space is a Python object holding only static configuration (made by
``learn.energy.make_goal_space(config, obs_shape)``); its parameters are a pytree passed
explicitly, so every method is a pure function that can be jitted or used inside ``jax.lax.scan``.

Sequences are given padded: ``obs: f32[N, T, *obs_shape]`` with ``mask: bool[N, T]`` (valid steps first; at
least one valid step per row). A single observation is a sequence of length 1.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax

Params = Any


class GoalSpace(Protocol):
    """What CRL and the evaluation need from a goal space."""

    goal_dim: int
    """Length of a goal vector ``g``."""

    obs_shape: tuple[int, ...]
    """Shape of one observation (given when the goal space is made)."""

    def init(self, key: jax.Array) -> Params:
        """Fresh parameters."""

    def encode(self, params: Params, obs: jax.Array, mask: jax.Array) -> jax.Array:
        """Deterministic goals ``f32[N, G]`` of the padded sequences ``obs: f32[N, T, ...]``, ``mask: bool[N, T]``."""

    def energy(self, params: Params, x: jax.Array, y: jax.Array) -> jax.Array:
        """``f32[...]`` in [0, 1]: how strongly goal ``x: f32[..., G]`` is more concrete than ``y: f32[..., G]``."""

    def loss(
        self, params: Params, traj_obs: jax.Array, key: jax.Array, step: jax.Array, traj_ids: jax.Array | None = None
    ) -> tuple[jax.Array, dict]:
        """Training loss on a batch of trajectories ``traj_obs: f32[B, L, ...]`` (pairs are drawn inside).

        ``step`` (int32 scalar) is the number of env steps seen so far, for warm-up schedules. ``traj_ids``
        (``int32[B, L]``, optional) gives each observation's identity for exact subset labels (e.g. the
        GridWorld cell); without it every step counts as distinct. Returns the scalar loss and a dict of
        scalar metrics.
        """
