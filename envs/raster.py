"""What the project's Warp raycasters share: packed pixels, the camera plane's pixel offsets, the grid lookup.

- Pixels: ``r + 256 g + 65536 b`` as one ``uint32`` (``pack`` in Warp kernels, ``pack_rgb`` for static tables in
  numpy, ``unpack`` back to ``u8[..., 3]`` in JAX). A kernel that writes four packed pixels' bytes as three words
  (``store_word``) lets XLA skip the unpacking pass, which on the CPU costs more than the render (the maze).
- ``pixel_offsets``: the camera-plane coordinate ``(2 (i + 0.5) / S - 1) tan(fov / 2)`` of each of ``S`` pixel
  columns (or rows), the same for the maze's columns and FetchPush's pixel rays.
- ``is_blocked``: whether a grid cell is a wall (or off the grid), for the two grid raycasters (GridWorld's LiDAR
  and the maze's columns); ``ray_setup``: the start of their grid traversal (DDA) along a ray.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import warp as wp


@wp.func
def pack(r: float, g: float, b: float) -> wp.uint32:
    """One packed pixel; ``r, g, b`` in ``[0, 256)`` (truncation is then the references' floor)."""
    return wp.uint32(int(r) + int(g) * 256 + int(b) * 65536)


@wp.func_native("reinterpret_cast<wp::uint32*>(image.data)[word] = value;")
def store_word(image: wp.array4d(dtype=wp.uint8), word: int, value: wp.uint32): ...


@wp.func
def is_blocked(walls: wp.array2d(dtype=wp.int32), row: int, col: int) -> bool:
    """Whether cell ``(row, col)`` is a wall or lies off the grid."""
    if row < 0 or row >= walls.shape[0] or col < 0 or col >= walls.shape[1]:
        return True
    return walls[row, col] != 0


@wp.func
def ray_setup(px: float, py: float, dx: float, dy: float, tiny: float):
    """The start of a grid traversal (DDA) from ``(px, py)`` along ``(dx, dy)``: the cell ``(col, row)``, the step
    along each axis (``step_x, step_y``: +1 or -1), whether the next boundary is the cell's upper one (``up_x,
    up_y``: 1 or 0), and whether the ray moves along each axis at all (``move_x, move_y``: ``|d| > tiny``)."""
    step_x = int(-1)
    up_x = int(0)
    if dx > 0.0:
        step_x = 1
        up_x = 1
    step_y = int(-1)
    up_y = int(0)
    if dy > 0.0:
        step_y = 1
        up_y = 1
    return int(wp.floor(px)), int(wp.floor(py)), step_x, up_x, step_y, up_y, wp.abs(dx) > tiny, wp.abs(dy) > tiny


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """``u32[...]`` pixels ``r + 256 g + 65536 b`` from ``rgb: [..., 3]`` whole numbers in ``[0, 256)``."""
    rgb = np.asarray(rgb).astype(np.uint32)
    return rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16)


def unpack(pixels: jax.Array, n: int, size: int) -> jax.Array:
    """``u8[n, size, size, 3]`` from packed pixels ``u32[n * size * size]``."""
    return jax.lax.bitcast_convert_type(pixels.reshape(n, size, size), jnp.uint8)[..., :3]


def pixel_offsets(size: int, fov_deg: float) -> np.ndarray:
    """``f64[size]``: ``(2 (i + 0.5) / size - 1) tan(fov / 2)``, the camera-plane offset of each pixel centre."""
    tan_half = math.tan(math.radians(fov_deg) / 2)
    return (2 * (np.arange(size) + 0.5) / size - 1) * tan_half
