"""Subset pairs for learning the energy: ``(x, y, label)`` with ``label = 1`` exactly when ``x ⊆ y``.

Pairs are built from a batch of trajectories ``ids: int32[B, L]`` (an identity per observation: the cell in
GridWorld, or a unique number per step where observations never repeat). ``x`` and ``y`` are each a list of
*pieces* (contiguous segments of one trajectory) concatenated into a fixed buffer; the label is computed by
exact containment of ``x``'s identities in ``y``'s (set containment), never assumed from how the pair was made
(random walks revisit cells, so a "non-overlapping" pair can still be a true subset).

Kinds of pair (paper Figure 2, plus the two the prototypes found necessary):

================  ==========================================================================================
``subsegment``    ``x`` a sub-segment of the segment ``y`` (positive; includes ``x = y``)
``composite``     ``y`` = ``x`` among unrelated pieces of other trajectories (positive)
``reversed``      ``y`` a strict sub-segment of ``x`` (negative unless revisits make it a subset)
``disjoint``      non-overlapping segments of one trajectory, half of them of equal length (negative)
``cross``         segments of two different trajectories, half of them of equal length (negative)
``bag``           ``y`` = many short scattered pieces; ``x`` some of them (positive) or pieces from elsewhere,
                  possibly sharing some with ``y`` (negative)
``single``        ``x`` one observation, from inside ``y`` (positive) or from anywhere (mostly negative)
================  ==========================================================================================

Balanced labels (``PairConfig.balanced``, the default): in every kind built as a positive (``subsegment``,
``composite``, ``bag``, ``single``), half the rows keep their ``y`` but have their ``x`` *relocated*: the same
pieces, of the same lengths, each moved to a uniformly drawn trajectory and start (a ``bag`` keeps its first piece
in place half the time: a partial overlap). A positive and its relocated twin share the kind, both lengths and
``y`` itself, so nothing but the content of ``x`` against ``y`` tells them apart: an energy that reads only the
pair's structure (kind, lengths, the code statistics they leave) is at chance on them. Without balancing, the
paper's energy solved the pairs from structure alone (its accuracy was the same with ``x`` shuffled among pairs of
its kind and length) and its encoder collapsed to one code.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

KINDS = ("subsegment", "composite", "reversed", "disjoint", "cross", "bag", "single")


@dataclasses.dataclass(frozen=True)
class PairConfig:
    """Sizes and the mix of pair kinds (weights, normalised; a kind with weight 0 is never drawn)."""

    max_x: int = 16
    """Longest ``x`` (observations)."""
    max_y: int = 128
    """Longest ``y``. Rewards cover large scattered sets; bags this large lifted the lattice's AUC on unions of
    rooms from 0.70 to 0.95 (GridWorld, 2,000 updates)."""
    max_pieces: int = 32
    """Most pieces in a composite or bag."""
    bag_piece: int = 4
    """Longest piece in a bag."""
    weights: tuple[float, ...] = (1.0, 1.0, 0.5, 1.0, 1.0, 1.5, 1.5)
    """One weight per kind, in the order of ``KINDS``."""
    balanced: bool = True
    """Every positive-built kind's odd rows get a relocated ``x`` (module docstring), so that within every kind and
    pair of lengths only content decides the label. ``False``: the unbalanced sampler (``subsegment`` and
    ``composite`` always positive, ``bag`` negatives drawn afresh with other piece counts)."""

    def __post_init__(self):
        for what in ("max_x", "max_y", "max_pieces", "bag_piece"):
            value = getattr(self, what)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{what} must be a positive int, got {value!r}")
        if self.max_x < 2:
            raise ValueError("max_x must be at least 2 (reversed pairs need a segment longer than one)")
        if self.max_pieces < 2:
            raise ValueError("max_pieces must be at least 2")
        if len(self.weights) != len(KINDS) or any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
            raise ValueError(f"weights must be {len(KINDS)} non-negative numbers (for {KINDS}), not all 0")
        if not isinstance(self.balanced, bool):
            raise ValueError(f"balanced must be a bool, got {self.balanced!r}")

    def counts(self, n: int) -> tuple[int, ...]:
        """Pairs of each kind in a batch of ``n`` (rounded; the first kind with weight takes the rest)."""
        total = sum(self.weights)
        counts = [int(n * w / total) for w in self.weights]
        first = next(i for i, w in enumerate(self.weights) if w > 0)
        counts[first] += n - sum(counts)
        return tuple(counts)


@struct.dataclass
class Pairs:
    """A batch of pairs as flat indices into the trajectories (``traj * L + t``)."""

    x_idx: jax.Array  # int32[N, Tx]
    x_mask: jax.Array  # bool[N, Tx]
    y_idx: jax.Array  # int32[N, Ty]
    y_mask: jax.Array  # bool[N, Ty]
    label: jax.Array  # f32[N]: 1 where x ⊆ y
    kind: jax.Array  # int32[N]: index into KINDS


@struct.dataclass
class Pieces:
    """Up to ``K`` pieces per row; pieces of length 0 are unused."""

    traj: jax.Array  # int32[n, K]
    start: jax.Array  # int32[n, K]
    length: jax.Array  # int32[n, K]


def compose(pieces: Pieces, length: int, out: int) -> tuple[jax.Array, jax.Array]:
    """Concatenate each row's pieces into ``out`` slots: flat indices ``int32[n, out]`` and ``bool[n, out]`` mask.

    ``length`` is the trajectories' length ``L``. Content past ``out`` slots is cut.
    """
    ends = jnp.cumsum(pieces.length, axis=1)  # int32[n, K]
    begins = ends - pieces.length
    slot = jnp.arange(out)[None, :]  # [1, out]
    piece = jax.vmap(lambda e: jnp.searchsorted(e, jnp.arange(out), side="right"))(ends)  # int32[n, out]
    piece = jnp.minimum(piece, pieces.length.shape[1] - 1)
    take = lambda a: jnp.take_along_axis(a, piece, axis=1)
    offset = slot - take(begins)
    idx = take(pieces.traj) * length + take(pieces.start) + offset
    mask = slot < ends[:, -1:]
    return jnp.where(mask, idx, 0).astype(jnp.int32), mask


def _randint(key, shape, low, high):
    """Uniform ints in ``[low, high)`` with array bounds (``high > low`` elementwise)."""
    return low + (jax.random.uniform(key, shape) * (high - low)).astype(jnp.int32).clip(0, high - low - 1)


def _one(traj, start, length, k):
    """Pieces with a single used piece."""
    pad = lambda a: jnp.zeros((a.shape[0], k), jnp.int32).at[:, 0].set(a)
    return Pieces(pad(traj), pad(start), pad(length))


def relocate(key, pieces: Pieces, num_traj: int, traj_len: int, keep_first=None) -> Pieces:
    """``pieces`` with every piece moved to a uniform trajectory and start (lengths kept); rows where ``keep_first:
    bool[n]`` is set keep their first piece where it was."""
    k1, k2 = jax.random.split(key)
    shape = pieces.length.shape
    traj = _randint(k1, shape, 0, num_traj)
    start = _randint(k2, shape, 0, traj_len - jnp.maximum(pieces.length, 1) + 1)
    if keep_first is not None:
        first = keep_first[:, None] & (jnp.arange(shape[1])[None, :] == 0)
        traj, start = jnp.where(first, pieces.traj, traj), jnp.where(first, pieces.start, start)
    return Pieces(traj, start, pieces.length)


def _odd_rows(n: int) -> jax.Array:
    """``bool[n, 1]``: the rows that get a relocated ``x``."""
    return (jnp.arange(n) % 2 == 1)[:, None]


def _segments(key, n, num_traj, traj_len, lengths):
    """One random segment per row of the given ``lengths: int32[n]``, in a random trajectory."""
    k1, k2 = jax.random.split(key)
    traj = _randint(k1, (n,), 0, num_traj)
    start = _randint(k2, (n,), 0, traj_len - lengths + 1)
    return traj, start


class PairSampler:
    """Draws :class:`Pairs` from trajectory identities ``ids: int32[B, L]``; pure and jit-able."""

    def __init__(self, config: PairConfig = PairConfig()):
        self.config = config

    def __call__(self, key: jax.Array, ids: jax.Array, n: int) -> Pairs:
        cfg = self.config
        num_traj, traj_len = ids.shape
        if num_traj < 2:
            raise ValueError("pair sampling needs at least two trajectories")
        makers = (self._subsegment, self._composite, self._reversed, self._disjoint, self._cross, self._bag,
                  self._single)  # fmt: skip
        xs, ys, kinds = [], [], []
        keys = jax.random.split(key, len(KINDS))
        for kind, (make, count, k) in enumerate(zip(makers, cfg.counts(n), keys)):
            if count == 0:
                continue
            xp, yp = make(k, count, num_traj, traj_len)
            xs.append(compose(xp, traj_len, cfg.max_x))
            ys.append(compose(yp, traj_len, cfg.max_y))
            kinds.append(jnp.full((count,), kind, jnp.int32))
        x_idx, x_mask = (jnp.concatenate(a) for a in zip(*xs))
        y_idx, y_mask = (jnp.concatenate(a) for a in zip(*ys))
        label = contained(ids.reshape(-1), x_idx, x_mask, y_idx, y_mask)
        return Pairs(x_idx, x_mask, y_idx, y_mask, label, jnp.concatenate(kinds))

    # Each maker returns (x pieces, y pieces) for `n` pairs.
    def _subsegment(self, key, n, num_traj, traj_len):
        cfg, k = self.config, self.config.max_pieces
        k1, k2, k3, k4 = jax.random.split(key, 4)
        ly = _randint(k1, (n,), 1, min(cfg.max_y, traj_len) + 1)
        traj, sy = _segments(k2, n, num_traj, traj_len, ly)
        lx = _randint(k3, (n,), 1, jnp.minimum(ly, cfg.max_x) + 1)
        sx = sy + _randint(k4, (n,), 0, ly - lx + 1)
        return self._balance(key, _one(traj, sx, lx, k), num_traj, traj_len), _one(traj, sy, ly, k)

    def _balance(self, key, x: Pieces, num_traj: int, traj_len: int, keep_first=None) -> Pieces:
        """``x`` with its odd rows relocated, where the config balances labels."""
        if not self.config.balanced:
            return x
        moved = relocate(jax.random.fold_in(key, 7), x, num_traj, traj_len, keep_first)
        return jax.tree.map(lambda a, b: jnp.where(_odd_rows(a.shape[0]), b, a), x, moved)

    def _composite(self, key, n, num_traj, traj_len):
        cfg, k = self.config, self.config.max_pieces
        k1, k2, k3, k4, k5, k6 = jax.random.split(key, 6)
        lx = _randint(k1, (n,), 1, min(cfg.max_x, cfg.max_y // 2, traj_len) + 1)
        traj, sx = _segments(k2, n, num_traj, traj_len, lx)
        others = _randint(k3, (n,), 1, k)  # other pieces besides x
        room = jnp.maximum((cfg.max_y - lx) // others, 1)
        other_len = _randint(k4, (n, k), 1, jnp.minimum(room, traj_len)[:, None] + 1)
        other_traj, other_start = jax.vmap(lambda kk, ln: _segments(kk, k, num_traj, traj_len, ln))(
            jax.random.split(k5, n), other_len
        )
        slot = _randint(k6, (n,), 0, others + 1)  # where x goes among the pieces
        j = jnp.arange(k)[None, :]
        is_x = j == slot[:, None]
        used = j <= others[:, None]
        y = Pieces(
            traj=jnp.where(is_x, traj[:, None], other_traj),
            start=jnp.where(is_x, sx[:, None], other_start),
            length=jnp.where(used, jnp.where(is_x, lx[:, None], other_len), 0),
        )
        return self._balance(key, _one(traj, sx, lx, k), num_traj, traj_len), y

    def _reversed(self, key, n, num_traj, traj_len):
        cfg, k = self.config, self.config.max_pieces
        k1, k2, k3, k4 = jax.random.split(key, 4)
        lx = _randint(k1, (n,), 2, min(cfg.max_x, traj_len) + 1)
        traj, sx = _segments(k2, n, num_traj, traj_len, lx)
        ly = _randint(k3, (n,), 1, lx)
        sy = sx + _randint(k4, (n,), 0, lx - ly + 1)
        return _one(traj, sx, lx, k), _one(traj, sy, ly, k)

    def _lengths_matched_half(self, key, n, traj_len, max_total):
        """Lengths ``(lx, ly)``; half the rows have ``lx == ly``; ``lx + ly <= max_total``."""
        cfg = self.config
        k1, k2, k3 = jax.random.split(key, 3)
        lx = _randint(k1, (n,), 1, min(cfg.max_x, max_total // 2) + 1)
        ly_free = _randint(k2, (n,), 1, jnp.minimum(cfg.max_y, max_total - lx) + 1)
        matched = jax.random.bernoulli(k3, 0.5, (n,))
        return lx, jnp.where(matched, lx, ly_free)

    def _disjoint(self, key, n, num_traj, traj_len):
        k = self.config.max_pieces
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        lx, ly = self._lengths_matched_half(k1, n, traj_len, traj_len)  # lx + ly <= L
        traj = _randint(k2, (n,), 0, num_traj)
        x_first = jax.random.bernoulli(k3, 0.5, (n,))
        first = _randint(k4, (n,), 0, traj_len - lx - ly + 1)  # start of the earlier segment
        gap = _randint(k5, (n,), 0, traj_len - lx - ly - first + 1)
        later = first + jnp.where(x_first, lx, ly) + gap
        sx = jnp.where(x_first, first, later)
        sy = jnp.where(x_first, later, first)
        return _one(traj, sx, lx, k), _one(traj, sy, ly, k)

    def _cross(self, key, n, num_traj, traj_len):
        k = self.config.max_pieces
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        lx, ly = self._lengths_matched_half(k1, n, traj_len, 2 * traj_len)
        lx, ly = jnp.minimum(lx, traj_len), jnp.minimum(ly, traj_len)
        tx = _randint(k2, (n,), 0, num_traj)
        ty = (tx + _randint(k3, (n,), 1, num_traj)) % num_traj
        sx = _randint(k4, (n,), 0, traj_len - lx + 1)
        sy = _randint(k5, (n,), 0, traj_len - ly + 1)
        return _one(tx, sx, lx, k), _one(ty, sy, ly, k)

    def _bag_pieces(self, key, n, num_traj, traj_len, count):
        """``count: int32[n]`` short pieces per row from random trajectories."""
        cfg, k = self.config, self.config.max_pieces
        k1, k2 = jax.random.split(key)
        length = _randint(k1, (n, k), 1, min(cfg.bag_piece, traj_len) + 1)
        length = jnp.where(jnp.arange(k)[None, :] < count[:, None], length, 0)
        traj, start = jax.vmap(lambda kk, ln: _segments(kk, k, num_traj, traj_len, ln))(
            jax.random.split(k2, n), length
        )
        return Pieces(traj, start, length)

    def _bag(self, key, n, num_traj, traj_len):
        k = self.config.max_pieces
        k1, k2, k3, k4, k5, k6 = jax.random.split(key, 6)
        y = self._bag_pieces(k1, n, num_traj, traj_len, _randint(k2, (n,), 2, k + 1))
        # Positives: a random non-empty subset of y's pieces, in order.
        pick = jax.random.bernoulli(k3, 0.5, (n, k)) & (y.length > 0)
        pick = pick.at[:, 0].set(True)
        order = jnp.argsort(~pick, axis=1, stable=True)  # picked pieces first
        gather = lambda a: jnp.take_along_axis(a, order, axis=1)
        x_pos = Pieces(gather(y.traj), gather(y.start), jnp.where(gather(pick), gather(y.length), 0))
        share = jax.random.bernoulli(k6, 0.5, (n,))
        if self.config.balanced:  # negatives: the positives' pieces relocated, the first kept half the time
            return self._balance(k4, x_pos, num_traj, traj_len, keep_first=share), y
        # Negatives: fresh pieces, where the first may be one of y's (a partial overlap).
        x_neg = self._bag_pieces(k4, n, num_traj, traj_len, _randint(k5, (n,), 1, k // 2 + 1))
        share = share[:, None] & (jnp.arange(k)[None, :] == 0)
        x_neg = Pieces(
            jnp.where(share, y.traj[:, :1], x_neg.traj),
            jnp.where(share, y.start[:, :1], x_neg.start),
            jnp.where(share, y.length[:, :1], x_neg.length),
        )
        positive = (jnp.arange(n) % 2 == 0)[:, None]
        x = jax.tree.map(lambda a, b: jnp.where(positive, a, b), x_pos, x_neg)
        return x, y

    def _single(self, key, n, num_traj, traj_len):
        cfg, k = self.config, self.config.max_pieces
        k1, k2, k3, k4, k5, k6 = jax.random.split(key, 6)
        ly = _randint(k1, (n,), 1, min(cfg.max_y, traj_len) + 1)
        traj, sy = _segments(k2, n, num_traj, traj_len, ly)
        seg = _one(traj, sy, ly, k)
        bag = self._bag_pieces(k3, n, num_traj, traj_len, _randint(k4, (n,), 2, k + 1))
        use_bag = (jnp.arange(n) % 4 >= 2)[:, None]
        y = jax.tree.map(lambda a, b: jnp.where(use_bag, a, b), bag, seg)
        # x: one element of y (positives, even rows) or anywhere (odd rows).
        y_idx, y_mask = compose(y, traj_len, cfg.max_y)
        j = _randint(k5, (n,), 0, y_mask.sum(axis=1))
        inside = jnp.take_along_axis(y_idx, j[:, None], axis=1)[:, 0]
        anywhere = _randint(k6, (n,), 0, num_traj * traj_len)
        flat = jnp.where(jnp.arange(n) % 2 == 0, inside, anywhere)
        ones = jnp.ones((n,), jnp.int32)
        return _one(flat // traj_len, flat % traj_len, ones, k), y


def contained(ids: jax.Array, x_idx, x_mask, y_idx, y_mask) -> jax.Array:
    """``f32[N]``: 1 where every valid identity of ``x`` occurs among the valid identities of ``y``."""
    x_ids = jnp.where(x_mask, ids[x_idx], -1)  # int32[N, Tx]
    y_ids = jnp.where(y_mask, ids[y_idx], -2)  # int32[N, Ty]
    found = jnp.any(x_ids[:, :, None] == y_ids[:, None, :], axis=2)  # bool[N, Tx]
    return jnp.all(found | ~x_mask, axis=1).astype(jnp.float32)
