"""Diagnostics that show whether a goal space learned the subset relation, before any reward is encoded.

- held-out pair accuracy, per pair kind (deterministic encodings of pairs from held-out trajectories);
- distinct codes over single observations (collapse shows as few distinct codes);
- the oracle "bag" AUC: a bag of cells from inside a room, encoded as one sequence, scoring every cell;
- membership: a held-out segment's goal scoring every cell, against which cells the segment visited.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from eval.metrics import roc_auc
from learn.energy.base import gather_pairs, pair_metrics


@dataclasses.dataclass(frozen=True)
class CellWorld:
    """Every free cell of a discrete map: what a single observation there is, and where it is."""

    obs: np.ndarray  # f32[C, *obs_shape]
    pos: np.ndarray  # f32[C, 2]
    cell: np.ndarray  # int32[C]: the env's cell index
    room: np.ndarray  # int32[C]: room index, -1 outside rooms

    @classmethod
    def from_gridworld(cls, env) -> CellWorld:
        pos = env.free_positions
        cell = np.asarray(env.cell_index(jnp.asarray(pos)))
        return cls(
            obs=np.asarray(env.observe(jnp.asarray(pos))),
            pos=pos,
            cell=cell,
            room=env.layout.room_ids.reshape(-1)[cell],
        )


def single_goals(space, params, obs: jax.Array) -> jax.Array:
    """Goals ``f32[N, G]`` of single observations ``obs: f32[N, ...]`` (length-1 sequences)."""
    return space.encode(params, obs[:, None], jnp.ones((obs.shape[0], 1), bool))


def heldout_pair_metrics(space, params, sampler, key, traj_obs, traj_ids, n: int = 2048) -> dict:
    """Accuracy per pair kind of the deterministic goals on pairs from ``traj_obs`` (not seen in training)."""
    pairs = sampler(key, traj_ids, n)
    x, y = gather_pairs(traj_obs, pairs)
    gx = space.encode(params, x, pairs.x_mask)
    gy = space.encode(params, y, pairs.y_mask)
    return {k: float(v) for k, v in pair_metrics(space.energy(params, gx, gy), pairs).items()}


def distinct_codes(goals: np.ndarray, decimals: int = 3) -> int:
    """How many different goals there are among ``goals: f32[N, G]`` (rounded)."""
    return len(np.unique(np.round(np.asarray(goals), decimals), axis=0))


def bag_auc(space, params, world: CellWorld, key, bag_size: int = 32) -> dict:
    """Per room: AUC of ``E(g_cell, g_bag)`` over all cells as a classifier of the room, ``g_bag`` being the goal
    of ``bag_size`` random cells of the room (in random order) encoded as one sequence."""
    goals = single_goals(space, params, jnp.asarray(world.obs))
    result = {}
    rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1)))
    for room in sorted(set(world.room.tolist()) - {-1}):
        inside = np.flatnonzero(world.room == room)
        pick = rng.choice(inside, size=min(bag_size, len(inside)), replace=False)
        bag = jnp.asarray(world.obs[pick])[None]
        g_bag = space.encode(params, bag, jnp.ones((1, len(pick)), bool))
        scores = np.asarray(space.energy(params, goals, g_bag))
        result[f"room_{room}"] = roc_auc(scores, world.room == room)
    result["mean"] = float(np.mean(list(result.values())))
    return result


def membership_auc(space, params, world: CellWorld, traj_obs, traj_ids, key, num: int = 64, length: int = 32):
    """Mean AUC of ``E(g_cell, g_segment)`` over cells as a classifier of "the segment visited this cell", over
    ``num`` held-out segments of ``length`` steps."""
    goals = single_goals(space, params, jnp.asarray(world.obs))
    k1, k2 = jax.random.split(key)
    traj = np.asarray(jax.random.randint(k1, (num,), 0, traj_obs.shape[0]))
    start = np.asarray(jax.random.randint(k2, (num,), 0, traj_obs.shape[1] - length + 1))
    segs = np.stack([np.asarray(traj_obs[t, s : s + length]) for t, s in zip(traj, start)])
    g_seg = space.encode(params, jnp.asarray(segs), jnp.ones((num, length), bool))
    aucs = []
    ids = np.asarray(traj_ids)
    for i, (t, s) in enumerate(zip(traj, start)):
        visited = np.isin(world.cell, ids[t, s : s + length])
        if visited.all():
            continue
        aucs.append(roc_auc(np.asarray(space.energy(params, goals, g_seg[i : i + 1])), visited))
    return float(np.mean(aucs))


def run_diagnostics(space, params, sampler, world: CellWorld, traj_obs, traj_ids, key) -> dict:
    """All diagnostics as a JSON-able dict."""
    k1, k2, k3 = jax.random.split(key, 3)
    goals = single_goals(space, params, jnp.asarray(world.obs))
    return {
        "heldout_pairs": heldout_pair_metrics(space, params, sampler, k1, traj_obs, traj_ids),
        "distinct_single_codes": distinct_codes(goals),
        "num_cells": int(len(world.cell)),
        "distinct_observations": distinct_codes(world.obs, 5),
        "bag_auc": bag_auc(space, params, world, k2),
        "membership_auc": membership_auc(space, params, world, traj_obs, traj_ids, k3),
    }
