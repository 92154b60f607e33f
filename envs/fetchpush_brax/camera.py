"""The fixed cameras of image-based FetchPush, the scene's rendered primitives and their shading.

Two views (``VIEWS``), each a look-at point, a distance, an azimuth, an elevation and a vertical field of view
(MuJoCo's free-camera convention: the camera sits at ``lookat - distance * forward``, ``forward = (cos el cos
az, cos el sin az, sin el)``):

- ``crl``: contrastive RL's (Eysenbach et al.'s ``camera2``, the paper's stated task): look-at ``(1.25, 0.8,
  0.4)``, distance 0.65, azimuth 90 degrees, elevation -40 degrees, field of view 45 degrees (MuJoCo's default).
  It sees the table from ``y = 0.52`` on and none of the floor beside it: a block pushed off the table leaves
  the image.
- ``workspace``: from 6 m above the table's centre, looking (almost) straight down with a narrow 10-degree field
  of view, so that the whole workspace of ``FetchPush.sample_states`` (the table and 0.1 m around it) is in view
  at every height the gripper reaches, nearly orthographically (about 1.6 cm per pixel on the table top; the
  table's sides hide at most 2.5 cm of the floor beside them), and the floor is coloured apart from the block
  (Fetch's floor and block are the same dark grey). Every Table-1 reward (off the table, the border, the halves)
  is then visible in the image; only the gripper, right above the block, hides it.

Image right is world ``+x``, image up is away from the camera (``+y``) and up. Pixel ``(row, col)``'s ray is
``forward + sx * right + sy * up`` with ``sx = (2 (col + 0.5) / S - 1) tan(fovy / 2)``, ``sy = -(2 (row + 0.5) / S
- 1) tan(fovy / 2)`` (not normalised).

The table, the floor (Fetch's finite ``floor0``) and the sky never move: their image (``bg_px``: packed ``r +
256 g + 65536 b``) and depth along each pixel's ray (``bg_t``) are traced once when the camera is made, with
the same arithmetic (``reference.trace``). Each frame then traces only the dynamic primitives, in this order
(``PRIMITIVES``): the block (a box), the two fingers (boxes), the ``gripper_link`` (a box), the
``wrist_roll_link`` (a sphere) and the ``wrist_flex_link`` (a capsule); each as ``centre (3)`` and the
rotation world-from-primitive ``R (3 x 3, row-major)``: ``f32[N, K, 12]``. A box has half-sizes ``size``, a
sphere radius ``size[0]``, a capsule radius ``size[0]`` and half-length ``size[1]`` along its local ``z``.

Shading is MuJoCo's default lighting of the Fetch scene without its specular term, per hit normal ``n``:
``colour * (AMBIENT + DIFFUSE * max(0, n . LIGHT) + HEADLIGHT * max(0, -n . forward))`` (Fetch's light from
above plus MuJoCo's headlight along the view), capped at 255 and truncated to a byte; flat on boxes (one
normal per face), Lambert on spheres and capsules. The sky has its own colour.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.fetchpush_brax import scene as S
from envs.fetchpush_brax.raycast import AMBIENT, BOX, CAPSULE, DIFFUSE, FAR, HEADLIGHT, LIGHT, SPHERE, trace
from envs.raster import pack_rgb, pixel_offsets


@dataclasses.dataclass(frozen=True)
class View:
    """Where a camera looks from (MuJoCo's free-camera parameters) and the floor's colour it renders."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth_deg: float
    elevation_deg: float
    fovy_deg: float
    floor_rgb: tuple[float, float, float]  # RGB in [0, 1]


VIEWS = {
    "crl": View((1.25, 0.8, 0.4), 0.65, 90.0, -40.0, 45.0, S.RGB_FLOOR),
    # -89.5, not -90: image right stays forward x world up (world +x)
    "workspace": View((float(S.TABLE_POS[0]), float(S.TABLE_POS[1]), S.TABLE_TOP), 6.0, 90.0, -89.5, 10.0,
                      (0.55, 0.42, 0.30)),
}
# name, kind, size, offset from the grip point (None: the block, at its own pose), colour
PRIMITIVES = (
    ("block", BOX, (S.BLOCK_HALF,) * 3, None, S.RGB_BLOCK),
    ("finger_l", BOX, tuple(S.FINGER_HALF), (0.0, S.FINGER_Y, S.FINGER_Z), S.RGB_FINGER),
    ("finger_r", BOX, tuple(S.FINGER_HALF), (0.0, -S.FINGER_Y, S.FINGER_Z), S.RGB_FINGER),
    ("gripper_link", BOX, tuple(S.LINK_HALF), (0.0, 0.0, S.LINK_Z), S.RGB_LINK),
    ("wrist_roll", SPHERE, (S.WRIST_ROLL_RADIUS, 0.0, 0.0), (0.0, 0.0, S.WRIST_ROLL_Z), S.RGB_LINK),
    (
        "wrist_flex",
        CAPSULE,
        (S.WRIST_FLEX_RADIUS, S.WRIST_FLEX_HALF_LENGTH, 0.0),
        (0.0, 0.0, S.WRIST_FLEX_Z),
        S.RGB_WRIST,
    ),
)
NUM_PRIMS = len(PRIMITIVES)


def bounding_radius(kind: np.ndarray, size: np.ndarray) -> np.ndarray:
    """``f32[K]``: radii of spheres about the primitives' centres that hold them."""
    size = np.asarray(size, np.float64)
    box = np.sqrt(np.sum(size**2, axis=-1))
    return np.where(kind == BOX, box, size[..., 0] + np.where(kind == CAPSULE, size[..., 1], 0.0)).astype(
        np.float32
    )


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """Static camera and scene constants (numpy), shared by the Warp renderer and the JAX reference."""

    image_size: int
    origin: np.ndarray  # f32[3]
    forward: np.ndarray  # f32[3]: unit view direction (the headlight's)
    right: np.ndarray  # f32[3]: unit image-right direction
    up: np.ndarray  # f32[3]: unit image-up direction
    tan_half: float  # tan(fovy / 2)
    rays: np.ndarray  # f32[S * S, 3]: pixel directions, row-major over (row, col)
    kind: np.ndarray  # i32[K]: BOX, SPHERE or CAPSULE
    size: np.ndarray  # f32[K, 3]: box half-sizes; sphere (radius, 0, 0); capsule (radius, half-length, 0)
    radius: np.ndarray  # f32[K]: bounding-sphere radii
    radius2: np.ndarray  # f32[K]: squared bounding radii with a 1 % margin (the kernel's cull)
    rgb: np.ndarray  # f32[K, 3]: colours in 0..255
    bg_t: np.ndarray  # f32[S * S]: depth of the static scene along each ray (FAR for the sky)
    bg_px: np.ndarray  # u32[S * S]: its packed colour


def make_camera(image_size: int = 64, view: str = "crl") -> Camera:
    """The camera ``view`` (a key of ``VIEWS``; see the module docstring) for ``image_size`` x ``image_size``
    images."""
    if view not in VIEWS:
        raise ValueError(f"unknown camera view {view!r}; valid choices: {sorted(VIEWS)}")
    v = VIEWS[view]
    az, el = math.radians(v.azimuth_deg), math.radians(v.elevation_deg)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    origin = (np.asarray(v.lookat) - v.distance * forward).astype(np.float32)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan = math.tan(math.radians(v.fovy_deg) / 2)
    s = pixel_offsets(image_size, v.fovy_deg)
    sx, sy = np.meshgrid(s, -s)  # [row, col]
    rays = (forward + sx[..., None] * right + sy[..., None] * up).reshape(-1, 3).astype(np.float32)
    forward = forward.astype(np.float32)
    kind = np.array([p[1] for p in PRIMITIVES], np.int32)
    size = np.array([p[2] for p in PRIMITIVES], np.float32)
    rgb = (np.array([p[4] for p in PRIMITIVES]) * 255).astype(np.float32)
    radius = bounding_radius(kind, size)
    # The static scene: the table box over Fetch's finite floor (a rectangle of the plane z = 0) and the sky.
    dz = rays[:, 2]
    floor_t = np.where(dz < 0, -origin[2] / np.where(dz < 0, dz, -1.0), FAR)
    hit = origin[None, :2] + floor_t[:, None] * rays[:, :2]
    on_floor = (dz < 0) & np.all(np.abs(hit - S.FLOOR_CENTRE) <= S.FLOOR_HALF, axis=1)
    floor_t = np.where(on_floor, floor_t, FAR).astype(np.float32)
    floor_shade = AMBIENT + DIFFUSE * max(float(LIGHT[2]), 0.0) + HEADLIGHT * max(-float(forward[2]), 0.0)
    floor_rgb = np.minimum((np.asarray(v.floor_rgb) * 255).astype(np.float32) * np.float32(floor_shade), 255.0)
    sky_rgb = np.round(np.asarray(S.RGB_SKY) * 255).astype(np.float32)
    bg_rgb = np.floor(np.where(on_floor[:, None], floor_rgb, sky_rgb)).astype(np.float32)
    table = np.concatenate([S.TABLE_POS, np.eye(3, dtype=np.float32).reshape(9)])[None, None]  # f32[1, 1, 12]
    colour, depth = trace(
        origin,
        rays,
        forward,
        table,
        np.array([BOX], np.int32),
        S.TABLE_HALF[None],
        (np.asarray([S.RGB_TABLE]) * 255).astype(np.float32),
        floor_t,
        bg_rgb,
    )
    colour = np.asarray(colour[0]).astype(np.uint32)  # u32[P, 3]: already whole numbers
    bg_px = pack_rgb(colour)
    return Camera(
        image_size=image_size,
        origin=origin,
        forward=forward,
        right=right.astype(np.float32),
        up=up.astype(np.float32),
        tan_half=tan,
        rays=rays,
        kind=kind,
        size=size,
        radius=radius,
        radius2=((radius.astype(np.float64) * 1.01) ** 2).astype(np.float32),
        rgb=rgb,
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


def primitive_poses(grip: jax.Array, block: jax.Array, quat: jax.Array) -> jax.Array:
    """``f32[N, K, 12]`` primitive centres and rotations (``PRIMITIVES`` order) from grip and block positions
    ``f32[N, 3]`` and the block's quaternion ``f32[N, 4]`` (normalised here)."""
    n = grip.shape[0]
    quat = quat / jnp.maximum(jnp.linalg.norm(quat, axis=1, keepdims=True), 1e-12)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=jnp.float32).reshape(9), (n, 9))
    poses = []
    for _, _, _, offset, _ in PRIMITIVES:
        if offset is None:
            poses.append(jnp.concatenate([block, quat_to_mat(quat).reshape(n, 9)], axis=1))
        else:
            poses.append(jnp.concatenate([grip + jnp.asarray(offset, jnp.float32), eye], axis=1))
    return jnp.stack(poses, axis=1).astype(jnp.float32)
