"""The goal-space protocol (:class:`GoalSpace`) and what its implementations share.

A goal space maps observation sequences to goals ``g`` and says by an energy ``E(x, y)`` in [0, 1] how strongly
goal ``x`` is more concrete than goal ``y`` (paper section 2). Every implementation (``lattice.py``, ``paper.py``,
``observational.py``) implements the whole protocol with one signature, so that CRL, reward encoding, the
diagnostics and the figures use any of them without asking which it is:

=====================  =======================================================================================
``features``           per-observation features ``f32[..., F]`` (cacheable: a fixed space's features of an
                       observation never change)
``pool``               the goal ``f32[N, G]`` of padded sequences of features ``f32[N, T, F]``
``encode``             ``pool(features(obs))``; ``encode_single`` for single observations
``log_energy``         ``(log E(x, y), log (1 - E(x, y)))``, computed stably; ``energy`` is its exponential
``score``              how strongly goals fall under a target goal (heatmaps): ``E(g, target)`` by default
``rank_score``         what AUCs rank by: ordered as ``score`` but in log space (``log E``), so that goals far
                       from the target do not all round to the same float32 ``E``
``loss``               the training loss on trajectories with exact subset labels from their ids
``join`` / ``meet``    the least abstract goal above / most abstract goal below a set (exact where
                       ``exact_join``, else by optimisation)
``generator_*``        the reward-encoding generator's output head in this space (paper A.3)
=====================  =======================================================================================

A goal space holds only static configuration; its parameters are a pytree passed explicitly, so every method is a
pure function usable under ``jax.jit`` and ``jax.lax.scan``. Sequences are padded: ``obs: [N, T, *obs_shape]``
with ``mask: bool[N, T]`` (valid steps first; at least one per row).
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from learn.goals.pairs import KINDS, PairConfig, Pairs, PairSampler

Params = Any


class GoalSpace:
    """Base class of the goal spaces; see the module docstring for the protocol."""

    kind: ClassVar[str]
    """``lattice``, ``paper``, ``paper_usage`` or ``observational``: the name tables and files use."""
    exact_join: ClassVar[bool] = False
    """Whether :meth:`join` / :meth:`meet` are exact (closed form), rather than found by optimisation."""
    trainable: ClassVar[bool] = True
    """Whether :meth:`loss` trains anything (the observational baseline learns nothing)."""
    generator_image: bool = False
    """Whether the reward-encoding generator outputs an image (transposed convolutions) rather than a vector."""

    def __init__(self, config, obs_shape: tuple[int, ...]):
        self.config = config
        self.obs_shape = tuple(obs_shape)
        self.obs_rank = len(self.obs_shape)
        if self.obs_rank not in (1, 3):
            raise ValueError(f"observations must be vectors or HxWxC images, got shape {self.obs_shape}")
        self.sampler = PairSampler(PairConfig())
        """Draws training (and held-out) pairs; learned spaces use their config's ``pairs``."""

    def __eq__(self, other) -> bool:
        """Spaces of one kind, config and observation shape are one space (every method is a function of the
        parameters passed in), so that functions compiled for one (cached on the space) serve the other."""
        return type(other) is type(self) and (other.config, other.obs_shape) == (self.config, self.obs_shape)

    def __hash__(self) -> int:
        return hash((type(self), self.config, self.obs_shape))

    goal_dim: int
    """Length of a goal vector ``g``."""

    # ------------------------------------------------------------------------------------------------ encoding
    def init(self, key: jax.Array) -> Params:
        """Fresh parameters."""
        raise NotImplementedError

    def features(self, params: Params, obs: jax.Array) -> jax.Array:
        """Per-observation features ``f32[..., F]`` of ``obs: [..., *obs_shape]``."""
        raise NotImplementedError

    def pool(self, params: Params, feats: jax.Array, mask: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of padded sequences of features ``feats: f32[N, T, F]``, ``mask: bool[N, T]``."""
        raise NotImplementedError

    def encode(self, params: Params, obs: jax.Array, mask: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of padded sequences ``obs: [N, T, *obs_shape]``, ``mask: bool[N, T]``."""
        return self.pool(params, self.features(params, obs), mask)

    def encode_single(self, params: Params, obs: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of single observations ``obs: [N, *obs_shape]`` (sequences of length 1)."""
        return self.encode(params, obs[:, None], jnp.ones(obs.shape[:1] + (1,), bool))

    # -------------------------------------------------------------------------------------------------- energy
    def log_energy(self, params: Params, x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(log E(x, y), log (1 - E(x, y)))``, each ``f32[...]``, for goals ``x, y: f32[..., G]`` (broadcast)."""
        raise NotImplementedError

    def energy(self, params: Params, x: jax.Array, y: jax.Array) -> jax.Array:
        """``E(x, y)`` in [0, 1], ``f32[...]``: how strongly goal ``x`` is more concrete than goal ``y``."""
        return jnp.exp(self.log_energy(params, x, y)[0])

    def score(self, params: Params, goals: jax.Array, target: jax.Array) -> jax.Array:
        """``f32[N]``: how strongly each goal ``f32[N, G]`` falls under ``target: f32[G]`` (paper section 2, "Goal
        Visualization"): the energy ``E(g, target)``."""
        return self.energy(params, goals, target[None])

    def rank_score(self, params: Params, goals: jax.Array, target: jax.Array) -> jax.Array:
        """``f32[N]``: a value that orders goals ``f32[N, G]`` under ``target: f32[G]`` as :meth:`score` does, for
        ranking (ROC-AUC): ``log E(g, target)``. ``E`` itself rounds apart goals the space tells apart: the
        lattice's ``exp(-v)`` is 0 in float32 for every violation ``v`` above about 104, and a sigmoid is 1 for
        every logit above about 17, so an AUC of ``E`` counts such goals as ties."""
        return self.log_energy(params, goals, target[None])[0]

    # ---------------------------------------------------------------------------------------------- training
    def loss(self, params: Params, traj_obs: jax.Array, traj_ids: jax.Array, key: jax.Array,
             step: jax.Array) -> tuple[jax.Array, dict]:  # fmt: skip
        """Training loss on trajectories ``traj_obs: [B, L, *obs_shape]`` whose observations have identities
        ``traj_ids: int32[B, L]`` (``learn/goals/labels.py``): subset pairs are drawn inside, labelled by exact
        containment of ids. ``step`` (``int32[]``) counts env steps, for warm-up schedules. Returns the scalar
        loss and a dict of scalar metrics."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------------- join and meet
    def join(self, params: Params, goals: jax.Array, key: jax.Array,
             mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:  # fmt: skip
        """The least abstract goal ``f32[G]`` above the goals ``goals[mask]`` (all of ``goals: f32[n, G]`` without
        ``mask``), and ``E(g_i, join)`` of every goal, ``f32[n]``. Goals outside ``mask`` may guide an approximate
        join (they should stay outside it)."""
        raise NotImplementedError

    def meet(self, params: Params, goals: jax.Array, key: jax.Array,
             mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:  # fmt: skip
        """The most abstract goal ``f32[G]`` below the goals ``goals[mask]``, and ``E(meet, g_i)``, ``f32[n]``."""
        raise NotImplementedError

    # ------------------------------------------------------------------------------------- reward encoding
    def generator_head(self, raw: jax.Array, key: jax.Array | None, scale: jax.Array) -> jax.Array:
        """The reward-encoding generator's raw output ``f32[1, G]`` as a goal of this space (``key``: a training
        sample, ``None``: the deterministic goal); ``scale`` is :meth:`generator_scale` of the data's goals."""
        return raw

    def generator_scale(self, goals: jax.Array) -> jax.Array:
        """The typical magnitude of goals ``f32[N, G]`` that the generator starts and moves at (``f32[]``)."""
        return jnp.float32(1.0)

    def reward_goal_features(self, params: Params, goals: jax.Array) -> jax.Array:
        """What the reward encoding's loss reads of each data goal ``f32[N, G]``, computed once before the
        generator's updates (``f32[N, ...]``): the goals themselves, unless a space can do part of its energy's
        work on the data goals alone."""
        return goals

    def reward_log_energy(self, params: Params, goals: jax.Array, target: jax.Array,
                          calibration: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:  # fmt: skip
        """``(log E, log (1 - E))`` of data goals under a generated ``target: f32[1, G]`` in the reward encoding's
        loss; ``goals`` are rows of :meth:`reward_goal_features`; ``calibration = (scale, bias)`` are the
        generator's own scalars, used by spaces whose energy needs calibrating (observational goals)."""
        return self.log_energy(params, goals, target)


# ---------------------------------------------------------------------------------------------- shared helpers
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


def masked_or_all(goals: jax.Array, mask: jax.Array | None) -> jax.Array:
    """``bool[n]``: ``mask``, or every goal where it is ``None``."""
    return jnp.ones(goals.shape[:1], bool) if mask is None else mask.astype(bool)
