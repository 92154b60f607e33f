"""Diagnostics that show whether a goal space learned the subset relation, before any reward is encoded.

For any env (they need only held-out trajectories with observation ids):

- held-out pair accuracy, per pair kind (deterministic encodings of pairs from held-out trajectories);
- distinct codes over single observations against distinct observation ids (collapse shows as few codes).

Where the env has a :class:`CellWorld` (one probe observation per id, with its room: GridWorld's cells, the
maze's sub-cell x heading-bin poses), also:

- the oracle "bag" AUC: a bag of probes from inside a room, encoded as one sequence, scoring every probe;
- membership: a held-out segment's goal scoring every probe, against which ids the segment visited.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from eval.metrics import roc_auc
from learn.energy.base import gather_pairs, pair_metrics
from learn.energy.paper import PaperGoalSpace, PaperNet, mode

EMBED_CHUNK = 1024
"""Observations encoded per call when embedding many at once (bounds memory for images)."""
PAIR_CHUNK = 64
"""Pairs encoded per call where a space has no per-observation fast path (their observations are gathered)."""


@dataclasses.dataclass(frozen=True)
class CellWorld:
    """One probe observation per observation id of an env: what it is, where it is, which room it is in."""

    obs: np.ndarray  # [C, *obs_shape] (the env's dtype: f32 LiDAR, u8 images)
    pos: np.ndarray  # f32[C, 2]
    cell: np.ndarray  # int32[C]: the env's observation id (GridWorld: its cell index), distinct
    room: np.ndarray  # int32[C]: room index, -1 outside rooms

    @classmethod
    def from_gridworld(cls, env) -> CellWorld:
        """Every free cell of a GridWorld (its centre)."""
        pos = env.free_positions
        cell = np.asarray(env.cell_index(jnp.asarray(pos)))
        return cls(
            obs=np.asarray(env.observe(jnp.asarray(pos))),
            pos=pos,
            cell=cell,
            room=env.layout.room_ids.reshape(-1)[cell],
        )

    @classmethod
    def from_maze(cls, env) -> CellWorld:
        """Every observation id of the maze's free region, seen from its representative pose
        (``Maze.id_poses``: a sub-cell centre facing a heading bin's centre)."""
        pos, heading, ids = env.id_poses()
        obs = np.concatenate([np.asarray(env.render(jnp.asarray(pos[i : i + EMBED_CHUNK]),
                                                    jnp.asarray(heading[i : i + EMBED_CHUNK])))
                              for i in range(0, len(pos), EMBED_CHUNK)])  # fmt: skip
        cell = np.asarray(env.cell_index(jnp.asarray(pos)))
        return cls(obs=obs, pos=pos, cell=ids, room=env.layout.room_ids.reshape(-1)[cell])

    @classmethod
    def from_env(cls, env) -> CellWorld | None:
        """The env's probe world: GridWorld and the maze have one; ``None`` for other envs."""
        if hasattr(env, "free_positions") and hasattr(env, "observe"):
            return cls.from_gridworld(env)
        if hasattr(env, "id_poses"):
            return cls.from_maze(env)
        return None


@functools.lru_cache(maxsize=64)
def _jitted(space, method: str):
    """``jax.jit`` of ``space.<method>``, compiled once per space and input shape (diagnostics call the same few
    functions many times: one pass over the test's tiny maze run took 47 s eagerly, 30 s jitted, 12 s of which
    compile the pair sampler, on the shared 2-core CPU)."""
    if method == "single":
        return jax.jit(lambda params, obs: space.encode(params, obs[:, None], jnp.ones((obs.shape[0], 1), bool)))
    if method == "paper_features":
        return jax.jit(lambda params, obs: space.net.apply(params, obs, method=PaperNet.features))
    if method == "paper_goals":

        def goals(params, feats, mask):
            logits = space.net.apply(params, feats, mask, method=PaperNet.logits)
            return mode(logits).reshape(feats.shape[0], -1)

        return jax.jit(goals)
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
    """Goals ``f32[N, G]`` of single observations ``obs: [N, ...]`` (length-1 sequences), in chunks."""
    return _chunked(_jitted(space, "single"), params, obs)


def encode_pairs(space, params, traj_obs: jax.Array, pairs) -> tuple[jax.Array, jax.Array]:
    """Deterministic goals ``(g_x, g_y)``, ``f32[N, G]`` each, of the pairs ``pairs`` over trajectories
    ``traj_obs: [B, L, ...]``, without materialising the pairs' observations where the space allows: the lattice
    embeds each observation once and min-pools, the paper's space encodes each observation once and runs its GRU
    on the gathered features; other spaces gather the observations of ``PAIR_CHUNK`` pairs at a time."""
    flat = jnp.asarray(traj_obs).reshape((-1,) + traj_obs.shape[2:])  # [B*L, ...]
    if hasattr(space, "embed") and hasattr(space, "pool"):
        emb = _chunked(_jitted(space, "embed"), params, flat)  # f32[B*L, D]
        return space.pool(emb[pairs.x_idx], pairs.x_mask), space.pool(emb[pairs.y_idx], pairs.y_mask)
    if isinstance(space, PaperGoalSpace):
        feats = _chunked(_jitted(space, "paper_features"), params, flat)  # f32[B*L, F]
        goals = _jitted(space, "paper_goals")
        return goals(params, feats[pairs.x_idx], pairs.x_mask), goals(params, feats[pairs.y_idx], pairs.y_mask)
    encode = _jitted(space, "encode")
    gx, gy = [], []
    for i in range(0, pairs.label.shape[0], PAIR_CHUNK):
        part = jax.tree.map(lambda a, i=i: a[i : i + PAIR_CHUNK], pairs)
        x, y = gather_pairs(traj_obs, part)
        gx.append(encode(params, x, part.x_mask))
        gy.append(encode(params, y, part.y_mask))
    return jnp.concatenate(gx), jnp.concatenate(gy)


def heldout_pair_metrics(space, params, sampler, key, traj_obs, traj_ids, n: int = 2048) -> dict:
    """Accuracy per pair kind of the deterministic goals on pairs from ``traj_obs`` (not seen in training)."""
    pairs = _jitted(sampler, "sampler")(key, jnp.asarray(traj_ids), n)
    gx, gy = encode_pairs(space, params, traj_obs, pairs)
    return {k: float(v) for k, v in pair_metrics(_jitted(space, "energy")(params, gx, gy), pairs).items()}


def distinct_codes(goals: np.ndarray, decimals: int = 3) -> int:
    """How many different goals there are among ``goals: f32[N, G]`` (rounded)."""
    return len(np.unique(np.round(np.asarray(goals), decimals), axis=0))


def first_of_each_id(traj_obs, traj_ids) -> tuple[np.ndarray, np.ndarray]:
    """One observation per distinct id of trajectories (its first occurrence): ``obs: [K, ...]``, ``ids: int32[K]``."""
    ids = np.asarray(traj_ids).reshape(-1)
    unique, first = np.unique(ids, return_index=True)
    flat = np.asarray(traj_obs).reshape((-1,) + np.shape(traj_obs)[2:])
    return flat[first], unique


def bag_auc(space, params, world: CellWorld, key, bag_size: int = 32, goals=None) -> dict:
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
        g_bag = _jitted(space, "encode")(params, bag, jnp.ones((1, len(pick)), bool))
        scores = np.asarray(_jitted(space, "energy")(params, goals, g_bag))
        result[f"room_{room}"] = roc_auc(scores, world.room == room)
    result["mean"] = float(np.mean(list(result.values()))) if result else float("nan")
    return result


def membership_auc(space, params, world: CellWorld, traj_obs, traj_ids, key, num: int = 64, length: int = 32,
                   goals=None) -> float:  # fmt: skip
    """Mean AUC of ``E(g_probe, g_segment)`` over probes as a classifier of "the segment visited this id", over
    ``num`` held-out segments of ``length`` steps (segments that visited every probe, or none, are skipped)."""
    goals = single_goals(space, params, world.obs) if goals is None else goals
    length = min(length, traj_obs.shape[1])
    k1, k2 = jax.random.split(key)
    traj = np.asarray(jax.random.randint(k1, (num,), 0, traj_obs.shape[0]))
    start = np.asarray(jax.random.randint(k2, (num,), 0, traj_obs.shape[1] - length + 1))
    segs = np.stack([np.asarray(traj_obs[t, s : s + length]) for t, s in zip(traj, start)])
    g_seg = _jitted(space, "encode")(params, jnp.asarray(segs), jnp.ones((num, length), bool))  # f32[num, G]
    energy = _jitted(space, "energy")
    aucs = []
    ids = np.asarray(traj_ids)
    for i, (t, s) in enumerate(zip(traj, start)):
        visited = np.isin(world.cell, ids[t, s : s + length])
        if visited.all() or not visited.any():
            continue
        aucs.append(roc_auc(np.asarray(energy(params, goals, g_seg[i : i + 1])), visited))
    return float(np.mean(aucs)) if aucs else float("nan")


def run_diagnostics(space, params, sampler, world: CellWorld | None, traj_obs, traj_ids, key) -> dict:
    """All diagnostics as a JSON-able dict. Without a ``world``: held-out pairs, and distinct codes of one
    held-out observation per distinct id (``num_ids``); with one, its probes replace those and the bag and
    membership AUCs are added."""
    k1, k2, k3 = jax.random.split(key, 3)
    result = {"heldout_pairs": heldout_pair_metrics(space, params, sampler, k1, traj_obs, traj_ids)}
    probes = world.obs if world is not None else first_of_each_id(traj_obs, traj_ids)[0]
    goals = single_goals(space, params, probes)
    result.update(
        distinct_single_codes=distinct_codes(goals),
        num_ids=int(len(probes)),
        distinct_observations=distinct_codes(np.asarray(probes).reshape(len(probes), -1), 5),
    )
    if world is not None:
        result["bag_auc"] = bag_auc(space, params, world, k2, goals=goals)
        result["membership_auc"] = membership_auc(space, params, world, traj_obs, traj_ids, k3, goals=goals)
    return result
