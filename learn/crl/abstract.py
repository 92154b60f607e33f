"""Abstract hindsight goals (``goals="latent_abstract"``): joins of sets of reached states, and the in-batch
negatives they turn into positives.

A relabeled batch row ``i`` has a future state ``s+_i`` its episode reached. In ``latent_abstract`` mode a fraction
of the rows get, instead of the goal of ``s+_i`` alone, the goal space's ``join`` of a set that holds ``s+_i`` and
other states: the next future states of the same episode and/or the reached states of other rows of the batch
(``CRLConfig.abstract_sets``). The row's critic positive stays ``(s_i, a_i) -> g_i``: ``s+_i`` lies under the join.

An abstract goal is satisfied by many states, so other rows of the batch may reach it as well (by construction,
every other row whose reached state went into the set does). In the InfoNCE those pairs would be pushed down as
negatives although they are positives; :func:`satisfied_negatives` finds them by the space's own energy (``E(g_s+,
g) >= threshold``; for the lattice exactly 1 for the members of a join) and the critic leaves them out of its
denominators (``learn.crl.losses.critic_loss``'s ``exclude``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from learn.goals.base import GoalSpace


def single_goals(space: GoalSpace, params, feats: jax.Array) -> jax.Array:
    """``f32[B, S, G]``: the goal of each observation alone, from per-observation features ``f32[B, S, F]``."""
    b, s, f = feats.shape
    ones = jnp.ones((b * s, 1), bool)
    return space.pool(params, feats.reshape(b * s, 1, f), ones).reshape(b, s, -1)


def nearest_rows(space: GoalSpace, params, reached: jax.Array, k: int) -> jax.Array:
    """``int32[B, k]``: for each row, the ``k`` other rows whose reached states' goals (``reached: f32[B, G]``) are
    nearest to its own in the goal space, by ``-log E(x, y) - log E(y, x)`` (0 for equal goals)."""
    log_xy = space.log_energy(params, reached[:, None], reached[None])[0]  # f32[B, B]
    distance = -(log_xy + log_xy.T)
    distance = jnp.where(jnp.eye(reached.shape[0], dtype=bool), jnp.inf, distance)
    return jax.lax.top_k(-distance, k)[1].astype(jnp.int32)


def abstract_sets(key: jax.Array, singles: jax.Array, seq_mask: jax.Array, fraction: float, sets: str,
                  others: int, space: GoalSpace | None = None,
                  params=None) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """The set behind each row's goal.

    ``singles: f32[B, S, G]`` are the single goals of each row's future sequence (slot 0: the state reached,
    ``s+``), ``seq_mask: bool[B, S]`` its valid steps. A row is abstract with probability ``fraction``; its set is
    ``s+`` plus, by ``sets``, the rest of its valid sequence (``trajectory``), the ``s+`` of ``1..others`` random
    other rows (``batch``), both, or the rest of its sequence and the ``s+`` of the ``1..others`` other rows
    nearest to its ``s+`` in the goal space (``nearest``: a compact region; needs ``space`` and ``params``:
    :func:`nearest_rows`). A concrete row's set is ``s+`` alone.

    Returns ``members: f32[B, S + M, G]`` (``M = others``, 0 for ``trajectory``), ``member_mask: bool[B, S + M]``
    and ``abstract: bool[B]``.
    """
    b, s, _ = singles.shape
    k_row, k_other, k_count = jax.random.split(key, 3)
    abstract = jax.random.uniform(k_row, (b,)) < fraction  # bool[B]
    own = seq_mask & (jnp.arange(s)[None, :] == 0)  # bool[B, S]: s+ alone
    if sets != "batch":
        own = seq_mask & (own | abstract[:, None])  # the rest of the sequence too, in abstract rows
    members, mask = singles, own
    if sets != "trajectory":
        if sets == "nearest":
            other = nearest_rows(space, params, singles[:, 0], others)  # int32[B, M]
        else:
            other = (jnp.arange(b)[:, None] + jax.random.randint(k_other, (b, others), 1, b)) % b  # int32[B, M]
        count = jax.random.randint(k_count, (b,), 1, others + 1)  # int32[B]
        other_mask = abstract[:, None] & (jnp.arange(others)[None, :] < count[:, None])  # bool[B, M]
        members = jnp.concatenate([singles, singles[other, 0]], axis=1)  # f32[B, S + M, G]
        mask = jnp.concatenate([own, other_mask], axis=1)  # bool[B, S + M]
    return members, mask, abstract


def join_rows(space: GoalSpace, params, members: jax.Array, mask: jax.Array, key: jax.Array) -> jax.Array:
    """``f32[B, G]``: the space's join of each row's ``members[i][mask[i]]`` (``members: f32[B, N, G]``)."""
    keys = jax.random.split(key, members.shape[0])
    return jax.vmap(lambda g, m, k: space.join(params, g, k, m)[0])(members, mask, keys)


def abstract_goals(space: GoalSpace, params, singles: jax.Array, seq_mask: jax.Array, key: jax.Array,
                   fraction: float, sets: str, others: int) -> tuple[jax.Array, jax.Array]:  # fmt: skip
    """Each row's relabeled goal ``f32[B, G]``: the join of its :func:`abstract_sets` set where the row is
    abstract, the single goal of its reached state ``s+`` where not; and ``abstract: bool[B]``."""
    k_sets, k_join = jax.random.split(key)
    members, mask, abstract = abstract_sets(k_sets, singles, seq_mask, fraction, sets, others, space, params)
    joined = join_rows(space, params, members, mask, k_join)  # f32[B, G]
    return jnp.where(abstract[:, None], joined, singles[:, 0]), abstract


def satisfied_negatives(space: GoalSpace, params, reached: jax.Array, goals: jax.Array,
                        threshold: float) -> jax.Array:  # fmt: skip
    """``bool[B, B]``: entry ``(i, j)``, ``i != j``, is true where row ``i``'s reached state (its single goal
    ``reached[i]``, ``f32[B, G]``) satisfies row ``j``'s goal (``goals[j]``, ``f32[B, G]``): ``E(reached_i, goal_j)
    >= threshold``. The diagonal (each row's own positive) is always false."""
    e = space.energy(params, reached[:, None, :], goals[None, :, :])  # f32[B, B]
    return (e >= threshold) & ~jnp.eye(reached.shape[0], dtype=bool)
