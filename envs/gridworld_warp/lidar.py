"""The GridWorld LiDAR as an NVIDIA Warp kernel, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per (env, ray); each walks the grid by exact DDA (Amanatides & Woo) and exits at the first wall
cell, the grid's edge or ``max_range``. The arithmetic mirrors ``reference.py`` step for step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import warp as wp

from envs.gridworld_warp.reference import TINY, check_lidar_args, ray_directions
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
INF_WP = wp.constant(1.0e30)


@wp.func
def is_blocked(walls: wp.array2d(dtype=wp.int32), row: int, col: int) -> bool:
    if row < 0 or row >= walls.shape[0] or col < 0 or col >= walls.shape[1]:
        return True
    return walls[row, col] != 0


@wp.kernel
def lidar_kernel(
    walls: wp.array2d(dtype=wp.int32),
    pos: wp.array2d(dtype=wp.float32),
    dir_x: wp.array2d(dtype=wp.float32),
    dir_y: wp.array2d(dtype=wp.float32),
    max_range: wp.float32,
    dist: wp.array2d(dtype=wp.float32),
):
    env, k = wp.tid()
    px = pos[env, 0]
    py = pos[env, 1]
    dx = dir_x[env, k]
    dy = dir_y[env, k]
    col = int(wp.floor(px))
    row = int(wp.floor(py))
    if is_blocked(walls, row, col):
        dist[env, k] = 0.0
        return
    step_x = -1
    up_x = 0
    if dx > 0.0:
        step_x = 1
        up_x = 1
    step_y = -1
    up_y = 0
    if dy > 0.0:
        step_y = 1
        up_y = 1
    max_steps = walls.shape[0] + walls.shape[1] + 2
    result = float(max_range)
    for _it in range(max_steps):
        tx = float(INF_WP)
        ty = float(INF_WP)
        if wp.abs(dx) > TINY_WP:
            tx = (float(col + up_x) - px) / dx
        if wp.abs(dy) > TINY_WP:
            ty = (float(row + up_y) - py) / dy
        t = ty
        if tx < ty:
            t = tx
            col = col + step_x
        else:
            row = row + step_y
        if t >= max_range:
            result = max_range
            break
        if is_blocked(walls, row, col):
            result = t
            break
    dist[env, k] = result


@functools.cache
def _lidar_call():
    init_warp()
    return wp.jax_kernel(lidar_kernel, num_outputs=1)


def lidar(walls: jax.Array, pos: jax.Array, heading: jax.Array, num_rays: int, max_range: float) -> jax.Array:
    """LiDAR distances ``f32[B, num_rays]`` for ``walls: bool[H, W]``, ``pos: f32[B, 2]``, ``heading: f32[B]``.

    ``num_rays`` and ``max_range`` are static. Works eagerly and inside ``jax.jit``; one kernel launch over
    ``(B, num_rays)``.
    """
    check_lidar_args(walls, pos, heading, num_rays, max_range)
    dx, dy = ray_directions(heading, num_rays)  # f32[B, R] each
    shape = (pos.shape[0], num_rays)
    (dist,) = _lidar_call()(
        jnp.asarray(walls).astype(jnp.int32),
        pos.astype(jnp.float32),
        dx,
        dy,
        float(max_range),
        launch_dims=shape,
        output_dims=shape,
    )
    return dist  # f32[B, R]
