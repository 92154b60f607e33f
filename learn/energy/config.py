"""Typed configuration of the goal spaces (one frozen dataclass; checks in ``__post_init__``)."""

from __future__ import annotations

import dataclasses
from typing import Literal

from learn.energy.pairs import PairConfig

GoalSpaceKind = Literal["lattice", "paper", "observational"]
GOAL_SPACES = ("lattice", "paper", "observational")


@dataclasses.dataclass(frozen=True)
class GoalModelConfig:
    """Sizes and training choices of a goal space.

    ``paper``: observation encoder -> GRU -> 16x16 straight-through categorical latent -> ``E = sigmoid(MLP)``
    (paper A.3), with the reconstruction + KL-to-uniform warm-up (A.4). ``lattice``: per-observation encoder
    to a non-negative vector, a set's goal is the element-wise min, ``E(x, y) = exp(-|max(0, y - x)|^2)``.
    ``observational``: goals are observations, compared by cosine similarity (the baseline; nothing to train).
    """

    kind: GoalSpaceKind = "lattice"
    obs_features: int = 256
    """Observation encoder output (MLP for vectors, Nature CNN for images)."""
    hidden: int = 256
    """Hidden width of the MLPs (encoder, VAE head, energy, decoder)."""
    # --- paper
    gru_size: int = 256
    num_categoricals: int = 16
    num_classes: int = 16
    energy_layers: int = 3
    """Layers of the energy MLP ``[x, y] -> 1`` (hidden ones of width ``hidden``)."""
    warmup_env_steps: int = 50_000
    """Env steps of the warm-up phase (reconstruction and a loosening KL to uniform), paper A.4."""
    env_steps_per_update: int = 16
    """How many env steps one update stands for (paper: one update every 16 env steps)."""
    recon_weight: float = 1.0
    kl_weight: float = 1.0
    """Initial weight of KL(q || uniform); decays linearly to 0 over the warm-up."""
    # --- lattice
    lattice_dim: int = 256
    embed_l2: float = 0.0
    """Weight of a penalty on the squared per-observation embeddings. 1e-4 kept norms small but cost AUC
    (spatial mean 0.960 against 0.984 without it, GridWorld, 2,000 updates)."""
    # --- training
    pairs: PairConfig = PairConfig()
    batch_size: int = 256
    """Pairs per update (paper: 256)."""
    learning_rate: float = 3e-4
    max_grad_norm: float = 10.0

    def __post_init__(self):
        if self.kind not in GOAL_SPACES:
            raise ValueError(f"unknown goal space {self.kind!r}; valid choices: {', '.join(map(repr, GOAL_SPACES))}")
        for what in ("obs_features", "hidden", "gru_size", "num_categoricals", "num_classes", "energy_layers",
                     "lattice_dim", "batch_size", "env_steps_per_update"):  # fmt: skip
            value = getattr(self, what)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{what} must be a positive int, got {value!r}")
        for what in ("warmup_env_steps",):
            if getattr(self, what) < 0:
                raise ValueError(f"{what} must be >= 0")
        for what in ("recon_weight", "kl_weight", "embed_l2"):
            if getattr(self, what) < 0:
                raise ValueError(f"{what} must be >= 0, got {getattr(self, what)!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate!r}")
        if self.energy_layers < 2:
            raise ValueError("energy_layers must be at least 2 (a hidden layer and the output)")

    @property
    def goal_dim(self) -> int:
        """Length of a goal for the learned spaces (the observational one uses the observation's size)."""
        if self.kind == "paper":
            return self.num_categoricals * self.num_classes
        return self.lattice_dim
