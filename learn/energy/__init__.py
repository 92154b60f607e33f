"""Goal spaces behind one interface (``learn/goal_space.py``): the paper's, the lattice one, observational goals.

``make_goal_space(config, obs_shape)`` builds one; see ``learn/energy/train.py`` for training it on an env.
"""

from __future__ import annotations

from learn.energy.config import GOAL_SPACES, GoalModelConfig
from learn.energy.lattice import LatticeGoalSpace
from learn.energy.observational import ObservationalGoalSpace
from learn.energy.pairs import KINDS, PairConfig, PairSampler
from learn.energy.paper import PaperGoalSpace
from learn.energy.reward_encoding import RewardEncodingConfig, encode_reward, score

_SPACES = {"lattice": LatticeGoalSpace, "paper": PaperGoalSpace, "observational": ObservationalGoalSpace}


def make_goal_space(config: GoalModelConfig, obs_shape: tuple[int, ...]):
    """The goal space ``config.kind`` for observations of ``obs_shape``."""
    if config.kind not in _SPACES:
        raise ValueError(f"unknown goal space {config.kind!r}; valid choices: {', '.join(map(repr, GOAL_SPACES))}")
    return _SPACES[config.kind](config, tuple(obs_shape))


__all__ = [
    "GOAL_SPACES", "KINDS", "GoalModelConfig", "LatticeGoalSpace", "ObservationalGoalSpace", "PairConfig",
    "PairSampler", "PaperGoalSpace", "RewardEncodingConfig", "encode_reward", "make_goal_space", "score",
]  # fmt: skip
