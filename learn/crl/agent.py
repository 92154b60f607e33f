"""The published way to act: an :class:`Agent` (config, networks, goal encoding, parameters) with ``act``.

``Agent.act(obs, goal, key)`` gives env actions for observations and goals; ``Agent.goal(obs)`` encodes
observations as the goals the agent is conditioned on (raw observations, or a goal space's latents), and
``Agent.policy(goal)`` is a ``policy(state, key)`` for ``envs.rollout``: conditioned on a fixed goal, or on each
env's own ``goal`` observation. Every evaluation (goal reaching, novel rewards, zero-shot) acts through it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct

from learn.crl.config import CRLConfig
from learn.crl.networks import (
    CRLParams,
    Nets,
    goal_features,
    make_nets,
    scale_action,
    state_features,
    tanh_gaussian_sample,
)
from learn.goals import ObservationalConfig, make_goal_space
from learn.goals.base import GoalSpace


class GoalEncoding:
    """How observations become the goals the agent is conditioned on (raw, or through a goal space)."""

    def __init__(self, goal_space: GoalSpace | None):
        self.goal_space = goal_space

    def single(self, goal_params, obs: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of single observations ``[N, *obs]`` (raw observations without a goal space)."""
        if self.goal_space is None:
            return obs
        return self.goal_space.encode_single(goal_params, obs)

    def reward_space(self, obs_shape: tuple[int, ...], goal_params) -> tuple[GoalSpace, object]:
        """``(space, params)`` rewards are encoded in for this agent (``learn.goals.encode_reward``): its goal space,
        or observation space (the cosine baseline) for observational goals."""
        if self.goal_space is not None:
            return self.goal_space, goal_params
        return observation_space(tuple(obs_shape)), {}

    def from_space(self, goal: jax.Array, obs_shape: tuple[int, ...]) -> jax.Array:
        """A goal ``f32[G]`` of :meth:`reward_space` as the agent takes it: a latent as it is, an observational goal
        reshaped to an observation (images as floats in [0, 1])."""
        return goal if self.goal_space is not None else goal.reshape(obs_shape)

    def sequence(self, goal_params, obs: jax.Array, mask: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of padded sequences ``obs: [N, S, *obs]``, ``mask: bool[N, S]`` (raw observations:
        the first one)."""
        if self.goal_space is None:
            return obs[:, 0]
        return self.goal_space.encode(goal_params, obs, mask)


@functools.cache
def observation_space(obs_shape: tuple[int, ...]) -> GoalSpace:
    """The observational goal space of ``obs_shape`` (one object per shape, so compiled functions are shared)."""
    return make_goal_space(ObservationalConfig(), obs_shape)


def actor_outputs(nets: Nets, params: CRLParams, obs: jax.Array, goal: jax.Array, obs_latent=None):
    """The actor's logits (discrete) or ``(mean, log_std)`` for ``obs: [B, *obs]``, ``goal: f32[B, *goal]``
    (``obs_latent: f32[B, G]``, the goal space's latent of ``obs``, for networks with ``state_latent``)."""
    feat = state_features(nets, params, params.encoder, obs, obs_latent)
    return nets.actor.apply(params.actor, feat, goal_features(nets, params, goal))


def policy_action(nets: Nets, params: CRLParams, obs, goal, key, deterministic: bool, obs_latent=None):
    """Actions for ``obs: [B, *obs]``, ``goal: f32[B, *goal]`` (and ``obs_latent``, see :func:`actor_outputs`):
    env actions and what ``phi`` / the buffer stores.

    Discrete: ``int32[B]`` (both). Continuous: env action scaled to the box, and the squashed one in (-1, 1).
    """
    if nets.actions.discrete:
        logits = actor_outputs(nets, params, obs, goal, obs_latent)
        act = jnp.argmax(logits, -1) if deterministic else jax.random.categorical(key, logits, axis=-1)
        act = act.astype(jnp.int32)
        return act, act
    mean, log_std = actor_outputs(nets, params, obs, goal, obs_latent)
    squashed = jnp.tanh(mean) if deterministic else tanh_gaussian_sample(key, mean, log_std)[0]
    return scale_action(nets.actions, squashed), squashed


def make_static(config: CRLConfig, actions, obs_shape: tuple[int, ...], goal_space: GoalSpace | None):
    """``(nets, goal encoding)`` of an agent of ``config`` for an env with ``actions`` and ``obs_shape``."""
    nets = make_nets(config.network, actions, len(obs_shape), obs_goals=goal_space is None)
    return nets, GoalEncoding(goal_space)


@struct.dataclass
class Agent:
    """A goal-conditioned CRL agent. A pytree (its parameters are leaves), so it goes into jitted functions."""

    params: CRLParams
    goal_params: object  # the goal space's parameters ({} without one)
    nets: Nets = struct.field(pytree_node=False)
    goals: GoalEncoding = struct.field(pytree_node=False)
    deterministic: bool = struct.field(pytree_node=False, default=False)
    """Act by the mode of the policy (else sample it; sampling escapes loops)."""

    def goal(self, obs: jax.Array) -> jax.Array:
        """The goals ``f32[N, G]`` of single observations ``[N, *obs]``."""
        return self.goals.single(self.goal_params, obs)

    def act(self, obs: jax.Array, goal: jax.Array, key: jax.Array) -> jax.Array:
        """Env actions for observations ``[B, *obs]`` and goals ``f32[B, G]`` (from :meth:`goal`, a reward
        encoding, a join...)."""
        latent = self.goal(obs) if self.nets.state_latent else None
        return policy_action(self.nets, self.params, obs, goal, key, self.deterministic, latent)[0]

    def policy(self, goal: jax.Array | None = None):
        """``policy(state, key) -> action`` for ``envs.rollout``: conditioned on ``goal: f32[G]`` for every env, or
        (``None``) on each env's own goal observation ``state.goal``."""

        def act(state, key):
            g = self.goal(state.goal) if goal is None else jnp.broadcast_to(goal, (state.obs.shape[0],) + goal.shape)
            return self.act(state.obs, g, key)

        return act
