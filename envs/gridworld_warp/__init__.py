"""2-D multi-room GridWorld with egocentric LiDAR rays computed by a Warp kernel."""

from envs.gridworld_warp.env import GridWorld, GridWorldConfig, GridWorldState
from envs.gridworld_warp.lidar import lidar
from envs.gridworld_warp.maps import Layout, make_layout, parse_layout

__all__ = ["GridWorld", "GridWorldConfig", "GridWorldState", "Layout", "lidar", "make_layout", "parse_layout"]
