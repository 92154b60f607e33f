"""Scoring a CRL agent on fresh episodes through ``envs.rollout``, built on its :class:`~learn.crl.trainer.Trainer`.

- :func:`make_evaluate`: goal success on the original goal-reaching task (the config's ``eval_env``), the agent
  conditioned on each env's goal;
- :func:`make_abstract_evaluate`: success at reaching random abstract goals (the join of the states of a random
  region of diverse data, :func:`abstract_targets`);
- :func:`make_evaluation`: what the training loop logs at each evaluation, one ``dict`` of both;
- :func:`random_success`: the uniform random policy's goal success, the floor a learner must beat.

The evaluations act with the trainer's networks and goal adapters (``trainer.nets``, ``trainer.goals``); only the
env is made again, with a batch of one env per episode (and, for abstract goals, no termination at the env's own
goal), and it must observe and act as the training env does.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

import envs
from envs.core import Env
from envs.rollout import random_policy, rollout
from learn.crl.agent import Agent
from learn.crl.config import CRLConfig
from learn.crl.networks import CRLParams
from learn.crl.trainer import Trainer
from learn.goals.base import GoalSpace


def eval_env(trainer: Trainer, num_episodes: int, **fields) -> Env:
    """The config's ``eval_env`` (with ``fields`` replaced) in a batch of ``num_episodes``, refused
    (``ValueError``) where its observations or actions are not the training env's, which the networks were made
    for."""
    config = trainer.config.eval_env
    env = envs.make(dataclasses.replace(config, **fields) if fields else config, num_envs=num_episodes)
    for name in ("obs_shape", "obs_dtype", "actions"):
        if getattr(env.spec, name) != getattr(trainer.spec, name):
            raise ValueError(f"the evaluation env's {name} {getattr(env.spec, name)!r} is not the training env's "
                             f"{getattr(trainer.spec, name)!r}")  # fmt: skip
    return env


def goal_success(env, policy, key: jax.Array, num_steps: int) -> jax.Array:
    """``f32[]``: the fraction of envs whose first episode reaches its goal (a step with reward, before the
    episode ends) within ``num_steps`` steps of ``policy`` from a fresh reset."""

    def record(state, action, nxt):
        return nxt.reward > 0, nxt.terminated | nxt.truncated

    _, (reached, done) = rollout(env, policy, key, num_steps, record=record)  # bool[T, E] each
    finished_before = jnp.cumsum(done, axis=0) - done > 0  # an earlier step ended the first episode
    return jnp.mean(jnp.any(reached & ~finished_before, axis=0).astype(jnp.float32))


def make_evaluate(trainer: Trainer, num_episodes: int = 256):
    """A jitted ``evaluate(params, goal_params, key) -> f32[]``: goal success on ``num_episodes`` fresh episodes.

    Each env plays one episode of the original goal-reaching task (start and goal drawn by the env) with the
    agent conditioned on the env's ``goal``; success is reaching the goal before the episode ends.
    """
    env = eval_env(trainer, num_episodes)
    deterministic = trainer.config.eval_deterministic

    def evaluate(params: CRLParams, goal_params, key: jax.Array) -> jax.Array:
        agent = Agent(params, goal_params, trainer.nets, trainer.goals, deterministic)
        return goal_success(env, agent.policy(), key, env.spec.episode_length)

    return jax.jit(evaluate)


def abstract_targets(space: GoalSpace, space_params, states, start_xy: jax.Array, key: jax.Array,
                     region: int, candidates: int = 8):  # fmt: skip
    """Random abstract goals for episodes starting at ``start_xy: f32[E, 2]``: for each, a region of the diverse
    ``states`` (``P`` of them; ``pos[:, :2]`` is where a state is) and the space's join of its states' goals.

    A region is the disc around a random state (the anchor) holding its ``region`` nearest states; of
    ``candidates`` anchors drawn per episode the first whose disc leaves the start outside is kept. Returns the
    goals ``f32[E, G]``, the discs' centres ``f32[E, 2]`` and radii ``f32[E]``, and ``valid: bool[E]`` (some
    candidate left the start outside). Positions only define the region and score it: the agent sees the goal.
    """
    k_anchor, k_join = jax.random.split(key)
    xy = states.pos[:, :2].astype(jnp.float32)  # f32[P, 2]
    goals = space.encode_single(space_params, states.obs)  # f32[P, G]
    n = start_xy.shape[0]
    anchors = jax.random.randint(k_anchor, (n, candidates), 0, xy.shape[0])  # int32[E, C]
    centre = xy[anchors]  # f32[E, C, 2]
    dist = jnp.linalg.norm(centre[:, :, None, :] - xy[None, None], axis=-1)  # f32[E, C, P]
    radius = jnp.sort(dist, axis=-1)[..., region - 1] + 1e-4  # f32[E, C]
    outside = jnp.linalg.norm(start_xy[:, None, :] - centre, axis=-1) > radius  # bool[E, C]
    pick = jnp.argmax(outside, axis=1)  # int32[E]: the first candidate with the start outside
    rows = jnp.arange(n)
    centre, radius, dist = centre[rows, pick], radius[rows, pick], dist[rows, pick]  # [E, 2], [E], [E, P]
    members = dist <= radius[:, None]  # bool[E, P]
    keys = jax.random.split(k_join, n)
    joined = jax.vmap(lambda m, k: space.join(space_params, goals, k, m)[0])(members, keys)  # f32[E, G]
    return joined, centre, radius, jnp.any(outside, axis=1)


def make_abstract_evaluate(trainer: Trainer, num_episodes: int = 256, pool: int = 512, region_fraction: float = 0.1):
    """A jitted ``evaluate(params, goal_params, key) -> f32[]``: success at reaching random abstract goals.

    Each of ``num_episodes`` episodes (the eval env's length, from its random starts, no termination at its own
    goal) gets a region of ``pool`` uniformly drawn states (a disc holding ``region_fraction`` of them, the start
    outside it: :func:`abstract_targets`) and the agent is conditioned on the join of the region's goals (in its
    goal space; observational agents: the observational space's join, the normalised mean observation). Success:
    a state inside the disc is reached before the episode ends; the rate is over episodes whose start could be
    kept outside.
    """
    if not 0.0 < region_fraction < 1.0:
        raise ValueError(f"region_fraction must be in (0, 1), got {region_fraction!r}")
    env = eval_env(trainer, num_episodes, terminate_at_goal=False)
    shape, goals = env.spec.obs_shape, trainer.goals
    region = max(2, round(region_fraction * pool))
    deterministic = trainer.config.eval_deterministic

    def evaluate(params: CRLParams, goal_params, key: jax.Array) -> jax.Array:
        agent = Agent(params, goal_params, trainer.nets, goals, deterministic)
        space, space_params = goals.reward_space(shape, goal_params)
        k_pool, k_target, k_reset, k_run = jax.random.split(key, 4)
        first = env.reset(k_reset)
        targets, centre, radius, valid = abstract_targets(space, space_params, env.sample_states(k_pool, pool),
                                                          first.pos[:, :2], k_target, region)  # fmt: skip
        targets = jax.vmap(lambda g: goals.from_space(g, shape))(targets)  # f32[E, *goal]

        def policy(state, k):
            return agent.act(state.obs, targets, k)

        def record(state, action, nxt):
            inside = jnp.linalg.norm(nxt.final_pos[:, :2] - centre, axis=-1) <= radius  # bool[E]
            return inside, nxt.terminated | nxt.truncated

        _, (inside, done) = rollout(env, policy, k_run, env.spec.episode_length, first, record)  # bool[T, E] each
        ended = jnp.cumsum(done, axis=0) - done > 0
        success = jnp.any(inside & ~ended, axis=0) & valid  # bool[E]
        return jnp.sum(success) / jnp.maximum(jnp.sum(valid), 1)

    return jax.jit(evaluate)


def make_evaluation(trainer: Trainer, num_episodes: int = 256, abstract_episodes: int = 0):
    """A jitted ``evaluate(params, goal_params, key) -> dict[str, f32[]]``: ``"success"`` (:func:`make_evaluate`
    on ``num_episodes``) and, where ``abstract_episodes`` is above 0, ``"abstract_success"``
    (:func:`make_abstract_evaluate` on that many, with a key of its own)."""
    success = make_evaluate(trainer, num_episodes)
    abstract = make_abstract_evaluate(trainer, abstract_episodes) if abstract_episodes else None

    def evaluate(params: CRLParams, goal_params, key: jax.Array) -> dict[str, jax.Array]:
        out = {"success": success(params, goal_params, key)}
        if abstract is not None:
            out["abstract_success"] = abstract(params, goal_params, jax.random.fold_in(key, 1))
        return out

    return jax.jit(evaluate)


def random_success(config: CRLConfig, num_episodes: int = 1024, seed: int = 0) -> float:
    """Goal success of the uniform random policy on the configured env (the floor a learner must beat)."""
    env = envs.make(config.eval_env, num_envs=num_episodes)
    run = jax.jit(lambda key: goal_success(env, random_policy(env), key, env.spec.episode_length))
    return float(run(jax.random.key(seed)))

