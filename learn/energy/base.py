"""What the goal spaces share: gathering pair observations, the BCE on energies, pair-kind metrics."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from learn.energy.pairs import KINDS, Pairs, PairSampler


def gather_pairs(traj_obs: jax.Array, pairs: Pairs):
    """Observations of both sides of each pair: ``x: f32[N, Tx, ...]``, ``y: f32[N, Ty, ...]``."""
    flat = traj_obs.reshape((-1,) + traj_obs.shape[2:])
    return flat[pairs.x_idx], flat[pairs.y_idx]


def default_ids(traj_obs: jax.Array) -> jax.Array:
    """Identities when none are given: every step of every trajectory is its own element."""
    num, length = traj_obs.shape[:2]
    return jnp.arange(num * length, dtype=jnp.int32).reshape(num, length)


def bce_from_log(log_e: jax.Array, log_not_e: jax.Array, label: jax.Array) -> jax.Array:
    """Mean binary cross-entropy given ``log E`` and ``log (1 - E)`` (computed stably by the caller)."""
    return -jnp.mean(label * log_e + (1.0 - label) * log_not_e)


def pair_metrics(energy: jax.Array, pairs: Pairs) -> dict:
    """Accuracy (threshold 0.5) overall, on positives, on negatives and per pair kind."""
    correct = ((energy > 0.5) == (pairs.label > 0.5)).astype(jnp.float32)
    pos = pairs.label > 0.5
    metrics = {
        "acc": correct.mean(),
        "acc_pos": jnp.sum(correct * pos) / jnp.maximum(pos.sum(), 1),
        "acc_neg": jnp.sum(correct * ~pos) / jnp.maximum((~pos).sum(), 1),
        "pos_fraction": pos.mean(),
    }
    for i, name in enumerate(KINDS):
        sel = pairs.kind == i
        metrics[f"acc_{name}"] = jnp.sum(correct * sel) / jnp.maximum(sel.sum(), 1)
    return metrics


def draw_pairs(sampler: PairSampler, key, traj_obs, traj_ids, n: int):
    """Pairs plus their observations; ``traj_ids=None`` means every step is distinct."""
    ids = default_ids(traj_obs) if traj_ids is None else traj_ids
    pairs = sampler(key, ids, n)
    x, y = gather_pairs(traj_obs, pairs)
    return pairs, x, y
