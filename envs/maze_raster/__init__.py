"""A Memory-Maze-like 3-D maze of rooms and corridors seen as 64x64 RGB first-person images (Warp)."""

from envs.maze_raster.env import ACTION_NAMES, Maze, MazeConfig, MazeState
from envs.maze_raster.layouts import MazeLayout, generate_layout, make_layout, parse_layout
from envs.maze_raster.strip import save_frame_strip

__all__ = [
    "ACTION_NAMES",
    "Maze",
    "MazeConfig",
    "MazeLayout",
    "MazeState",
    "generate_layout",
    "make_layout",
    "parse_layout",
    "save_frame_strip",
]
