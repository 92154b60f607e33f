"""The maze renderer as NVIDIA Warp kernels, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per (env, pixel column): the exact DDA and the marker test run once per column, then a loop over
the column's rows does only compares against the per-row tables and the floor cast (``scene.py``). The
arithmetic mirrors ``reference.py`` step for step, so the two agree to float rounding.

Two kernels share that column code:

- ``render_kernel`` renders ``N`` poses (``reset``, ``sample_states``, tests);
- ``step_kernel`` renders what an env step needs, per env: the stepped pose (``final_obs``), and only where
  that env's episode is done the next episode's start and goal. The pure-JAX reference can only skip
  resets for the whole batch (``reference.render_step``).

Pixels are written packed, one ``uint32`` ``r + 256 g + 65536 b`` each, into flat ``u32[N * H * W]`` buffers
and unpacked to ``u8[N, H, W, 3]`` by a bitcast and a slice: three byte stores per pixel measured 1.6x
slower here (a byte store may alias anything, so the compiler reloads after each one).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import warp as wp

from envs.maze_raster.reference import INF, SEAM_HI, SEAM_LO, TINY, check_pose, pose_trig
from envs.maze_raster.scene import SEAM_SHADE, X_FACE_SHADE, Y_FACE_SHADE, Scene
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
INF_WP = wp.constant(INF)
SEAM_LO_WP = wp.constant(float(SEAM_LO))
SEAM_HI_WP = wp.constant(float(SEAM_HI))
SEAM_SHADE_WP = wp.constant(SEAM_SHADE)
X_SHADE_WP = wp.constant(X_FACE_SHADE)
Y_SHADE_WP = wp.constant(Y_FACE_SHADE)


@wp.func
def is_blocked(walls: wp.array2d(dtype=wp.int32), row: int, col: int) -> bool:
    if row < 0 or row >= walls.shape[0] or col < 0 or col >= walls.shape[1]:
        return True
    return walls[row, col] != 0


@wp.func
def pack(r: float, g: float, b: float) -> wp.uint32:
    # r, g, b >= 0 here (colours times shades), so truncation is the reference's floor.
    return wp.uint32(int(r) + int(g) * 256 + int(b) * 65536)


@wp.func
def render_column(
    walls: wp.array2d(dtype=wp.int32),
    face_rgb: wp.array2d(dtype=wp.float32),
    floor_px: wp.array(dtype=wp.uint32),
    markers: wp.array2d(dtype=wp.float32),
    marker_rgb: wp.array2d(dtype=wp.float32),
    cam_x: wp.array(dtype=wp.float32),
    d_row: wp.array(dtype=wp.float32),
    marker_lo: wp.array(dtype=wp.float32),
    ceil_px: wp.array(dtype=wp.uint32),
    fog: float,
    radius: float,
    px: float,
    py: float,
    cs: float,
    sn: float,
    j: int,
    size: int,
    out: wp.array(dtype=wp.uint32),
    e: int,
):
    height = walls.shape[0]
    width = walls.shape[1]
    cx = cam_x[j]
    rdx = cs - sn * cx
    rdy = sn + cs * cx
    col = int(wp.floor(px))
    row = int(wp.floor(py))
    step_x = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    up_x = int(0)  # noqa: UP018 (a dynamic Warp variable)
    if rdx > 0.0:
        step_x = 1
        up_x = 1
    step_y = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    up_y = int(0)  # noqa: UP018 (a dynamic Warp variable)
    if rdy > 0.0:
        step_y = 1
        up_y = 1
    move_x = wp.abs(rdx) > TINY_WP
    move_y = wp.abs(rdy) > TINY_WP
    inv_x = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    if move_x:
        inv_x = 1.0 / rdx
    inv_y = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    if move_y:
        inv_y = 1.0 / rdy
    depth = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    side = int(0)  # noqa: UP018 (a dynamic Warp variable)
    if not is_blocked(walls, row, col):
        for _it in range(height + width + 2):
            tx = float(INF_WP)
            ty = float(INF_WP)
            if move_x:
                tx = (float(col + up_x) - px) * inv_x
            if move_y:
                ty = (float(row + up_y) - py) * inv_y
            if tx < ty:
                depth = tx
                col = col + step_x
                side = 0
            else:
                depth = ty
                row = row + step_y
                side = 1
            if is_blocked(walls, row, col):
                break
    cell = wp.clamp(row, 0, height - 1) * width + wp.clamp(col, 0, width - 1)
    face_k = int(0)  # noqa: UP018 (a dynamic Warp variable)
    u = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    side_shade = float(X_SHADE_WP)
    if side == 0:
        if up_x == 0:
            face_k = 1
        u = py + depth * rdy
    else:
        face_k = 2
        if up_y == 0:
            face_k = 3
        u = px + depth * rdx
        side_shade = float(Y_SHADE_WP)
    u = u - wp.floor(u)
    seam = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    if u < SEAM_LO_WP or u > SEAM_HI_WP:
        seam = float(SEAM_SHADE_WP)
    shade = side_shade * seam / (1.0 + fog * depth)
    face = cell * 4 + face_k
    wall = pack(face_rgb[face, 0] * shade, face_rgb[face, 1] * shade, face_rgb[face, 2] * shade)

    # Nearest marker pillar in front of the wall.
    best_t = float(INF_WP)
    best = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    a = rdx * rdx + rdy * rdy
    for m in range(markers.shape[0]):
        ox = px - markers[m, 0]
        oy = py - markers[m, 1]
        b = ox * rdx + oy * rdy
        c = ox * ox + oy * oy - radius * radius
        disc = b * b - a * c
        if disc >= 0.0 and c > 0.0:
            t = (-b - wp.sqrt(disc)) / a
            if t > 0.0 and t < best_t:
                best_t = t
                best = m
    mark = wp.uint32(0)
    if best >= 0 and best_t < depth:
        m_shade = 1.0 / (1.0 + fog * best_t)
        mark = pack(
            marker_rgb[best, 0] * m_shade, marker_rgb[best, 1] * m_shade, marker_rgb[best, 2] * m_shade
        )
    else:
        best = -1

    half = size // 2
    cells = height * width
    idx = e * size * size + j  # pixel (row 0, column j) of image e
    for r in range(half):
        if depth < d_row[r]:
            out[idx] = wall
        else:
            out[idx] = ceil_px[r]
        idx += size
    for r in range(half, size):
        d = d_row[r]
        if best >= 0 and marker_lo[r] <= best_t and best_t <= d:
            out[idx] = mark
        elif depth < d:
            out[idx] = wall
        else:
            fx = px + rdx * d
            fy = py + rdy * d
            # Truncation differs from floor only below 0, where both clamp to 0.
            fcell = wp.clamp(int(fy), 0, height - 1) * width + wp.clamp(int(fx), 0, width - 1)
            out[idx] = floor_px[(r - half) * cells + fcell]
        idx += size


@wp.kernel
def render_kernel(
    walls: wp.array2d(dtype=wp.int32),
    face_rgb: wp.array2d(dtype=wp.float32),
    floor_px: wp.array(dtype=wp.uint32),
    markers: wp.array2d(dtype=wp.float32),
    marker_rgb: wp.array2d(dtype=wp.float32),
    cam_x: wp.array(dtype=wp.float32),
    d_row: wp.array(dtype=wp.float32),
    marker_lo: wp.array(dtype=wp.float32),
    ceil_px: wp.array(dtype=wp.uint32),
    fog: wp.float32,
    radius: wp.float32,
    trig: wp.array2d(dtype=wp.float32),
    size: wp.int32,
    image: wp.array(dtype=wp.uint32),
):
    env, j = wp.tid()
    render_column(
        walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px,
        fog, radius, trig[env, 0], trig[env, 1], trig[env, 2], trig[env, 3], j, size, image, env,
    )  # fmt: skip


@wp.kernel
def step_kernel(
    walls: wp.array2d(dtype=wp.int32),
    face_rgb: wp.array2d(dtype=wp.float32),
    floor_px: wp.array(dtype=wp.uint32),
    markers: wp.array2d(dtype=wp.float32),
    marker_rgb: wp.array2d(dtype=wp.float32),
    cam_x: wp.array(dtype=wp.float32),
    d_row: wp.array(dtype=wp.float32),
    marker_lo: wp.array(dtype=wp.float32),
    ceil_px: wp.array(dtype=wp.uint32),
    fog: wp.float32,
    radius: wp.float32,
    trig: wp.array2d(dtype=wp.float32),
    start: wp.array2d(dtype=wp.float32),
    goal: wp.array2d(dtype=wp.float32),
    done: wp.array(dtype=wp.int32),
    size: wp.int32,
    obs: wp.array(dtype=wp.uint32),
    final_obs: wp.array(dtype=wp.uint32),
    goal_obs: wp.array(dtype=wp.uint32),
):
    env, j = wp.tid()
    is_done = done[env] != 0
    render_column(
        walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px,
        fog, radius, trig[env, 0], trig[env, 1], trig[env, 2], trig[env, 3], j, size, final_obs, env,
    )  # fmt: skip
    if is_done:
        render_column(
            walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px,
            fog, radius, start[env, 0], start[env, 1], start[env, 2], start[env, 3], j, size, obs, env,
        )  # fmt: skip
        render_column(
            walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px,
            fog, radius, goal[env, 0], goal[env, 1], goal[env, 2], goal[env, 3], j, size, goal_obs, env,
        )  # fmt: skip


@functools.cache
def _render_call():
    init_warp()
    return wp.jax_kernel(render_kernel, num_outputs=1)


@functools.cache
def _step_call():
    init_warp()
    return wp.jax_kernel(step_kernel, num_outputs=3)


def _scene_args(scene: Scene) -> tuple:
    return (
        jnp.asarray(scene.walls),
        jnp.asarray(scene.face_rgb),
        jnp.asarray(scene.floor_px),
        jnp.asarray(scene.markers),
        jnp.asarray(scene.marker_rgb),
        jnp.asarray(scene.cam_x),
        jnp.asarray(scene.d_row),
        jnp.asarray(scene.marker_lo),
        jnp.asarray(scene.ceil_px),
        float(scene.fog),
        float(scene.marker_radius),
    )


def unpack(pixels: jax.Array, n: int, size: int) -> jax.Array:
    """``u8[n, size, size, 3]`` from packed pixels ``u32[n * size * size]`` (``r + 256 g + 65536 b``)."""
    return jax.lax.bitcast_convert_type(pixels.reshape(n, size, size), jnp.uint8)[..., :3]


def render(scene: Scene, pose: jax.Array) -> jax.Array:
    """First-person images ``u8[N, H, W, 3]`` at ``pose: f32[N, 3]`` ``(x, y, heading)``; one launch
    ``(N, W)``."""
    check_pose(pose)
    size = scene.image_size
    n = pose.shape[0]
    (image,) = _render_call()(
        *_scene_args(scene), pose_trig(pose), size, launch_dims=(n, size), output_dims=(n * size * size,)
    )
    return unpack(image, n, size)  # u8[N, H, W, 3]


def render_step(scene: Scene, pose, start, goal, done, old_goal):
    """An env step's images from one launch ``(B, W)``: ``(obs, final_obs, goal)``, each ``u8[B, H, W, 3]``.

    ``pose``, ``start``, ``goal``: ``f32[B, 3]`` the stepped pose and the next episode's start and goal poses;
    ``done: bool[B]``; ``old_goal: u8[B, H, W, 3]``. ``final_obs`` is the image at ``pose``; where ``done``,
    ``obs`` and ``goal`` are the images at ``start`` and ``goal``, elsewhere ``final_obs`` and ``old_goal``.
    The kernel renders the start and goal images of done envs only; the other envs' parts of those two
    buffers are left unwritten and never selected (``jnp.where`` with ``final_obs`` and ``old_goal``, fused
    by XLA with the unpacking), so nothing unwritten escapes.
    """
    size = scene.image_size
    n = pose.shape[0]
    obs, final_obs, goal_obs = _step_call()(
        *_scene_args(scene),
        pose_trig(pose),
        pose_trig(start),
        pose_trig(goal),
        done.astype(jnp.int32),
        size,
        launch_dims=(n, size),
        output_dims=(n * size * size,),
    )
    # obs and goal_obs hold only the done envs' new images; the rest is never written and never selected.
    mask = done[:, None, None, None]
    final_img = unpack(final_obs, n, size)
    obs_img = jnp.where(mask, unpack(obs, n, size), final_img)
    goal_img = jnp.where(mask, unpack(goal_obs, n, size), old_goal.astype(jnp.uint8))
    return obs_img, final_img, goal_img
