"""Typed configuration of the goal spaces: one frozen dataclass per kind, checks in ``__post_init__``.

``GoalConfig`` is their union; a config's class names its goal space (``type(config).kind``): ``lattice`` (this
project's order embedding, beyond the paper), ``paper`` (the paper's GRU + discrete latent, faithful),
``paper_usage`` (the paper's space with a penalty against code collapse, a named variant) and ``observational``
(the baseline: goals are observations).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, Literal

from envs.checks import check_bool, check_choice, check_float, check_int, check_positive, check_positive_int, set_field
from learn.goals.pairs import PairConfig
from learn.records import config_record, from_record


@dataclasses.dataclass(frozen=True)
class _Trained:
    """What every learned goal space shares: the observation encoder's size and the training of its energy."""

    obs_features: int = 256
    """Observation encoder output (MLP for vectors, Nature CNN for images)."""
    hidden: int = 256
    """Hidden width of the MLPs (encoder, heads, energy, decoder)."""
    pairs: PairConfig = PairConfig()
    batch_size: int = 256
    """Pairs per update (paper A.3: 256)."""
    learning_rate: float = 3e-4
    max_grad_norm: float = 10.0

    def __post_init__(self):
        for what in ("obs_features", "hidden", "batch_size"):
            set_field(self, what, check_positive_int(what, getattr(self, what)))
        for what in ("learning_rate", "max_grad_norm"):
            set_field(self, what, check_positive(what, getattr(self, what)))
        if not isinstance(self.pairs, PairConfig):
            raise ValueError(f"pairs must be a PairConfig, got {self.pairs!r}")


@dataclasses.dataclass(frozen=True)
class LatticeConfig(_Trained):
    """The lattice (order embedding): per-observation encoder to a non-negative vector, a set's goal is the
    element-wise min, ``E(x, y) = exp(-|max(0, y - x)|^2)``; join and meet are exact."""

    kind: ClassVar[str] = "lattice"
    lattice_dim: int = 256
    embed_l2: float = 0.0
    """Weight of a penalty on the squared per-observation embeddings. 1e-4 kept norms small but cost AUC
    (spatial mean 0.960 against 0.984 without it, GridWorld, 2,000 updates)."""

    def __post_init__(self):
        super().__post_init__()
        set_field(self, "lattice_dim", check_positive_int("lattice_dim", self.lattice_dim))
        set_field(self, "embed_l2", check_float("embed_l2", self.embed_l2, 0.0))

    @property
    def goal_dim(self) -> int:
        return self.lattice_dim


@dataclasses.dataclass(frozen=True)
class PaperConfig(_Trained):
    """The paper's space (section 2, A.3-A.4): observation encoder -> GRU -> 16x16 straight-through categorical
    latent -> ``E = sigmoid(MLP)``, with the reconstruction + KL-to-uniform warm-up. Join and meet by gradient
    ascent on the energy."""

    kind: ClassVar[str] = "paper"
    gru_size: int = 256
    num_categoricals: int = 16
    num_classes: int = 16
    energy_layers: int = 3
    """Layers of the energy MLP ``[x, y] -> 1`` (hidden ones of width ``hidden``)."""
    warmup_env_steps: int = 50_000
    """Env steps of the warm-up phase (reconstruction, and the KL constraint that loosens), paper A.4: 50,000 env
    steps, 3,125 updates at ``env_steps_per_update`` 16."""
    env_steps_per_update: int = 16
    """How many env steps one update stands for (paper: one update every 16 env steps)."""
    recon_weight: float = 1.0
    """Weight of the reconstruction of single observations from their codes during the warm-up."""
    recon_reduction: Literal["sum", "mean"] = "sum"
    """``sum``: the reconstruction is a unit-variance Gaussian log-likelihood summed over observation dimensions
    (the discrete VAE's that the paper cites); ``mean``: a mean squared error (32 times weaker on GridWorld's
    LiDAR, thousands of times on 64x64 images)."""
    recon_after_warmup: float = 0.0
    """Weight of the reconstruction after the warm-up (0, the paper's: it switches to contrastive learning alone;
    above 0 is a departure from the paper)."""
    kl_schedule: Literal["free_bits", "fade"] = "free_bits"
    """How the KL constraint to uniform loosens over the warm-up: ``free_bits``, a per-categorical bound on
    ``KL(q || uniform)`` below which it costs nothing, growing from 0 to ``kl_free_nats`` over the warm-up and kept
    after it (the paper bounds its policy's KL the same way); ``fade``, the KL at weight ``kl_weight`` fading
    linearly to 0 over the warm-up (it holds the codes uniform until its weight is small)."""
    kl_weight: float = 1.0
    """Weight of the KL term (``fade``: its initial weight)."""
    kl_free_nats: float | None = None
    """``free_bits``: the bound (nats per categorical, at most ``ln num_classes``) reached at the end of the
    warm-up; ``None``: ``ln num_classes``, the largest KL a categorical can have, so that the constraint is gone
    once the warm-up ends (a bound of 1 nat held every categorical near a top probability of 0.3 and the energy
    never read the codes' content: ``docs/results/paper_space.md``)."""
    unimix: float = 0.01
    """Share of the uniform distribution mixed into every categorical (sampling, the KL and the codes' gradient):
    keeps the straight-through gradient ``p (1 - p)`` from vanishing on saturated categoricals."""
    usage_weight: float = 0.0
    """Weight of a penalty on low entropy of the batch-averaged code usage of each categorical (0 in the paper;
    the ``paper_usage`` variant sets it): ``sum_c (log K - H(mean_n q_nc))``, for the whole run."""
    join_starts: int = 8
    """Random starts of the gradient join / meet (the best is kept)."""
    join_steps: int = 200
    join_lr: float = 0.1
    join_minimality: float = 1.0
    """Weight of ``mean_j log(1 - E(o_j, g))`` over goals outside the set in the join's objective (keeps the join
    from going to the top of the hierarchy)."""

    def __post_init__(self):
        super().__post_init__()
        for what in ("gru_size", "num_categoricals", "num_classes", "env_steps_per_update", "join_starts",
                     "join_steps"):  # fmt: skip
            set_field(self, what, check_positive_int(what, getattr(self, what)))
        set_field(self, "energy_layers", check_int("energy_layers", self.energy_layers, 2))
        set_field(self, "warmup_env_steps", check_int("warmup_env_steps", self.warmup_env_steps, 0))
        for what in ("recon_weight", "recon_after_warmup", "kl_weight", "usage_weight", "join_minimality"):
            set_field(self, what, check_float(what, getattr(self, what), 0.0))
        if self.kl_free_nats is not None:
            set_field(self, "kl_free_nats", check_float("kl_free_nats", self.kl_free_nats, 0.0))
        check_choice("recon_reduction", self.recon_reduction, ("sum", "mean"))
        check_choice("kl_schedule", self.kl_schedule, ("free_bits", "fade"))
        if self.kl_free_nats is not None and self.kl_free_nats > math.log(self.num_classes):
            raise ValueError(f"kl_free_nats ({self.kl_free_nats}) exceeds ln num_classes "
                             f"({math.log(self.num_classes):.3f}), the largest KL a categorical can have")
        set_field(self, "unimix", check_float("unimix", self.unimix, 0.0, 1.0, high_open=True))
        set_field(self, "join_lr", check_positive("join_lr", self.join_lr))

    @property
    def kl_bound(self) -> float:
        """The free-bits bound reached at the end of the warm-up (``kl_free_nats``, or ``ln num_classes``)."""
        return math.log(self.num_classes) if self.kl_free_nats is None else self.kl_free_nats

    @property
    def goal_dim(self) -> int:
        return self.num_categoricals * self.num_classes


