"""The maze renderer as NVIDIA Warp kernels, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per (env, group of four pixel columns): the exact DDA and the marker test run once per column
(``cast_column``), then where the wall, the marker and the ceiling meet is found once per column from the
per-row tables (``column_rows``: ``d_row`` is symmetric about the horizon and monotone on each side, so each
of them covers a contiguous run of rows), and a loop over the rows does only integer compares, plus the
floor cast for floor pixels (``scene.py``). The arithmetic mirrors ``reference.py`` step for step, so the two
agree to float rounding; which rows are wall, marker, ceiling or floor is the reference's own per-pixel
comparisons, only counted per column.

Two kernels share that code:

- ``render_kernel`` renders ``N`` poses (``reset``, ``sample_states``, tests);
- ``step_kernel`` renders what an env step needs, per env: the stepped pose into ``final_obs`` and, where
  that env's episode goes on, also into ``obs``; only where it is done, the next episode's start into
  ``obs`` and its goal into ``goal`` (an in-out buffer: the other envs' goal images stay in place). The
  pure-JAX reference can only skip resets for the whole batch (``reference.render_step``).

Images are written straight into ``u8[N, S, S, 3]`` buffers, four pixels (12 bytes) as three ``uint32`` words
(``store_word``, a native store), so XLA does no unpacking pass; this needs ``S % 4 == 0``. The buffers are
4-D as the state holds them: a reshape between the state and the custom call made XLA copy the in-out goal
twice per step. Measured at B = 1024 (one launch, 64x64, under load): one thread per column writing one
``uint32`` per pixel, unpacked by XLA, 16.1 ms; four columns per thread writing the bytes, 12.0 ms; with the
per-column row runs, 10.9 ms. Byte stores measured 1.6x slower than word stores (a byte store may alias
anything, so the compiler reloads after each one); two pixels as three ``uint16`` 1.2x slower than four as
three ``uint32``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import warp as wp

from envs.maze_raster.reference import INF, SEAM_HI, SEAM_LO, TINY, check_pose, pose_trig
from envs.maze_raster.scene import SEAM_SHADE, X_FACE_SHADE, Y_FACE_SHADE, Scene
from envs.raster import is_blocked, pack, ray_setup, store_word
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
INF_WP = wp.constant(INF)
SEAM_LO_WP = wp.constant(float(SEAM_LO))
SEAM_HI_WP = wp.constant(float(SEAM_HI))
SEAM_SHADE_WP = wp.constant(SEAM_SHADE)
X_SHADE_WP = wp.constant(X_FACE_SHADE)
Y_SHADE_WP = wp.constant(Y_FACE_SHADE)


@wp.func
def cast_column(
    walls: wp.array2d(dtype=wp.int32),
    face_rgb: wp.array2d(dtype=wp.float32),
    markers: wp.array2d(dtype=wp.float32),
    marker_rgb: wp.array2d(dtype=wp.float32),
    cam_x: wp.array(dtype=wp.float32),
    fog: float,
    radius: float,
    px: float,
    py: float,
    cs: float,
    sn: float,
    j: int,
):
    """Column ``j``'s ray: ``(rdx, rdy, depth, wall, mark_t, mark)``, ``mark_t = INF`` with no marker in
    front of the wall; ``wall`` and ``mark`` are packed ``r + 256 g + 65536 b``."""
    height = walls.shape[0]
    width = walls.shape[1]
    cx = cam_x[j]
    rdx = cs - sn * cx
    rdy = sn + cs * cx
    col, row, step_x, up_x, step_y, up_y, move_x, move_y = ray_setup(px, py, rdx, rdy, TINY_WP)
    inv_x = float(1.0)
    if move_x:
        inv_x = 1.0 / rdx
    inv_y = float(1.0)
    if move_y:
        inv_y = 1.0 / rdy
    depth = float(0.0)
    side = int(0)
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
    face_k = int(0)
    u = float(0.0)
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
    seam = float(1.0)
    if u < SEAM_LO_WP or u > SEAM_HI_WP:
        seam = float(SEAM_SHADE_WP)
    shade = side_shade * seam / (1.0 + fog * depth)
    face = cell * 4 + face_k
    wall = pack(face_rgb[face, 0] * shade, face_rgb[face, 1] * shade, face_rgb[face, 2] * shade)

    # Nearest marker pillar in front of the wall.
    best_t = float(INF_WP)
    best = int(-1)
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
        best_t = float(INF_WP)
    return rdx, rdy, depth, wall, best_t, mark


@wp.func
def column_rows(
    d_row: wp.array(dtype=wp.float32),
    marker_lo: wp.array(dtype=wp.float32),
    size: int,
    depth: float,
    mark_t: float,
):
    """Where a column's wall and marker are: ``(wall_lo, wall_hi, mark_lo, mark_hi)``, rows ``[lo, hi)``.

    Row ``r`` sees the wall iff ``depth < d_row[r]``; ``d_row`` is symmetric about the horizon and decreases
    away from it, so those rows are ``[half - k, half + k)``. Bottom row ``r`` sees the marker iff
    ``marker_lo[r] <= mark_t <= d_row[r]``: a run of rows too, both tables decreasing down the image.
    """
    half = size // 2
    k = int(0)
    while k < half and depth < d_row[half + k]:
        k += 1
    mark_lo = int(size)
    mark_hi = int(size)
    if mark_t < INF_WP:
        mark_hi = half
        while mark_hi < size and mark_t <= d_row[mark_hi]:
            mark_hi += 1
        mark_lo = mark_hi
        while mark_lo > half and marker_lo[mark_lo - 1] <= mark_t:
            mark_lo -= 1
    return half - k, half + k, mark_lo, mark_hi


@wp.func
def bottom_pixel(
    floor_px: wp.array(dtype=wp.uint32),
    height: int,
    width: int,
    px: float,
    py: float,
    r: int,
    d: float,
    floor_row: int,
    rdx: float,
    rdy: float,
    wall: wp.uint32,
    mark: wp.uint32,
    wall_hi: int,
    mark_lo: int,
    mark_hi: int,
):
    """Bottom-half pixel of row ``r`` (``d = d_row[r]``): the marker, the wall or the floor cast."""
    if r >= mark_lo and r < mark_hi:
        return mark
    if r < wall_hi:
        return wall
    fx = px + rdx * d
    fy = py + rdy * d
    # Truncation differs from floor only below 0, where both clamp to 0.
    fcell = wp.clamp(int(fy), 0, height - 1) * width + wp.clamp(int(fx), 0, width - 1)
    return floor_px[floor_row + fcell]


@wp.func
def render_quad(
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
    q: int,
    size: int,
    out: wp.array4d(dtype=wp.uint8),
    e: int,
    copy: wp.array4d(dtype=wp.uint8),
    to_copy: bool,
):
    """Columns ``4q .. 4q + 3`` of image ``e`` into ``out`` (and into ``copy`` when ``to_copy``), both the
    bytes of ``u8[N, S, S, 3]``: three ``uint32`` words per row."""
    j = 4 * q
    x0, y0, d0, w0, t0, m0 = cast_column(walls, face_rgb, markers, marker_rgb, cam_x, fog, radius, px, py, cs, sn, j)
    x1, y1, d1, w1, t1, m1 = cast_column(
        walls, face_rgb, markers, marker_rgb, cam_x, fog, radius, px, py, cs, sn, j + 1
    )
    x2, y2, d2, w2, t2, m2 = cast_column(
        walls, face_rgb, markers, marker_rgb, cam_x, fog, radius, px, py, cs, sn, j + 2
    )
    x3, y3, d3, w3, t3, m3 = cast_column(
        walls, face_rgb, markers, marker_rgb, cam_x, fog, radius, px, py, cs, sn, j + 3
    )
    a0, b0, lo0, hi0 = column_rows(d_row, marker_lo, size, d0, t0)
    a1, b1, lo1, hi1 = column_rows(d_row, marker_lo, size, d1, t1)
    a2, b2, lo2, hi2 = column_rows(d_row, marker_lo, size, d2, t2)
    a3, b3, lo3, hi3 = column_rows(d_row, marker_lo, size, d3, t3)
    height = walls.shape[0]
    width = walls.shape[1]
    half = size // 2
    row_words = 3 * size // 4
    idx = e * size * row_words + 3 * q
    for r in range(size):
        p0 = wp.uint32(0)
        p1 = wp.uint32(0)
        p2 = wp.uint32(0)
        p3 = wp.uint32(0)
        if r < half:  # the wall or the ceiling
            c = ceil_px[r]
            p0 = wp.where(r >= a0, w0, c)
            p1 = wp.where(r >= a1, w1, c)
            p2 = wp.where(r >= a2, w2, c)
            p3 = wp.where(r >= a3, w3, c)
        else:
            d = d_row[r]
            f = (r - half) * height * width
            p0 = bottom_pixel(floor_px, height, width, px, py, r, d, f, x0, y0, w0, m0, b0, lo0, hi0)
            p1 = bottom_pixel(floor_px, height, width, px, py, r, d, f, x1, y1, w1, m1, b1, lo1, hi1)
            p2 = bottom_pixel(floor_px, height, width, px, py, r, d, f, x2, y2, w2, m2, b2, lo2, hi2)
            p3 = bottom_pixel(floor_px, height, width, px, py, r, d, f, x3, y3, w3, m3, b3, lo3, hi3)
        # Little-endian bytes r0 g0 b0 r1 | g1 b1 r2 g2 | b2 r3 g3 b3.
        v0 = p0 | (p1 << wp.uint32(24))
        v1 = (p1 >> wp.uint32(8)) | (p2 << wp.uint32(16))
        v2 = (p2 >> wp.uint32(16)) | (p3 << wp.uint32(8))
        store_word(out, idx, v0)
        store_word(out, idx + 1, v1)
        store_word(out, idx + 2, v2)
        if to_copy:
            store_word(copy, idx, v0)
            store_word(copy, idx + 1, v1)
            store_word(copy, idx + 2, v2)
        idx += row_words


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
    image: wp.array4d(dtype=wp.uint8),
):
    env, q = wp.tid()
    render_quad(
        walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px, fog, radius,
        trig[env, 0], trig[env, 1], trig[env, 2], trig[env, 3], q, size, image, env, image, False,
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
    goal_obs: wp.array4d(dtype=wp.uint8),
    obs: wp.array4d(dtype=wp.uint8),
    final_obs: wp.array4d(dtype=wp.uint8),
):
    env, q = wp.tid()
    is_done = done[env] != 0
    render_quad(
        walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px, fog, radius,
        trig[env, 0], trig[env, 1], trig[env, 2], trig[env, 3], q, size, final_obs, env, obs, not is_done,
    )  # fmt: skip
    if is_done:
        render_quad(
            walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px, fog, radius,
            start[env, 0], start[env, 1], start[env, 2], start[env, 3], q, size, obs, env, obs, False,
        )  # fmt: skip
        render_quad(
            walls, face_rgb, floor_px, markers, marker_rgb, cam_x, d_row, marker_lo, ceil_px, fog, radius,
            goal[env, 0], goal[env, 1], goal[env, 2], goal[env, 3], q, size, goal_obs, env, goal_obs, False,
        )  # fmt: skip


@functools.cache
def _render_call():
    init_warp()
    return wp.jax_kernel(render_kernel, num_outputs=1)


@functools.cache
def _step_call():
    init_warp()
    return wp.jax_kernel(step_kernel, num_outputs=3, in_out_argnames=["goal_obs"])


def _scene_args(scene: Scene) -> tuple:
    size = scene.image_size
    if size % 4:
        raise ValueError(f"the Warp renderer needs an image size that is a multiple of 4, got {size}")
    if not np.array_equal(scene.d_row, scene.d_row[::-1]):
        raise ValueError("the Warp renderer needs d_row symmetric about the horizon (scene.build_scene's)")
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


def render(scene: Scene, pose: jax.Array) -> jax.Array:
    """First-person images ``u8[N, H, W, 3]`` at ``pose: f32[N, 3]`` ``(x, y, heading)``; one launch
    ``(N, W / 4)``."""
    check_pose(pose)
    size = scene.image_size
    n = pose.shape[0]
    (image,) = _render_call()(
        *_scene_args(scene),
        pose_trig(pose),
        size,
        launch_dims=(n, size // 4),
        output_dims=(n, size, size, 3),
    )
    return image  # u8[N, H, W, 3]


def render_step(scene: Scene, pose, start, goal, done, old_goal):
    """An env step's images from one launch ``(B, W / 4)``: ``(obs, final_obs, goal)``, each ``u8[B, H, W, 3]``.

    ``pose``, ``start``, ``goal``: ``f32[B, 3]`` the stepped pose and the next episode's start and goal poses;
    ``done: bool[B]``; ``old_goal: u8[B, H, W, 3]``. ``final_obs`` is the image at ``pose``; where ``done``,
    ``obs`` and ``goal`` are the images at ``start`` and ``goal``, elsewhere ``final_obs`` and ``old_goal``.
    The kernel writes every image of ``obs`` and ``final_obs``, and of ``goal`` (updated in place from
    ``old_goal``: XLA may copy ``old_goal`` first where it cannot give its buffer up) only the done envs'.
    """
    size = scene.image_size
    n = pose.shape[0]
    goal_obs, obs, final_obs = _step_call()(
        *_scene_args(scene),
        pose_trig(pose),
        pose_trig(start),
        pose_trig(goal),
        done.astype(jnp.int32),
        size,
        old_goal.astype(jnp.uint8),
        launch_dims=(n, size // 4),
        output_dims={"obs": (n, size, size, 3), "final_obs": (n, size, size, 3)},
    )
    return obs, final_obs, goal_obs
