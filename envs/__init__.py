"""Batched, jit-able environments behind one contract (DESIGN.md): ``envs.make(name, num_envs, **config)``."""

from __future__ import annotations

import dataclasses
import importlib

from envs.core import BoxActions, DiscreteActions, EnvSpec, NovelReward

# name -> (module, env class, config class); modules are imported on first use.
REGISTRY: dict[str, tuple[str, str, str]] = {
    "gridworld": ("envs.gridworld_warp", "GridWorld", "GridWorldConfig"),
    "maze": ("envs.maze_raster", "Maze", "MazeConfig"),
    "fetchpush": ("envs.fetchpush_brax", "FetchPush", "FetchPushConfig"),
}


def make(name: str, num_envs: int = 1, **config):
    """Build the env ``name`` with a batch of ``num_envs``; ``config`` are fields of its config dataclass.

    Raises ``ValueError`` for an unknown name or config field (listing the valid ones) and for a bad value.
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid choices: {', '.join(map(repr, REGISTRY))}")
    module_name, env_cls, config_cls = REGISTRY[name]
    module = importlib.import_module(module_name)
    config_type = getattr(module, config_cls)
    fields = [f.name for f in dataclasses.fields(config_type)]
    unknown = sorted(set(config) - set(fields))
    if unknown:
        raise ValueError(f"unknown config for {name!r}: {unknown}; valid fields: {fields}")
    return getattr(module, env_cls)(num_envs, config_type(**config))


__all__ = ["BoxActions", "DiscreteActions", "EnvSpec", "NovelReward", "REGISTRY", "make"]
