"""Contrastive RL (Eysenbach et al. 2022, stabilised as in Zheng et al. 2024) with abstract hindsight relabeling.

``make_train(config, goal_space=None) -> (init, update)`` (``agent.py``); the CLI is ``python -m learn.crl.train``.
"""

from learn.crl.agent import TrainState, make_evaluate, make_train, random_success
from learn.crl.config import PRESETS, CRLConfig, LossConfig, NetworkConfig, OptimConfig

__all__ = [
    "PRESETS",
    "CRLConfig",
    "LossConfig",
    "NetworkConfig",
    "OptimConfig",
    "TrainState",
    "make_evaluate",
    "make_train",
    "random_success",
]
