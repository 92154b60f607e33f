"""Diagnostics that show whether a goal space learned the subset relation, before any reward is encoded.

For any env (they need only held-out trajectories with the training labelling's ids):

- held-out pair accuracy, per pair kind (deterministic encodings of pairs from held-out trajectories), and the
  same accuracy with every ``x`` goal shuffled among the pairs of its kind and length (``shuffled_acc``): an energy
  that decides from the pair's structure rather than from ``x``'s content scores the same either way, so
  ``content_margin = acc - shuffled_acc`` says how much of the accuracy the content of ``x`` earns;
- the spaces with categorical codes (``code_probs``): confident codes (an observation's code counted from the
  categoricals whose top probability exceeds 0.5, so uniform ties do not count), the mean entropy and top
  probability of the categoricals;
- distinct codes over single observations against distinct ids (collapse shows as few codes).

Where the env has a probe world (``Env.probe_world``: one probe observation per state id, with its room:
GridWorld's cells, the maze's sub-cell x heading-bin poses), also, from simulator state (evaluation only):

- the oracle "bag" AUC: a bag of probes from inside a room, encoded as one sequence, scoring every probe;
- membership: a held-out segment's goal scoring every probe, against which state ids the segment visited.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import ProbeWorld
from learn.goals.base import pair_metrics
from learn.goals.pairs import KINDS
from learn.metrics import roc_auc

EMBED_CHUNK = 1024
"""Observations encoded per call when embedding many at once (bounds memory for images)."""
POOL_FLOATS = 2**25
"""Most feature floats gathered at once when pooling pairs (128 MiB)."""


@functools.lru_cache(maxsize=64)
def jitted_method(space, method: str):
    """``jax.jit`` of ``space.<method>`` (or of a pair sampler's call), compiled once per space and input shape
    (diagnostics call the same few functions many times: one pass over the test's tiny maze run took 47 s
    eagerly, 30 s jitted, 12 s of which compile the pair sampler, on the shared 2-core CPU)."""
    if method == "sampler":
        return jax.jit(space, static_argnums=2)  # here ``space`` is a PairSampler
    return jax.jit(getattr(space, method))


def _chunked(fn, params, flat, chunk: int = EMBED_CHUNK) -> jax.Array:
    """``fn(params, flat[i : i + chunk])`` over the leading axis of ``flat``, concatenated; inputs longer than
    ``chunk`` are padded (by repeating the first row) to whole chunks so that ``fn`` compiles once."""
    flat = jnp.asarray(flat)
    n = flat.shape[0]
    if n <= chunk:
        return fn(params, flat)
    pad = -n % chunk
    if pad:
        flat = jnp.concatenate([flat, jnp.broadcast_to(flat[:1], (pad,) + flat.shape[1:])])
    return jnp.concatenate([fn(params, flat[i : i + chunk]) for i in range(0, flat.shape[0], chunk)])[:n]


def single_goals(space, params, obs: jax.Array) -> jax.Array:
    """Goals ``f32[N, G]`` of single observations ``obs: [N, ...]``, in chunks."""
    return _chunked(jitted_method(space, "encode_single"), params, obs)


def features(space, params, obs: jax.Array) -> jax.Array:
    """Per-observation features ``f32[N, F]`` of ``obs: [N, ...]``, in chunks."""
    return _chunked(jitted_method(space, "features"), params, obs)


def encode_pairs(space, params, traj_obs: jax.Array, pairs) -> tuple[jax.Array, jax.Array]:
    """Deterministic goals ``(g_x, g_y)``, ``f32[N, G]`` each, of the pairs ``pairs`` over trajectories
    ``traj_obs: [B, L, ...]``: each observation's features once, then the space's pooling over the gathered
    features of a chunk of pairs at a time."""
    flat = jnp.asarray(traj_obs).reshape((-1,) + traj_obs.shape[2:])  # [B*L, ...]
    feats = features(space, params, flat)  # f32[B*L, F]
    pool = jitted_method(space, "pool")
    n, width = pairs.label.shape[0], max(pairs.x_idx.shape[1], pairs.y_idx.shape[1])
    chunk = max(1, min(n, POOL_FLOATS // (width * feats.shape[-1])))
    gx, gy = [], []
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        gx.append(pool(params, feats[pairs.x_idx[sl]], pairs.x_mask[sl]))
        gy.append(pool(params, feats[pairs.y_idx[sl]], pairs.y_mask[sl]))
    return jnp.concatenate(gx), jnp.concatenate(gy)


def shuffle_within_groups(key, groups: np.ndarray) -> np.ndarray:
    """``int[N]``: a permutation of ``range(N)`` that moves every row to another row of its group (``groups:
    int[N]``; a group of one row keeps it): a random cycle through each group's rows."""
    rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1)))
    perm = np.arange(len(groups))
    for g in np.unique(groups):
        rows = rng.permutation(np.flatnonzero(groups == g))
        perm[rows] = np.roll(rows, 1)
    return perm


