"""Diverse data for goal-space training: trajectories from uniformly drawn starts under a random policy.

An env with ``random_walks(key, n, L)`` (GridWorld) provides them itself. Any other env is run as a batch
(``envs.make(name, num_envs=..., **env_kwargs)``): ``reset`` draws the starts (uniform over the free region
for the maze), then ``jax.lax.scan`` of ``env.step`` under uniformly random actions. Identities come from
``env.observation_ids(state)``; an env without it gets one identity per step (every observation distinct).

A trajectory must never cross an episode end (its observations would jump to a new start): collection turns
off goal termination (``terminate_at_goal=False``) and lengthens episodes to at least the trajectory length,
and raises if an episode still ended inside a trajectory. Observations keep the env's dtype (``uint8`` images:
12 KiB each at 64x64x3).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math

import jax
import jax.numpy as jnp

import envs
from envs.core import check_positive_int

MAX_COLLECT_ENVS = 256
"""Most envs stepped at once while collecting (bounds the scan's output and the renderer's batch)."""


def data_env_kwargs(name: str, env_kwargs: dict, length: int) -> dict:
    """``env_kwargs`` for collecting trajectories of ``length`` observations: no goal termination and episodes
    of at least ``length`` steps (where the env's config has those fields)."""
    module_name, _, config_cls = envs.REGISTRY[name]
    fields = {f.name for f in dataclasses.fields(getattr(importlib.import_module(module_name), config_cls))}
    kwargs = dict(env_kwargs)
    if "terminate_at_goal" in fields:
        kwargs["terminate_at_goal"] = False
    if "episode_length" in fields:
        kwargs["episode_length"] = max(int(kwargs.get("episode_length", length)), length)
    return kwargs


def make_collector(name: str, env_kwargs: dict, length: int, num_envs: int):
    """``(env, collect)``: the collecting env and a jitted ``key -> (obs, ids, crossed)`` collecting
    ``num_envs`` random-action trajectories of ``length`` observations: ``obs: [num_envs, length, *obs_shape]``
    (the env's dtype), ``ids: int32[num_envs, length]`` and ``crossed: bool[]``, whether any trajectory crossed
    an episode end. Cached: equal arguments share one env and one compiled ``collect``."""
    check_positive_int("length", length)
    check_positive_int("num_envs", num_envs)
    return _make_collector(name, tuple(sorted(data_env_kwargs(name, env_kwargs, length).items())), length, num_envs)


@functools.lru_cache(maxsize=8)
def _make_collector(name: str, kwargs: tuple, length: int, num_envs: int):
    env = envs.make(name, num_envs=num_envs, **dict(kwargs))
    has_ids = hasattr(env, "observation_ids")

    def ids_of(state):  # int32[E]; -1 where the env has no ids (collect_trajectories numbers the steps)
        return env.observation_ids(state) if has_ids else jnp.full((num_envs,), -1, jnp.int32)

    def collect(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(k_reset)

        def body(state, key):
            state = env.step(state, env.spec.actions.sample(key, num_envs))
            return state, (state.obs, ids_of(state), state.terminated | state.truncated)

        _, (obs, ids, done) = jax.lax.scan(body, state, jax.random.split(k_act, length - 1))  # [L-1, E, ...]
        obs = jnp.concatenate([state.obs[None], obs]).swapaxes(0, 1)  # [E, L, *obs_shape]
        ids = jnp.concatenate([ids_of(state)[None], ids]).swapaxes(0, 1)  # int32[E, L]
        return obs, ids, done.any()

    return env, jax.jit(collect)


def collect_trajectories(name: str, env_kwargs: dict, key, num: int, length: int,
                         max_envs: int = MAX_COLLECT_ENVS) -> tuple[jax.Array, jax.Array]:  # fmt: skip
    """Diverse data from env ``name``: ``num`` random-action trajectories of ``length`` observations, each from a
    fresh ``reset`` start. Returns ``obs: [num, length, *obs_shape]`` (e.g. ``u8[N, L, 64, 64, 3]``) and
    ``ids: int32[num, length]`` (see the module docstring).

    Collected in ``ceil(num / max_envs)`` equal batches written into one preallocated buffer (peak memory: the
    data plus one batch). Raises ``RuntimeError`` if a trajectory crossed an episode end.
    """
    check_positive_int("num", num)
    check_positive_int("max_envs", max_envs)
    rounds = math.ceil(num / max_envs)
    per = math.ceil(num / rounds)
    env, collect = make_collector(name, env_kwargs, length, per)
    obs_dtype = jnp.dtype(env.spec.obs_dtype)
    obs = jnp.zeros((rounds * per, length, *env.spec.obs_shape), obs_dtype)
    ids = jnp.zeros((rounds * per, length), jnp.int32)
    write = jax.jit(lambda buf, part, i: jax.lax.dynamic_update_slice_in_dim(buf, part, i * per, 0),
                    donate_argnums=0)  # fmt: skip
    crossed = False
    for i in range(rounds):
        part_obs, part_ids, part_crossed = collect(jax.random.fold_in(key, i))
        obs = write(obs, part_obs.astype(obs_dtype), i)
        ids = write(ids, part_ids, i)
        crossed |= bool(part_crossed)
        del part_obs
    if crossed:
        raise RuntimeError(f"a {name} trajectory of {length} steps crossed an episode end; lengthen its episodes")
    if rounds * per != num:
        obs, ids = obs[:num], ids[:num]
    if not hasattr(env, "observation_ids"):
        ids = jnp.arange(num * length, dtype=jnp.int32).reshape(num, length)  # every observation distinct
    return obs, ids


def diverse_data(env, name: str, env_kwargs: dict, key, num: int, length: int) -> tuple[jax.Array, jax.Array]:
    """``(obs, ids)`` of ``num`` diverse trajectories of ``length``: ``env.random_walks`` where ``env`` has it
    (GridWorld), else :func:`collect_trajectories` of env ``name`` with ``env_kwargs``."""
    if hasattr(env, "random_walks"):
        obs, _, ids = env.random_walks(key, num, length)
        return obs, ids
    return collect_trajectories(name, env_kwargs, key, num, length)
