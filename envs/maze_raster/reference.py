"""Pure-``jax.numpy`` reference of the maze renderer: the arithmetic of the Warp kernels in ``render.py``.

Per pixel column (``cast_columns``): an exact DDA (Amanatides & Woo) through the wall grid along
``forward + right * cam_x`` (so the ray parameter is the perpendicular depth: no fish-eye), the face it hits,
where along the face (for the seams), and the nearest marker pillar (ray-circle). Per pixel (``compose``):
only table look-ups and compares against ``scene.d_row`` / ``scene.marker_lo`` plus the floor cast. See
``scene.py`` for the camera model. The two renderers agree to float rounding (tests: within one intensity
level on >= 99.9 % of pixels).

Coordinates: ``(x, y)`` in cell units with ``y`` growing with the row (down the text layout), heading
``h`` in radians with forward ``(cos h, sin h)``; the camera's right is ``(-sin h, cos h)``, so turning left
(towards the left of the image) decreases ``h``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.maze_raster.scene import SEAM_SHADE, SEAM_WIDTH, X_FACE_SHADE, Y_FACE_SHADE, Scene

TINY = 1e-12
"""Ray direction components with a smaller magnitude never cross a boundary on that axis."""
INF = 1.0e30
SEAM_LO = np.float32(SEAM_WIDTH)
SEAM_HI = np.float32(1.0 - SEAM_WIDTH)


class Columns(NamedTuple):
    """What one ray per pixel column sees; every field is ``[N, C]``."""

    rdx: jax.Array  # f32: ray direction (not normalised; forward component 1)
    rdy: jax.Array  # f32
    depth: jax.Array  # f32: perpendicular depth of the wall hit
    face: jax.Array  # int32: (row * Wg + col) * 4 + face of the wall face hit
    red: jax.Array  # bool: the hit cell belongs to the red wall
    wall_rgb: jax.Array  # f32[N, C, 3]: the shaded wall colour, already integer-valued
    marker: jax.Array  # int32: nearest marker hit in front of the wall, -1 for none
    marker_t: jax.Array  # f32: its depth (INF for none)
    marker_rgb: jax.Array  # f32[N, C, 3]: its shaded colour, integer-valued


def pose_trig(pose: jax.Array) -> jax.Array:
    """``f32[N, 4]``: ``(x, y, cos h, sin h)`` from ``pose: f32[N, 3]`` ``(x, y, h)``; for both renderers."""
    pose = pose.astype(jnp.float32)
    return jnp.stack([pose[:, 0], pose[:, 1], jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], axis=1)


def check_pose(pose: jax.Array) -> None:
    """Raise ``ValueError`` unless ``pose`` is ``f32[N, 3]`` with ``N >= 1``."""
    if pose.ndim != 2 or pose.shape[1] != 3 or pose.shape[0] < 1:
        raise ValueError(f"pose must be f32[N, 3] (x, y, heading) with N >= 1, got shape {pose.shape}")


def cast_columns(scene: Scene, trig: jax.Array, cam_x: jax.Array) -> Columns:
    """One ray per column: ``trig: f32[N, 4]`` from :func:`pose_trig`, ``cam_x: f32[C]``."""
    height, width = scene.walls.shape
    flat_walls = jnp.asarray(scene.walls.reshape(-1) != 0)  # bool[Hg * Wg]
    px = jnp.broadcast_to(trig[:, 0:1], (trig.shape[0], cam_x.shape[0]))  # f32[N, C]
    py = jnp.broadcast_to(trig[:, 1:2], px.shape)
    cs, sn = trig[:, 2:3], trig[:, 3:4]  # f32[N, 1]
    cx = cam_x[None, :]  # f32[1, C]
    rdx = cs - sn * cx  # f32[N, C]
    rdy = sn + cs * cx
    col = jnp.floor(px).astype(jnp.int32)  # int32[N, C]
    row = jnp.floor(py).astype(jnp.int32)

    def blocked(row, col):
        inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        cell = jnp.clip(row, 0, height - 1) * width + jnp.clip(col, 0, width - 1)
        return ~inside | flat_walls[cell]

    pos_x, pos_y = rdx > 0, rdy > 0
    step_x = jnp.where(pos_x, 1, -1).astype(jnp.int32)
    step_y = jnp.where(pos_y, 1, -1).astype(jnp.int32)
    move_x = jnp.abs(rdx) > TINY
    move_y = jnp.abs(rdy) > TINY
    inv_x = jnp.float32(1.0) / jnp.where(move_x, rdx, 1.0)
    inv_y = jnp.float32(1.0) / jnp.where(move_y, rdy, 1.0)
    inf = jnp.float32(INF)
    done0 = blocked(row, col)
    zero = jnp.zeros_like(px)

    def cond(carry):
        return (carry[-1] < height + width + 2) & ~jnp.all(carry[2])

    def body(carry):
        row, col, done, t, side, it = carry
        tx = jnp.where(move_x, ((col + pos_x.astype(jnp.int32)).astype(jnp.float32) - px) * inv_x, inf)
        ty = jnp.where(move_y, ((row + pos_y.astype(jnp.int32)).astype(jnp.float32) - py) * inv_y, inf)
        take_x = tx < ty
        new_t = jnp.where(take_x, tx, ty)
        new_col = jnp.where(take_x, col + step_x, col)
        new_row = jnp.where(take_x, row, row + step_y)
        hit = blocked(new_row, new_col)
        keep = done
        return (
            jnp.where(keep, row, new_row),
            jnp.where(keep, col, new_col),
            done | hit,
            jnp.where(keep, t, new_t),
            jnp.where(keep, side, jnp.where(take_x, 0, 1)),
            it + 1,
        )

    side0 = jnp.zeros(px.shape, jnp.int32)
    row, col, _, depth, side, _ = jax.lax.while_loop(cond, body, (row, col, done0, zero, side0, jnp.int32(0)))
    cell = jnp.clip(row, 0, height - 1) * width + jnp.clip(col, 0, width - 1)  # int32[N, C]
    face_k = jnp.where(side == 0, jnp.where(pos_x, 0, 1), jnp.where(pos_y, 2, 3))
    face = cell * 4 + face_k
    u = jnp.where(side == 0, py + depth * rdy, px + depth * rdx)
    u = u - jnp.floor(u)
    seam = jnp.where((u < SEAM_LO) | (u > SEAM_HI), jnp.float32(SEAM_SHADE), jnp.float32(1.0))
    side_shade = jnp.where(side == 0, jnp.float32(X_FACE_SHADE), jnp.float32(Y_FACE_SHADE))
    shade = side_shade * seam / (jnp.float32(1.0) + jnp.float32(scene.fog) * depth)  # f32[N, C]
    wall_rgb = jnp.floor(jnp.asarray(scene.face_rgb)[face] * shade[..., None])  # f32[N, C, 3]

    # Markers: nearest ray-circle hit (strictly nearer wins: the first of equal ones), in front of the wall.
    mx = jnp.asarray(scene.markers[:, 0])[None, None, :]  # f32[1, 1, M]
    my = jnp.asarray(scene.markers[:, 1])[None, None, :]
    ox = px[..., None] - mx  # f32[N, C, M]
    oy = py[..., None] - my
    a = (rdx * rdx + rdy * rdy)[..., None]
    b = ox * rdx[..., None] + oy * rdy[..., None]
    radius = jnp.float32(scene.marker_radius)
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - a * c
    t_m = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
    ok = (disc >= 0) & (c > 0) & (t_m > 0)
    t_m = jnp.where(ok, t_m, inf)
    best = jnp.argmin(t_m, axis=-1).astype(jnp.int32)  # int32[N, C]
    best_t = jnp.min(t_m, axis=-1)  # f32[N, C]
    visible = best_t < depth
    marker = jnp.where(visible, best, -1)
    marker_t = jnp.where(visible, best_t, inf)
    m_shade = jnp.float32(1.0) / (jnp.float32(1.0) + jnp.float32(scene.fog) * best_t)
    marker_rgb = jnp.floor(jnp.asarray(scene.marker_rgb)[best] * m_shade[..., None])  # f32[N, C, 3]
    red = jnp.asarray(scene.red != 0)[cell]
    return Columns(rdx, rdy, depth, face, red, wall_rgb, marker, marker_t, marker_rgb)


def compose(scene: Scene, trig: jax.Array, cols: Columns) -> tuple[jax.Array, jax.Array]:
    """Per-pixel shading of full-width columns: the image ``u8[N, H, W, 3]`` and labels ``int32[N, H, W]``.

    Labels: 0 ceiling, 1 floor, 2 wall, ``3 + m`` marker ``m``.
    """
    size = scene.image_size
    half = size // 2
    height, width = scene.walls.shape
    d_row = jnp.asarray(scene.d_row)  # f32[H]
    depth = cols.depth[:, None, :]  # f32[N, 1, W]
    # Top half: wall or ceiling.
    top_wall = depth < d_row[None, :half, None]  # bool[N, H/2, W]
    ceil = jnp.asarray(scene.ceil_rgb[:half])[None, :, None, :]  # f32[1, H/2, 1, 3]
    top = jnp.where(top_wall[..., None], cols.wall_rgb[:, None], ceil)  # f32[N, H/2, W, 3]
    # Bottom half: marker, wall or floor.
    d_bot = d_row[None, half:, None]  # f32[1, H/2, 1]
    t_m = cols.marker_t[:, None, :]
    on_marker = (
        (cols.marker[:, None, :] >= 0)
        & (jnp.asarray(scene.marker_lo[half:])[None, :, None] <= t_m)
        & (t_m <= d_bot)
    )
    bot_wall = depth < d_bot  # bool[N, H/2, W]
    fx = trig[:, 0, None, None] + cols.rdx[:, None, :] * d_bot  # f32[N, H/2, W]
    fy = trig[:, 1, None, None] + cols.rdy[:, None, :] * d_bot
    cell = jnp.clip(jnp.floor(fy).astype(jnp.int32), 0, height - 1) * width + jnp.clip(
        jnp.floor(fx).astype(jnp.int32), 0, width - 1
    )  # int32[N, H/2, W]
    row_base = (jnp.arange(half, dtype=jnp.int32) * (height * width))[None, :, None]  # int32[1, H/2, 1]
    floor = jnp.asarray(scene.floor_tab)[row_base + cell].astype(jnp.float32)  # f32[N, H/2, W, 3]
    bot = jnp.where(
        on_marker[..., None],
        cols.marker_rgb[:, None],
        jnp.where(bot_wall[..., None], cols.wall_rgb[:, None], floor),
    )  # f32[N, H/2, W, 3]
    image = jnp.concatenate([top, bot], axis=1).astype(jnp.uint8)  # u8[N, H, W, 3]
    labels = jnp.concatenate(
        [
            jnp.where(top_wall, 2, 0),
            jnp.where(on_marker, 3 + cols.marker[:, None, :], jnp.where(bot_wall, 2, 1)),
        ],
        axis=1,
    ).astype(jnp.int32)
    return image, labels


def render_with_labels(scene: Scene, pose: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Images ``u8[N, H, W, 3]`` and labels ``int32[N, H, W]`` (:func:`compose`) at ``pose: f32[N, 3]``."""
    check_pose(pose)
    trig = pose_trig(pose)  # f32[N, 4]
    cols = cast_columns(scene, trig, jnp.asarray(scene.cam_x))
    return compose(scene, trig, cols)


def render(scene: Scene, pose: jax.Array) -> jax.Array:
    """First-person images ``u8[N, H, W, 3]`` at ``pose: f32[N, 3]`` ``(x, y, heading)``."""
    return render_with_labels(scene, pose)[0]


def render_step(scene, pose, start, goal, done, old_goal):
    """The env step's three images in one call, as ``render.render_step`` computes them (see there).

    Renders only the stepped poses when no env is done (``lax.cond``), else all three sets and selects.
    """
    stepped = render(scene, pose)  # u8[B, H, W, 3]

    def with_resets(_):
        fresh = render(scene, jnp.concatenate([start, goal]))  # u8[2B, H, W, 3]
        n = pose.shape[0]
        mask = done[:, None, None, None]
        return jnp.where(mask, fresh[:n], stepped), jnp.where(mask, fresh[n:], old_goal)

    obs, goal_img = jax.lax.cond(jnp.any(done), with_resets, lambda _: (stepped, old_goal), None)
    return obs, stepped, goal_img