def heldout_pair_metrics(space, params, key, traj_obs, traj_ids, n: int = 2048) -> dict:
    """Accuracy per pair kind of the deterministic goals on pairs from ``traj_obs`` (not seen in training), drawn
    by the space's own sampler and labelled by ``traj_ids``; ``shuffled_acc`` (and per kind ``shuffled_acc_<kind>``)
    the accuracy against the same labels with each ``x`` goal moved to another pair of its kind and ``x`` length,
    and ``content_margin`` the difference."""
    k_pairs, k_shuffle = jax.random.split(key)
    pairs = jitted_method(space.sampler, "sampler")(k_pairs, jnp.asarray(traj_ids), n)
    gx, gy = encode_pairs(space, params, traj_obs, pairs)
    energy = jitted_method(space, "energy")
    result = {k: float(v) for k, v in pair_metrics(energy(params, gx, gy), pairs).items()}
    groups = np.asarray(pairs.kind) * (pairs.x_mask.shape[1] + 1) + np.asarray(pairs.x_mask.sum(axis=1))
    perm = shuffle_within_groups(k_shuffle, groups)
    shuffled = pair_metrics(energy(params, gx[perm], gy), pairs)
    result.update({f"shuffled_{k}": float(v) for k, v in shuffled.items() if k == "acc" or k[4:] in KINDS})
    result["content_margin"] = result["acc"] - result["shuffled_acc"]
    return result


def code_statistics(space, params, obs: jax.Array) -> dict:
    """For a space with categorical codes (``space.code_probs``): over single observations ``obs: [N, ...]``, the
    number of distinct confident codes (per observation, each categorical's argmax where its top probability
    exceeds 0.5, else marked undecided; an observation with no confident categorical is not counted; two codes that
    differ only in which categoricals are decided count apart, so this can exceed the distinct argmax codes, while
    uniform ties count as none), and the categoricals' mean entropy (nats) and mean top probability. ``{}`` for
    other spaces."""
    if not hasattr(space, "code_probs"):
        return {}
    probs = np.asarray(_chunked(jitted_method(space, "code_probs"), params, obs))  # f32[N, C, K]
    top = probs.max(axis=-1)  # f32[N, C]
    code = np.where(top > 0.5, probs.argmax(axis=-1), -1)  # int[N, C]
    decided = code[(code >= 0).any(axis=1)]
    entropy = -np.sum(probs * np.log(np.maximum(probs, 1e-12)), axis=-1)
    return {"confident_codes": int(len(np.unique(decided, axis=0))), "code_entropy": float(entropy.mean()),
            "code_max_prob": float(top.mean())}  # fmt: skip


def distinct_codes(goals: np.ndarray, decimals: int = 3) -> int:
    """How many different goals there are among ``goals: f32[N, G]`` (rounded)."""
    return len(np.unique(np.round(np.asarray(goals), decimals), axis=0))


def first_of_each_id(traj_obs, traj_ids) -> tuple[np.ndarray, np.ndarray]:
    """One observation per distinct id of trajectories (its first occurrence): ``obs: [K, ...]``, ``ids: int32[K]``."""
    ids = np.asarray(traj_ids).reshape(-1)
    unique, first = np.unique(ids, return_index=True)
    flat = np.asarray(traj_obs).reshape((-1,) + np.shape(traj_obs)[2:])
    return flat[first], unique