@dataclasses.dataclass(frozen=True)
class PaperUsageConfig(PaperConfig):
    """The ``paper_usage`` variant: the paper's space with a code-usage entropy penalty (``usage_weight``), the
    smallest change we found that keeps its 16x16 latent from collapsing."""

    kind: ClassVar[str] = "paper_usage"
    usage_weight: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if self.usage_weight <= 0:
            raise ValueError("paper_usage needs usage_weight > 0 (with 0 it is the paper's space: use kind 'paper')")


@dataclasses.dataclass(frozen=True)
class ObservationalConfig:
    """The baseline: goals are observations (flattened), compared by cosine similarity; nothing is trained."""

    kind: ClassVar[str] = "observational"
    normalise_join: bool = True
    """Join / meet: the mean of the unit-normalised goals (else of the raw ones)."""

    def __post_init__(self):
        set_field(self, "normalise_join", check_bool("normalise_join", self.normalise_join))


GoalConfig = LatticeConfig | PaperConfig | PaperUsageConfig | ObservationalConfig
"""The config of any goal space."""

CONFIGS: dict[str, type] = {c.kind: c for c in (LatticeConfig, PaperConfig, PaperUsageConfig, ObservationalConfig)}
"""Goal-space kind -> config dataclass."""
GOAL_SPACES = tuple(CONFIGS)


def make_goal_config(kind: str, **fields) -> GoalConfig:
    """The config of goal space ``kind`` with ``fields`` set (``ValueError`` naming the valid kinds / fields)."""
    if kind not in CONFIGS:
        raise ValueError(f"unknown goal space {kind!r}; valid choices: {', '.join(map(repr, CONFIGS))}")
    valid = [f.name for f in dataclasses.fields(CONFIGS[kind])]
    unknown = sorted(set(fields) - set(valid))
    if unknown:
        raise ValueError(f"unknown config for goal space {kind!r}: {unknown}; valid fields: {valid}")
    return CONFIGS[kind](**fields)


def goal_config_record(config: GoalConfig) -> dict:
    """The JSON record of a goal-space config: ``{"kind": ..., **fields}`` (``goal_config.json``)."""
    return config_record(config)


def goal_config_from_record(record: dict) -> GoalConfig:
    """Inverse of :func:`goal_config_record`; ``ValueError`` for an unknown kind or field."""
    kind = record.get("kind") if isinstance(record, dict) else None
    if kind not in CONFIGS:
        raise ValueError(f"unknown goal space {kind!r}; valid choices: {', '.join(map(repr, CONFIGS))}")
    return from_record(CONFIGS[kind], record)
