"""The FetchPush raycaster as an NVIDIA Warp kernel, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per (env, pixel): the pixel's ray is tested against the dynamic boxes (block, palm, fingers; slab
test in each box's frame, skipped when the ray misses the box's bounding sphere) and the nearest hit nearer
than the static scene's precomputed depth is shaded flat, else the static scene's pixel is copied
(``camera.py``): most rays hit no dynamic box, so most threads do four sphere tests and a copy. The
arithmetic mirrors ``reference.py`` step for step, so the two agree to float rounding. Pixels are written
packed, one ``uint32`` ``r + 256 g + 65536 b`` each, and unpacked with the maze renderer's ``unpack`` (a
bitcast and a slice).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import warp as wp

from envs.fetchpush_brax.camera import AMBIENT, DIFFUSE, FAR, TINY, Camera, box_poses
from envs.maze_raster.render import unpack
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
FAR_WP = wp.constant(FAR)
AMBIENT_WP = wp.constant(AMBIENT)
DIFFUSE_WP = wp.constant(DIFFUSE)


@wp.func
def safe_inv(d: float) -> float:
    if wp.abs(d) < TINY_WP:
        if d < 0.0:
            return 1.0 / (-TINY_WP)
        return 1.0 / TINY_WP
    return 1.0 / d


@wp.func
def pack(r: float, g: float, b: float) -> wp.uint32:
    # r, g, b >= 0 here, so truncation is the reference's floor.
    return wp.uint32(int(r) + int(g) * 256 + int(b) * 65536)


@wp.kernel
def render_kernel(
    rays: wp.array2d(dtype=wp.float32),
    origin: wp.array(dtype=wp.float32),
    boxes: wp.array3d(dtype=wp.float32),
    half: wp.array2d(dtype=wp.float32),
    radius2: wp.array(dtype=wp.float32),
    rgb: wp.array2d(dtype=wp.float32),
    light: wp.array(dtype=wp.float32),
    bg_t: wp.array(dtype=wp.float32),
    bg_px: wp.array(dtype=wp.uint32),
    image: wp.array(dtype=wp.uint32),
):
    env, p = wp.tid()
    ox = origin[0]
    oy = origin[1]
    oz = origin[2]
    dx = rays[p, 0]
    dy = rays[p, 1]
    dz = rays[p, 2]
    dd = dx * dx + dy * dy + dz * dz
    best = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    best_t = bg_t[p]
    best_shade = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for k in range(boxes.shape[1]):
        rx = ox - boxes[env, k, 0]
        ry = oy - boxes[env, k, 1]
        rz = oz - boxes[env, k, 2]
        # Cull: |rel x d|^2 > r^2 |d|^2 means the ray's line misses the bounding sphere.
        cx = ry * dz - rz * dy
        cy = rz * dx - rx * dz
        cz = rx * dy - ry * dx
        if cx * cx + cy * cy + cz * cz > radius2[k] * dd:
            continue
        tnear = float(-FAR_WP)
        tfar = float(FAR_WP)
        ax = int(0)  # noqa: UP018 (a dynamic Warp variable)
        dax = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
        for a in range(3):
            # column a of R: R[i, a] at boxes[env, k, 3 + 3 i + a]
            r0 = boxes[env, k, 3 + a]
            r1 = boxes[env, k, 6 + a]
            r2 = boxes[env, k, 9 + a]
            ol = rx * r0 + ry * r1 + rz * r2
            dl = dx * r0 + dy * r1 + dz * r2
            inv = safe_inv(dl)
            h = half[k, a]
            t1 = (-h - ol) * inv
            t2 = (h - ol) * inv
            tmin = wp.min(t1, t2)
            tmax = wp.max(t1, t2)
            if a == 0 or tmin > tnear:
                tnear = tmin
                ax = a
                dax = dl
            tfar = wp.min(tfar, tmax)
        if tnear <= tfar and tnear > 0.0 and tnear < best_t:
            best_t = tnear
            best = k
            sign = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
            if dax > 0.0:
                sign = -1.0
            s = (
                boxes[env, k, 3 + ax] * light[0]
                + boxes[env, k, 6 + ax] * light[1]
                + boxes[env, k, 9 + ax] * light[2]
            )
            best_shade = AMBIENT_WP + DIFFUSE_WP * wp.max(sign * s, 0.0)
    out = bg_px[p]
    if best >= 0:
        out = pack(rgb[best, 0] * best_shade, rgb[best, 1] * best_shade, rgb[best, 2] * best_shade)
    image[env * rays.shape[0] + p] = out


@functools.cache
def _render_call():
    init_warp()
    return wp.jax_kernel(render_kernel, num_outputs=1)


def render_boxes(camera: Camera, boxes: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of box poses ``boxes: f32[N, NB, 12]``; one launch ``(N, S * S)``."""
    n = boxes.shape[0]
    size = camera.image_size
    pixels = size * size
    (image,) = _render_call()(
        jnp.asarray(camera.rays),
        jnp.asarray(camera.origin),
        boxes.astype(jnp.float32),
        jnp.asarray(camera.half),
        jnp.asarray(camera.radius2),
        jnp.asarray(camera.rgb),
        jnp.asarray(camera.light),
        jnp.asarray(camera.bg_t),
        jnp.asarray(camera.bg_px),
        launch_dims=(n, pixels),
        output_dims=(n * pixels,),
    )
    return unpack(image, n, size)  # u8[N, S, S, 3]


def render(camera: Camera, grip: jax.Array, block: jax.Array, quat: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of grip and block positions ``f32[N, 3]`` and block quaternions
    ``f32[N, 4]``."""
    return render_boxes(camera, box_poses(grip, block, quat))
