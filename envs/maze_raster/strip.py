"""A PNG strip of first-person frames along a random trajectory, for looking at the renderer."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def save_frame_strip(
    path, num_frames: int = 12, seed: int = 0, scale: int = 2, frames_per_row: int = 6, env=None, **config
) -> np.ndarray:
    """Save ``num_frames`` frames of one env along a random trajectory as a PNG grid, returned as
    ``u8[h, w, 3]``.

    The first tile is the episode's goal image (framed in white), then the frames after each random action
    (biased towards moving forward so the trajectory travels). ``env`` is a single-env ``Maze``; by default
    one is built from ``config`` (fields of ``MazeConfig``). Tiles are scaled up ``scale`` times (nearest).
    """
    from PIL import Image

    from envs.maze_raster.env import Maze, MazeConfig

    if env is None:
        env = Maze(1, MazeConfig(**config))
    key = jax.random.key(seed)
    k_reset, k_act = jax.random.split(key)
    state = env.reset(k_reset)
    # Forward-ish random actions: forward, forward-left, forward-right most of the time.
    probs = jnp.asarray([0.05, 0.45, 0.1, 0.1, 0.15, 0.15])
    actions = jax.random.choice(k_act, 6, (num_frames - 1, env.num_envs), p=probs).astype(jnp.int32)
    step = jax.jit(env.step)
    goal = np.asarray(state.goal[0])  # u8[S, S, 3]
    frames = [
        np.pad(goal[2:-2, 2:-2], ((2, 2), (2, 2), (0, 0)), constant_values=255),
        np.asarray(state.obs[0]),
    ]
    for a in actions:
        state = step(state, a)
        frames.append(np.asarray(state.obs[0]))
    frames = frames[:num_frames]
    size = frames[0].shape[0]
    rows = -(-len(frames) // frames_per_row)
    grid = np.zeros((rows * size, frames_per_row * size, 3), np.uint8)  # u8[rows * S, cols * S, 3]
    for i, frame in enumerate(frames):
        r, c = divmod(i, frames_per_row)
        grid[r * size : (r + 1) * size, c * size : (c + 1) * size] = frame
    grid = grid.repeat(scale, axis=0).repeat(scale, axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(grid).save(path)
    return grid
