"""Diverse data for any env (``Env.diverse_trajectories``): random-action trajectories from uniform states.

Each trajectory starts from a state of ``env.sample_states`` (uniform over the env's state space, independent of
any policy) and follows uniformly random actions in a copy of the env with goal termination off and episodes of
at least the trajectory's length, so that no trajectory crosses an episode end (its observations would jump to a
new start); a trajectory that still does raises ``RuntimeError``. Observations keep the env's dtype (``uint8``
images: 12 KiB each at 64x64x3); batches of at most :data:`DIVERSE_BATCH` envs are written into one preallocated
buffer (peak memory: the data plus one batch).

Collection is a pure function of the env's kind and config, the key and the sizes, so a collection is handed
out again for equal arguments (the goal spaces of one run train on the same data: FetchPush's
1,100 image trajectories take about half an hour on a 2-core CPU). The last :data:`KEPT` collections are kept
(a goal-model run collects training and held-out data); :func:`forget` drops them.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from envs.checks import check_positive_int
from envs.rollout import random_policy, rollout

DIVERSE_BATCH = 256
"""Most envs stepped at once while collecting (bounds the scan's output and the renderer's batch)."""


KEPT = 2
"""How many of the latest collections :func:`collect` keeps."""

_kept: collections.OrderedDict = collections.OrderedDict()
"""``arguments -> result`` of the latest collections, oldest first."""


def forget() -> None:
    """Drop the kept collections (frees their memory)."""
    _kept.clear()


def collect(env, key: jax.Array, num: int, length: int, max_envs: int = DIVERSE_BATCH):
    """``(obs [num, length, *obs_shape], ids int32[num, length] | None)``: see the module docstring."""
    check_positive_int("num", num)
    check_positive_int("length", length)
    check_positive_int("max_envs", max_envs)
    key_bits = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    arguments = (type(env), env.config, str(key.dtype), jax.device_get(key_bits).tobytes(), num, length, max_envs)
    if arguments in _kept:
        _kept.move_to_end(arguments)
        return _kept[arguments]
    while len(_kept) >= KEPT:  # dropped before the new data is made
        _kept.popitem(last=False)
    _kept[arguments] = result = _collect(env, key, num, length, max_envs)
    return result


def _collect(env, key: jax.Array, num: int, length: int, max_envs: int):
    rounds = math.ceil(num / max_envs)
    per = math.ceil(num / rounds)
    collector = _collector(type(env), env.config, length, per)
    obs_dtype = jnp.dtype(env.spec.obs_dtype)
    obs = jnp.zeros((rounds * per, length, *env.spec.obs_shape), obs_dtype)
    ids = jnp.zeros((rounds * per, length), jnp.int32)
    write = jax.jit(lambda buf, part, i: jax.lax.dynamic_update_slice_in_dim(buf, part, i * per, 0),
                    donate_argnums=0)  # fmt: skip
    crossed = False
    for i in range(rounds):
        part_obs, part_ids, part_crossed = collector(jax.random.fold_in(key, i))
        obs = write(obs, part_obs.astype(obs_dtype), i)
        ids = write(ids, part_ids, i)
        crossed |= bool(part_crossed)
        del part_obs
    if crossed:
        raise RuntimeError(f"a {env.name} trajectory of {length} steps crossed an episode end; lengthen its episodes")
    if rounds * per != num:
        obs, ids = obs[:num], ids[:num]
    return obs, (ids if env.has_observation_ids else None)


@functools.lru_cache(maxsize=8)
def _collector(env_type, config, length: int, num_envs: int):
    """A jitted ``key -> (obs [E, L, ...], ids int32[E, L], crossed bool[])`` for an env of ``env_type`` and
    ``config`` (cached per env kind, config, length and batch: equal arguments share one compiled collector)."""
    episode_length = max(int(config.episode_length), length)
    data_env = env_type(num_envs, dataclasses.replace(config, terminate_at_goal=False, episode_length=episode_length))

    def ids_of(state, final):  # int32[E]; zeros where the env has none (collect returns None then)
        ids = data_env.observation_ids(state, final=final)
        return jnp.zeros((num_envs,), jnp.int32) if ids is None else ids

    def record(state, action, nxt):
        return nxt.final_obs, ids_of(nxt, True), nxt.terminated | nxt.truncated

    def run(key):
        k_start, k_walk = jax.random.split(key)
        start = data_env.sample_states(k_start, num_envs)
        _, (obs, ids, done) = rollout(data_env, random_policy(data_env), k_walk, length - 1, start, record)
        obs = jnp.concatenate([start.obs[None], obs]).swapaxes(0, 1)  # [E, L, *obs_shape]
        ids = jnp.concatenate([ids_of(start, False)[None], ids]).swapaxes(0, 1)  # int32[E, L]
        return obs, ids, done.any()

    return jax.jit(run)