def bag_auc(space, params, world: ProbeWorld, key, bag_size: int = 32, goals=None) -> dict:
    """Per room: AUC of ``E(g_probe, g_bag)`` over all probes as a classifier of the room, ``g_bag`` being the
    goal of ``bag_size`` random probes of the room (in random order) encoded as one sequence. ``goals``: the
    probes' single goals, if already computed."""
    goals = single_goals(space, params, world.obs) if goals is None else goals
    result = {}
    rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1)))
    for room in sorted(set(world.room.tolist()) - {-1}):
        inside = np.flatnonzero(world.room == room)
        if len(inside) == len(world.room):
            continue  # one room and no corridor: nothing to tell apart
        pick = rng.choice(inside, size=min(bag_size, len(inside)), replace=False)
        bag = jnp.asarray(world.obs[pick])[None]
        g_bag = jitted_method(space, "encode")(params, bag, jnp.ones((1, len(pick)), bool))
        scores = np.asarray(jitted_method(space, "rank_score")(params, goals, g_bag[0]))  # f32[P]: orders as E
        result[f"room_{room}"] = roc_auc(scores, world.room == room)
    result["mean"] = float(np.mean(list(result.values()))) if result else None
    return result


def membership_auc(space, params, world: ProbeWorld, traj_obs, state_ids, key, num: int = 64, length: int = 32,
                   goals=None) -> float | None:  # fmt: skip
    """Mean AUC of ``E(g_probe, g_segment)`` over probes as a classifier of "the segment visited this state id",
    over ``num`` held-out segments of ``length`` steps (``state_ids``: the env's ids of ``traj_obs``; segments that
    visited every probe, or none, are skipped). ``None`` when no segment could be scored."""
    goals = single_goals(space, params, world.obs) if goals is None else goals
    length = min(length, traj_obs.shape[1])
    k1, k2 = jax.random.split(key)
    traj = np.asarray(jax.random.randint(k1, (num,), 0, traj_obs.shape[0]))
    start = np.asarray(jax.random.randint(k2, (num,), 0, traj_obs.shape[1] - length + 1))
    segs = np.stack([np.asarray(traj_obs[t, s : s + length]) for t, s in zip(traj, start)])
    g_seg = jitted_method(space, "encode")(params, jnp.asarray(segs), jnp.ones((num, length), bool))  # f32[num, G]
    rank = jitted_method(space, "rank_score")  # orders as E without float32 ties
    aucs = []
    ids = np.asarray(state_ids)
    for i, (t, s) in enumerate(zip(traj, start)):
        visited = np.isin(world.state_id, ids[t, s : s + length])
        if visited.all() or not visited.any():
            continue
        aucs.append(roc_auc(np.asarray(rank(params, goals, g_seg[i])), visited))
    return float(np.mean(aucs)) if aucs else None


def run_diagnostics(space, params, world: ProbeWorld | None, traj_obs, traj_ids, state_ids, key) -> dict:
    """All diagnostics as a JSON-able dict (``None`` where a value is undefined). ``traj_ids``: the held-out
    trajectories' ids under the training labelling; ``state_ids``: the env's ids (``None`` where it has none).
    Without a ``world``: held-out pairs, and distinct codes of one held-out observation per distinct id
    (``num_ids``); with one, its probes replace those and the bag and membership AUCs are added."""
    k1, k2, k3 = jax.random.split(key, 3)
    result = {"heldout_pairs": heldout_pair_metrics(space, params, k1, traj_obs, traj_ids)}
    probes = world.obs if world is not None else first_of_each_id(traj_obs, traj_ids)[0]
    goals = single_goals(space, params, probes)
    result.update(
        distinct_single_codes=distinct_codes(goals),
        num_ids=int(len(probes)),
        distinct_observations=distinct_codes(np.asarray(probes).reshape(len(probes), -1), 5),
        **code_statistics(space, params, probes),
    )
    if world is not None:
        result["bag_auc"] = bag_auc(space, params, world, k2, goals=goals)
        if state_ids is not None:
            result["membership_auc"] = membership_auc(space, params, world, traj_obs, state_ids, k3, goals=goals)
    return result
