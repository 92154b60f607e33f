"""An on-device replay buffer of whole trajectories, with hindsight relabeling that never crosses episode ends.

Storage is time-major per env: row ``t`` of column ``e`` holds env ``e``'s transition at (ring) time ``t``:
the observation ``s_t``, the action ``a_t``, the observation the action reached ``s_{t+1}`` (the env's
``final_obs``, so the last observation of every episode is kept despite auto-reset) and the id of its episode,
a per-env counter that grows by one at each episode end (``-1``: never written). Each env's column is thus a
stream of its episodes one after another; an episode is a contiguous run of rows with one id. The ring
holds at least two episodes per env (checked in the config), so an id seen ahead of a row within one episode
length is that row's own episode, and later in time.

flashbax's trajectory buffer was weighed: it samples fixed-length windows without episode ids, so relabeling
within an episode would need the same id bookkeeping on top; this file is that bookkeeping plus a ring.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    """Ring of ``C`` time steps for each of ``E`` envs."""

    obs: jax.Array  # f32[C, E, *obs]: s_t
    action: jax.Array  # int32[C, E] or f32[C, E, A]: a_t
    next_obs: jax.Array  # f32[C, E, *obs]: s_{t+1}, the observation a_t reached
    next_ids: jax.Array  # int32[C, E]: identity of s_{t+1} under the run's labelling (-1 where not stored)
    next_feat: jax.Array  # f32[C, E, F]: a fixed goal space's features of s_{t+1} (F = 0 where not cached)
    obs_feat: jax.Array  # f32[C, E, F']: its features of s_t (F' = 0 where the agent does not take them)
    episode: jax.Array  # int32[C, E]: per-env episode id, -1 where never written
    ptr: jax.Array  # int32[]: next row to write
    count: jax.Array  # int32[]: rows written so far, saturating at C

    @property
    def capacity(self) -> int:
        """``C``, the ring length."""
        return self.obs.shape[0]

    @property
    def num_envs(self) -> int:
        """``E``, the number of env columns."""
        return self.obs.shape[1]


def init_buffer(capacity: int, num_envs: int, obs_shape, obs_dtype, action_shape, action_dtype,
                feat_dim: int = 0, obs_feat_dim: int = 0) -> Buffer:  # fmt: skip
    """An empty buffer (all ids ``-1``); ``feat_dim > 0`` keeps each reached observation's goal-space features,
    ``obs_feat_dim > 0`` each observation's (``s_t``: for agents that see their own observation's latent)."""
    return Buffer(
        obs=jnp.zeros((capacity, num_envs) + tuple(obs_shape), obs_dtype),
        action=jnp.zeros((capacity, num_envs) + tuple(action_shape), action_dtype),
        next_obs=jnp.zeros((capacity, num_envs) + tuple(obs_shape), obs_dtype),
        next_ids=jnp.full((capacity, num_envs), -1, jnp.int32),
        next_feat=jnp.zeros((capacity, num_envs, feat_dim), jnp.float32),
        obs_feat=jnp.zeros((capacity, num_envs, obs_feat_dim), jnp.float32),
        episode=jnp.full((capacity, num_envs), -1, jnp.int32),
        ptr=jnp.zeros((), jnp.int32),
        count=jnp.zeros((), jnp.int32),
    )


def insert(buffer: Buffer, obs, action, next_obs, episode, next_ids=None, next_feat=None, obs_feat=None) -> Buffer:
    """Write ``T`` time steps for all envs (leading axes ``[T, E]``) at the write pointer (``next_ids``: the
    identities of ``next_obs`` under the run's labelling; ``next_feat``: their goal-space features, where cached;
    ``obs_feat``: those of ``obs``, where kept).

    ``C`` must be a multiple of ``T`` (checked in the config), so a chunk never wraps.
    """
    t = obs.shape[0]
    ptr = buffer.ptr

    def put(store, new):
        return jax.lax.dynamic_update_slice_in_dim(store, new.astype(store.dtype), ptr, axis=0)

    return buffer.replace(
        obs=put(buffer.obs, obs),
        action=put(buffer.action, action),
        next_obs=put(buffer.next_obs, next_obs),
        next_ids=buffer.next_ids if next_ids is None else put(buffer.next_ids, next_ids),
        next_feat=buffer.next_feat if next_feat is None else put(buffer.next_feat, next_feat),
        obs_feat=buffer.obs_feat if obs_feat is None else put(buffer.obs_feat, obs_feat),
        episode=put(buffer.episode, episode),
        ptr=(ptr + t) % buffer.capacity,
        count=jnp.minimum(buffer.count + t, buffer.capacity),
    )


def sample_rows(buffer: Buffer, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """``n`` written (row, env) pairs, uniform over stored transitions: ``int32[n]`` each."""
    k_row, k_env = jax.random.split(key)
    row = jax.random.randint(k_row, (n,), 0, jnp.maximum(buffer.count, 1))
    env = jax.random.randint(k_env, (n,), 0, buffer.num_envs)
    return row, env


def same_episode(buffer: Buffer, row: jax.Array, env: jax.Array, width: int) -> jax.Array:
    """``bool[n, width]``: whether rows ``row + k`` (ring) of ``env`` belong to the episode of ``row``.

    ``k = 0`` is always true; the true entries are a prefix (episodes are contiguous).
    """
    rows = (row[:, None] + jnp.arange(width)[None, :]) % buffer.capacity  # int32[n, W]
    ids = buffer.episode[rows, env[:, None]]  # int32[n, W]
    same = ids == ids[:, :1]
    return jnp.cumprod(same, axis=1).astype(bool)  # prefix only (guards against an id seen again later)


def sample_offsets(key: jax.Array, same: jax.Array, discount: float) -> jax.Array:
    """Future offsets ``int32[n]``: ``k`` with probability ``~ discount^k`` where ``same[:, k]``."""
    width = same.shape[1]
    logits = jnp.arange(width, dtype=jnp.float32) * jnp.log(discount)  # f32[W]
    logits = jnp.where(same, logits[None, :], -jnp.inf)  # f32[n, W]
    return jax.random.categorical(key, logits, axis=1).astype(jnp.int32)


@struct.dataclass
class Batch:
    """A relabeled training batch. Goals are padded sequences; single-observation goals have length 1."""

    obs: jax.Array  # f32[B, *obs]: s_t
    action: jax.Array  # int32[B] or f32[B, A]
    goal_obs: jax.Array  # f32[B, S, *obs]: s_{t+1+k}, ... (S = 1 without sequences); [B, S, 0] with ``features``
    goal_feat: jax.Array  # f32[B, S, F]: their cached goal-space features ([B, S, 0] without ``features``)
    goal_mask: jax.Array  # bool[B, S]: valid goal steps (a prefix, at least one)
    obs_feat: jax.Array  # f32[B, F']: the stored goal-space features of s_t (F' = 0 where not kept)
    row: jax.Array  # int32[B]: ring row of s_t (for tests)
    env: jax.Array  # int32[B]
    offset: jax.Array  # int32[B]: k, the goal's first step is next_obs[row + k]
    seq_len: jax.Array  # int32[B]: valid goal steps


def sample_batch(
    buffer: Buffer,
    key: jax.Array,
    batch_size: int,
    horizon: int,
    discount: float,
    max_seq_len: int = 1,
    seq_fraction: float = 0.0,
    features: bool = False,
) -> Batch:
    """Transitions with hindsight goals from the future of their own episode.

    The goal starts at ``next_obs[row + k]`` (``s_{t+1+k}``), ``k >= 0`` geometric with ``discount`` and
    truncated to the episode (``horizon``: the longest an episode can be). With ``max_seq_len > 1`` a fraction
    ``seq_fraction`` of the rows get a goal sequence of length uniform in ``1..max_seq_len``, cut at the
    episode's end; the other rows a single observation. ``features``: the goals come as their cached goal-space
    features (``goal_feat``) instead of as observations.
    """
    k_rows, k_off, k_len, k_frac = jax.random.split(key, 4)
    row, env = sample_rows(buffer, k_rows, batch_size)
    same = same_episode(buffer, row, env, horizon + max_seq_len)  # bool[B, H + S]
    offset = sample_offsets(k_off, same[:, :horizon], discount)  # int32[B]
    seq_len = jnp.ones((batch_size,), jnp.int32)
    if max_seq_len > 1:
        drawn = jax.random.randint(k_len, (batch_size,), 1, max_seq_len + 1)
        use_seq = jax.random.uniform(k_frac, (batch_size,)) < seq_fraction
        seq_len = jnp.where(use_seq, drawn, 1)
    steps = jnp.arange(max_seq_len)[None, :]  # int32[1, S]
    idx = offset[:, None] + steps  # int32[B, S]
    in_episode = jnp.take_along_axis(same, idx, axis=1)  # bool[B, S]
    mask = in_episode & (steps < seq_len[:, None])  # bool[B, S]
    rows = (row[:, None] + idx) % buffer.capacity  # int32[B, S]
    goal_src = buffer.next_feat if features else buffer.next_obs
    goals = goal_src[rows, env[:, None]]  # f32[B, S, F] or [B, S, *obs]
    goals = jnp.where(mask.reshape(mask.shape + (1,) * (goals.ndim - 2)), goals, jnp.zeros_like(goals))
    empty = jnp.zeros(mask.shape + (0,), jnp.float32)
    return Batch(
        obs=buffer.obs[row, env],
        action=buffer.action[row, env],
        goal_obs=empty if features else goals,
        goal_feat=goals if features else empty,
        goal_mask=mask,
        obs_feat=buffer.obs_feat[row, env],
        row=row,
        env=env,
        offset=offset,
        seq_len=mask.sum(axis=1).astype(jnp.int32),
    )


def sample_trajectories(buffer: Buffer, key: jax.Array, n: int, length: int) -> tuple[jax.Array, jax.Array]:
    """``f32[n, length, *obs]`` windows of reached observations ``s_{t+1}, s_{t+2}, ...`` within one episode, and
    their identities ``int32[n, length]`` (``-1`` where the env has none).

    A window that would run past its episode's end repeats the episode's last observation instead (as if the
    agent stayed), so no window ever mixes two episodes.
    """
    row, env = sample_rows(buffer, key, n)
    same = same_episode(buffer, row, env, length)  # bool[n, L]
    last = same.sum(axis=1) - 1  # int32[n]
    idx = jnp.minimum(jnp.arange(length)[None, :], last[:, None])  # int32[n, L]
    rows = (row[:, None] + idx) % buffer.capacity
    return buffer.next_obs[rows, env[:, None]], buffer.next_ids[rows, env[:, None]]
