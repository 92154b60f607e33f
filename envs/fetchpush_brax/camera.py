"""The fixed camera of image-based FetchPush (contrastive RL) and the per-image geometry the renderers read.

The camera looks at ``(1.25, 0.8, 0.4)`` from distance 0.65, azimuth 90 degrees, elevation -40 degrees
(MuJoCo's free-camera convention: it sits at ``lookat - distance * forward``, ``forward = (cos el cos az, cos
el sin az, sin el)``), vertical field of view 45 degrees (MuJoCo's default). Image right is world ``+x``,
image up is away from the camera (``+y``) and up. Pixel ``(row, col)``'s ray is ``forward + sx * right + sy *
up`` with ``sx = (2 (col + 0.5) / S - 1) tan(fovy / 2)``, ``sy = -(2 (row + 0.5) / S - 1) tan(fovy / 2)`` (not
normalised).

The table, the floor and the sky never move: their image (``bg_px``: packed ``r + 256 g + 65536 b``) and
depth along each pixel's ray (``bg_t``) are traced once when the camera is made, with the same arithmetic
(``reference.trace``). Each frame then traces only the dynamic boxes, in this order: block, palm, left
finger, right finger; each as ``centre (3)`` and the rotation world-from-box ``R (3 x 3, row-major)``:
``f32[N, 4, 12]``. Shading is flat: ``colour * (AMBIENT + DIFFUSE * max(0, n . light))``, truncated to a
byte; the sky has its own colour.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.fetchpush_brax import scene as S

LOOKAT = (1.25, 0.8, 0.4)
DISTANCE = 0.65
AZIMUTH_DEG = 90.0
ELEVATION_DEG = -40.0
FOVY_DEG = 45.0
AMBIENT = 0.4
DIFFUSE = 0.6
LIGHT = np.array([0.3, -0.5, 1.0], np.float32) / np.linalg.norm([0.3, -0.5, 1.0]).astype(np.float32)
NUM_BOXES = 4
TINY = 1e-9
FAR = 1e9


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """Static camera and scene constants (numpy), shared by the Warp renderer and the JAX reference."""

    image_size: int
    origin: np.ndarray  # f32[3]
    rays: np.ndarray  # f32[S * S, 3]: pixel directions, row-major over (row, col)
    half: np.ndarray  # f32[NB, 3]: dynamic box half-sizes
    radius2: np.ndarray  # f32[NB]: squared radii of spheres around them (the kernel's cull; 1 % margin)
    rgb: np.ndarray  # f32[NB, 3]: dynamic box colours in 0..255
    light: np.ndarray  # f32[3]
    bg_t: np.ndarray  # f32[S * S]: depth of the static scene along each ray (FAR for the sky)
    bg_px: np.ndarray  # u32[S * S]: its packed colour


def make_camera(image_size: int = 64) -> Camera:
    """The camera of the module docstring for ``image_size`` x ``image_size`` images."""
    from envs.fetchpush_brax import reference

    az, el = math.radians(AZIMUTH_DEG), math.radians(ELEVATION_DEG)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    origin = (np.asarray(LOOKAT) - DISTANCE * forward).astype(np.float32)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan = math.tan(math.radians(FOVY_DEG) / 2)
    s = (2 * (np.arange(image_size) + 0.5) / image_size - 1) * tan
    sx, sy = np.meshgrid(s, -s)  # [row, col]
    rays = (forward + sx[..., None] * right + sy[..., None] * up).reshape(-1, 3).astype(np.float32)
    half = np.stack([[S.BLOCK_HALF] * 3, S.PALM_HALF, S.FINGER_HALF, S.FINGER_HALF]).astype(np.float32)
    rgb = (np.array([S.RGB_BLOCK, S.RGB_PALM, S.RGB_FINGER, S.RGB_FINGER]) * 255).astype(np.float32)
    # The static scene: the table box over the floor plane (below the horizon) and the sky.
    dz = rays[:, 2]
    floor_t = np.where(dz < 0, -origin[2] / np.where(dz < 0, dz, -1.0), FAR).astype(np.float32)
    floor_shade = np.float32(AMBIENT + DIFFUSE * max(float(LIGHT[2]), 0.0))
    floor_rgb = (np.asarray(S.RGB_FLOOR) * 255).astype(np.float32) * floor_shade
    sky_rgb = (np.asarray(S.RGB_SKY) * 255).astype(np.float32)
    bg_rgb = np.where((floor_t < FAR)[:, None], floor_rgb, sky_rgb).astype(np.float32)
    table = np.concatenate([S.TABLE_POS, np.eye(3, dtype=np.float32).reshape(9)])[None, None]  # f32[1, 1, 12]
    table_rgb = (np.asarray([S.RGB_TABLE]) * 255).astype(np.float32)
    colour, depth = reference.trace(
        origin, rays, table, S.TABLE_HALF[None], table_rgb, LIGHT, floor_t, np.floor(bg_rgb)
    )
    colour = np.asarray(colour[0]).astype(np.uint32)  # u32[P, 3]: already whole numbers
    bg_px = colour[:, 0] + 256 * colour[:, 1] + 65536 * colour[:, 2]
    return Camera(
        image_size=image_size,
        origin=origin,
        rays=rays,
        half=half,
        radius2=(np.sum(half.astype(np.float64) ** 2, axis=1) * 1.01**2).astype(np.float32),
        rgb=rgb,
        light=LIGHT,
        bg_t=np.asarray(depth[0], np.float32),
        bg_px=bg_px.astype(np.uint32),
    )


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """Rotation matrices ``f32[N, 3, 3]`` (world from body) of unit quaternions ``f32[N, 4]``
    ``(w, x, y, z)``."""
    w, x, y, z = (quat[:, i] for i in range(4))
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def box_poses(grip: jax.Array, block: jax.Array, quat: jax.Array) -> jax.Array:
    """``f32[N, 4, 12]`` dynamic box centres and rotations from grip and block positions ``f32[N, 3]`` and the
    block's quaternion ``f32[N, 4]`` (normalised here)."""
    n = grip.shape[0]
    quat = quat / jnp.maximum(jnp.linalg.norm(quat, axis=1, keepdims=True), 1e-12)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=jnp.float32).reshape(9), (n, 9))
    palm = grip + jnp.array([0.0, 0.0, S.PALM_Z], jnp.float32)
    left = grip + jnp.array([0.0, S.FINGER_GAP, S.FINGER_Z], jnp.float32)
    right = grip + jnp.array([0.0, -S.FINGER_GAP, S.FINGER_Z], jnp.float32)
    rot = quat_to_mat(quat).reshape(n, 9)
    centres = [block, palm, left, right]
    rots = [rot, eye, eye, eye]
    return jnp.stack([jnp.concatenate([c, r], axis=1) for c, r in zip(centres, rots)], axis=1).astype(
        jnp.float32
    )
