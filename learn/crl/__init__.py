"""Contrastive RL (Eysenbach et al. 2022, stabilised as in Zheng et al. 2024) with abstract hindsight relabeling.

File roles (as in brax and JaxGCRL): ``config.py`` (configs and presets), ``networks.py`` (modules and
parameters), ``losses.py`` (objectives), ``buffer.py`` (replay and relabeling), ``abstract.py`` (abstract
hindsight goals and the in-batch negatives they satisfy), ``agent.py`` (the ``Agent`` that acts), ``trainer.py``
(``make_train(config, goal_space=None) -> (init, update)``), ``evaluate.py`` (goal success on fresh episodes, on
the trainer's networks), ``run.py`` (the loop around training: progress, checkpoints, resume, and the CLI that
``python -m learn.crl.train`` and ``python -m learn.crl`` start), ``sharding.py`` (data parallel).
"""

from learn.crl.agent import Agent
from learn.crl.config import PRESET_BUDGETS, PRESET_NAMES, CRLConfig, LossConfig, NetworkConfig, OptimConfig, preset
from learn.crl.evaluate import make_evaluate, random_success
from learn.crl.trainer import Trainer, TrainState, env_steps, make_train

__all__ = [
    "PRESET_BUDGETS", "PRESET_NAMES", "Agent", "CRLConfig", "LossConfig", "NetworkConfig", "OptimConfig", "TrainState",
    "Trainer", "env_steps", "make_evaluate", "make_train", "preset", "random_success",
]  # fmt: skip
