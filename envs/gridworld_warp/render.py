"""The GridWorld LiDAR as NVIDIA Warp kernels, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per env, looping over the rays; each ray walks the grid by exact DDA (Amanatides & Woo) and exits
at the first wall cell, the grid's edge or ``max_range`` (``cast_ray``). The arithmetic mirrors ``reference.py``
step for step (the boundary distance of the axis that did not step is kept, not recomputed: the same division
of the same numbers).

Two kernels share the ray code:

- ``lidar_kernel`` reads ``N`` positions with per-position ray directions (``lidar``);
- ``step_kernel`` reads what an env step needs, per env, with the rays of heading 0 shared by all envs: the
  stepped position into ``final_obs`` and ``obs``; only where the episode is done, the next episode's start
  into ``obs`` and its goal into ``goal`` (an in-out buffer: the other envs' goals stay in place).
  Observations are distances divided by ``max_range``, as ``GridWorld.observe``.

Measured at B = 4096 (32 rays, 4 % of the envs done, under load): one thread per (env, ray) 5.4 ms, one per
env 4.2 ms; four rays of a thread stepped in lockstep (for more independent divisions in flight) gained
nothing more, nor did a branch-free step (2x slower).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import warp as wp

from envs.gridworld_warp.reference import TINY, check_lidar_args, ray_directions
from envs.raster import is_blocked, ray_setup
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
INF_WP = wp.constant(1.0e30)


@wp.func
def cast_ray(walls: wp.array2d(dtype=wp.int32), px: float, py: float, dx: float, dy: float, max_range: float):
    """Distance from ``(px, py)`` along ``(dx, dy)`` to the first wall cell or the grid's edge, at most
    ``max_range``; 0 from inside a wall or outside the grid."""
    col, row, step_x, up_x, step_y, up_y, move_x, move_y = ray_setup(px, py, dx, dy, TINY_WP)
    if is_blocked(walls, row, col):
        return 0.0
    tx = float(INF_WP)
    ty = float(INF_WP)
    if move_x:
        tx = (float(col + up_x) - px) / dx
    if move_y:
        ty = (float(row + up_y) - py) / dy
    result = float(max_range)
    for _it in range(walls.shape[0] + walls.shape[1] + 2):
        t = ty
        if tx < ty:
            t = tx
            col = col + step_x
            if move_x:
                tx = (float(col + up_x) - px) / dx
        else:
            row = row + step_y
            if move_y:
                ty = (float(row + up_y) - py) / dy
        if t >= max_range:
            result = max_range
            break
        if is_blocked(walls, row, col):
            result = t
            break
    return result


@wp.kernel
def lidar_kernel(
    walls: wp.array2d(dtype=wp.int32),
    pos: wp.array2d(dtype=wp.float32),
    dir_x: wp.array2d(dtype=wp.float32),
    dir_y: wp.array2d(dtype=wp.float32),
    max_range: wp.float32,
    dist: wp.array2d(dtype=wp.float32),
):
    env = wp.tid()
    px = pos[env, 0]
    py = pos[env, 1]
    for k in range(dist.shape[1]):
        dist[env, k] = cast_ray(walls, px, py, dir_x[env, k], dir_y[env, k], max_range)


@wp.kernel
def step_kernel(
    walls: wp.array2d(dtype=wp.int32),
    pos: wp.array2d(dtype=wp.float32),
    start: wp.array2d(dtype=wp.float32),
    goal: wp.array2d(dtype=wp.float32),
    done: wp.array(dtype=wp.int32),
    dir_x: wp.array(dtype=wp.float32),
    dir_y: wp.array(dtype=wp.float32),
    max_range: wp.float32,
    inv_range: wp.float32,
    goal_obs: wp.array2d(dtype=wp.float32),
    obs: wp.array2d(dtype=wp.float32),
    final_obs: wp.array2d(dtype=wp.float32),
):
    env = wp.tid()
    px = pos[env, 0]
    py = pos[env, 1]
    for k in range(dir_x.shape[0]):
        reached = cast_ray(walls, px, py, dir_x[k], dir_y[k], max_range) * inv_range
        final_obs[env, k] = reached
        obs[env, k] = reached
    if done[env] != 0:
        sx = start[env, 0]
        sy = start[env, 1]
        gx = goal[env, 0]
        gy = goal[env, 1]
        for k in range(dir_x.shape[0]):
            obs[env, k] = cast_ray(walls, sx, sy, dir_x[k], dir_y[k], max_range) * inv_range
            goal_obs[env, k] = cast_ray(walls, gx, gy, dir_x[k], dir_y[k], max_range) * inv_range


@functools.cache
def _lidar_call():
    init_warp()
    return wp.jax_kernel(lidar_kernel, num_outputs=1)


@functools.cache
def _step_call():
    init_warp()
    return wp.jax_kernel(step_kernel, num_outputs=3, in_out_argnames=["goal_obs"])


def lidar(walls: jax.Array, pos: jax.Array, heading: jax.Array, num_rays: int, max_range: float) -> jax.Array:
    """LiDAR distances ``f32[B, num_rays]`` for ``walls: bool[H, W]``, ``pos: f32[B, 2]``, ``heading: f32[B]``.

    ``num_rays`` and ``max_range`` are static. Works eagerly and inside ``jax.jit``; one kernel launch over ``B``.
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
        launch_dims=(pos.shape[0],),
        output_dims=shape,
    )
    return dist  # f32[B, R]


def observe_step(walls, pos, start, goal, done, old_goal, num_rays: int, max_range: float):
    """An env step's observations (distances / ``max_range``, heading 0) from one launch over ``B``:
    ``(obs, final_obs, goal)``, each ``f32[B, num_rays]``.

    ``pos``, ``start``, ``goal``: ``f32[B, 2]`` the stepped position and the next episode's start and goal;
    ``done: bool[B]``; ``old_goal: f32[B, num_rays]``. ``final_obs`` is read at ``pos``; where ``done``, ``obs``
    and ``goal`` are read at ``start`` and ``goal``, elsewhere they are ``final_obs`` and ``old_goal`` (the
    kernel updates ``old_goal``'s buffer in place where it can: XLA copies it first where it cannot).
    """
    n = pos.shape[0]
    dx, dy = ray_directions(jnp.zeros(1, jnp.float32), num_rays)  # f32[1, R] each: shared by every env
    shape = (n, num_rays)
    goal_obs, obs, final_obs = _step_call()(
        jnp.asarray(walls).astype(jnp.int32),
        pos.astype(jnp.float32),
        start.astype(jnp.float32),
        goal.astype(jnp.float32),
        done.astype(jnp.int32),
        dx[0],
        dy[0],
        float(max_range),
        float(np.float32(1.0) / np.float32(max_range)),  # XLA computes observe's dist / max_range as this product
        old_goal.astype(jnp.float32),
        launch_dims=(n,),
        output_dims={"obs": shape, "final_obs": shape},
    )
    return obs, final_obs, goal_obs
