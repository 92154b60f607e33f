"""The FetchPush raycaster as an NVIDIA Warp kernel, callable inside ``jax.jit`` through ``wp.jax_kernel``.

One thread per (env, image row), looping over the row's pixels: each pixel's ray is tested against the
dynamic primitives (``camera.py``: the block, fingers and ``gripper_link`` boxes by the slab test in each
box's frame, the ``wrist_roll`` sphere and the ``wrist_flex`` capsule by exact quadratics) and the nearest
hit nearer than the static scene's precomputed depth is shaded, else the static scene's pixel is copied.
Two conservative culls skip a primitive: the pixel lies outside its screen rectangle (``screen_rects``: the
bounds of its projection plus a pixel, computed per env in JAX before the launch; the rows it spans are
checked once per row), or the ray's line misses its bounding sphere. Most rows meet no rectangle and are a
copy of the background's. The arithmetic mirrors ``reference.py`` step for step, so the two agree to float
rounding. Pixels are written packed, one ``uint32`` ``r + 256 g + 65536 b`` each, and unpacked with
``envs.raster.unpack`` (a bitcast and a slice).

CPU time per 64x64 image (512 images of poses around the start, one launch): with one thread per pixel,
155 us with no screen rectangles and 100 us with bounding-sphere rectangles (74 us of it with no primitive
tested at all: per-thread overhead); with one thread per row, 124 us with no rectangles, 60 us with
bounding-sphere rectangles, 51 us with a box's rectangle from its corners and a capsule's from its end
spheres (the four-box kernel before the sphere and capsule: 96 us).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import warp as wp

from envs.fetchpush_brax.camera import Camera, primitive_poses
from envs.fetchpush_brax.raycast import AMBIENT, BOX, DIFFUSE, FAR, HEADLIGHT, LIGHT, SPHERE, TINY
from envs.raster import pack, unpack
from envs.warp_setup import init_warp

TINY_WP = wp.constant(TINY)
FAR_WP = wp.constant(FAR)
AMBIENT_WP = wp.constant(AMBIENT)
DIFFUSE_WP = wp.constant(DIFFUSE)
HEADLIGHT_WP = wp.constant(HEADLIGHT)
BOX_WP = wp.constant(BOX)
SPHERE_WP = wp.constant(SPHERE)


@wp.func
def safe_inv(d: float) -> float:
    if wp.abs(d) < TINY_WP:
        if d < 0.0:
            return 1.0 / (-TINY_WP)
        return 1.0 / TINY_WP
    return 1.0 / d


@wp.func
def sphere_t(b: float, cc: float, dd: float) -> float:
    """The entry ``t`` of ``|rel + t d|^2 = r^2`` (``b = rel . d``, ``cc = rel . rel - r^2``), FAR if none
    ahead."""
    t = float(FAR_WP)
    disc = b * b - dd * cc
    if disc >= 0.0:
        ts = (-b - wp.sqrt(disc)) / dd
        if ts > 0.0:
            t = ts
    return t


@wp.kernel
def render_kernel(
    rays: wp.array2d(dtype=wp.float32),
    origin: wp.array(dtype=wp.float32),
    forward: wp.array(dtype=wp.float32),
    light: wp.array(dtype=wp.float32),
    prims: wp.array3d(dtype=wp.float32),
    rects: wp.array3d(dtype=wp.int32),
    kind: wp.array(dtype=wp.int32),
    size: wp.array2d(dtype=wp.float32),
    radius2: wp.array(dtype=wp.float32),
    rgb: wp.array2d(dtype=wp.float32),
    bg_t: wp.array(dtype=wp.float32),
    bg_px: wp.array(dtype=wp.uint32),
    image_size: int,
    image: wp.array(dtype=wp.uint32),
):
    env, row = wp.tid()
    first = row * image_size  # this row's first pixel
    out_first = env * rays.shape[0] + first
    # The primitives whose screen rectangle meets this row, as a bit mask.
    mask = int(0)
    for k in range(prims.shape[1]):
        if row >= rects[env, k, 0] and row <= rects[env, k, 1] and rects[env, k, 2] <= rects[env, k, 3]:
            mask = mask | (1 << k)
    if mask == 0:
        for col in range(image_size):
            image[out_first + col] = bg_px[first + col]
        return
    ox = origin[0]
    oy = origin[1]
    oz = origin[2]
    for col in range(image_size):
        p = first + col
        dx = rays[p, 0]
        dy = rays[p, 1]
        dz = rays[p, 2]
        dd = dx * dx + dy * dy + dz * dz
        best = int(-1)
        best_t = bg_t[p]
        best_shade = float(0.0)
        for k in range(prims.shape[1]):
            if ((mask >> k) & 1) == 0 or col < rects[env, k, 2] or col > rects[env, k, 3]:
                continue
            rx = ox - prims[env, k, 0]
            ry = oy - prims[env, k, 1]
            rz = oz - prims[env, k, 2]
            # Cull: |rel x d|^2 > r^2 |d|^2 means the ray's line misses the bounding sphere.
            cx = ry * dz - rz * dy
            cy = rz * dx - rx * dz
            cz = rx * dy - ry * dx
            if cx * cx + cy * cy + cz * cz > radius2[k] * dd:
                continue
            t = float(FAR_WP)
            nx = float(0.0)
            ny = float(0.0)
            nz = float(0.0)
            kd = kind[k]
            if kd == BOX_WP:
                tnear = float(-FAR_WP)
                tfar = float(FAR_WP)
                ax = int(0)
                dax = float(0.0)
                for a in range(3):
                    # column a of R: R[i, a] at prims[env, k, 3 + 3 i + a]
                    r0 = prims[env, k, 3 + a]
                    r1 = prims[env, k, 6 + a]
                    r2 = prims[env, k, 9 + a]
                    ol = rx * r0 + ry * r1 + rz * r2
                    dl = dx * r0 + dy * r1 + dz * r2
                    inv = safe_inv(dl)
                    h = size[k, a]
                    t1 = (-h - ol) * inv
                    t2 = (h - ol) * inv
                    tmin = wp.min(t1, t2)
                    tmax = wp.max(t1, t2)
                    if a == 0 or tmin > tnear:
                        tnear = tmin
                        ax = a
                        dax = dl
                    tfar = wp.min(tfar, tmax)
                if tnear <= tfar and tnear > 0.0:
                    t = tnear
                    sign = float(1.0)
                    if dax > 0.0:
                        sign = -1.0
                    nx = sign * prims[env, k, 3 + ax]
                    ny = sign * prims[env, k, 6 + ax]
                    nz = sign * prims[env, k, 9 + ax]
            elif kd == SPHERE_WP:
                r = size[k, 0]
                b = rx * dx + ry * dy + rz * dz
                cc = rx * rx + ry * ry + rz * rz - r * r
                t = sphere_t(b, cc, dd)
                nx = (rx + t * dx) / r
                ny = (ry + t * dy) / r
                nz = (rz + t * dz) / r
            else:
                # Capsule: the axis is R's third column.
                axx = prims[env, k, 5]
                axy = prims[env, k, 8]
                axz = prims[env, k, 11]
                r = size[k, 0]
                h = size[k, 1]
                da = dx * axx + dy * axy + dz * axz
                ra = rx * axx + ry * axy + rz * axz
                b = rx * dx + ry * dy + rz * dz
                rr = rx * rx + ry * ry + rz * rz
                big_a = dd - da * da
                big_b = b - ra * da
                big_c = rr - ra * ra - r * r
                w = float(0.0)
                if big_a > TINY_WP:
                    disc = big_b * big_b - big_a * big_c
                    if disc >= 0.0:
                        tc = (-big_b - wp.sqrt(disc)) / big_a
                        z = ra + tc * da
                        if tc > 0.0 and wp.abs(z) <= h:
                            t = tc
                            w = z
                for e in range(2):
                    s = float(2 * e - 1)  # the end spheres at -h a, then +h a
                    bs = b - s * h * da
                    cs = rr - 2.0 * s * h * ra + h * h - r * r
                    ts = sphere_t(bs, cs, dd)
                    if ts < t:
                        t = ts
                        w = s * h
                nx = (rx + t * dx - w * axx) / r
                ny = (ry + t * dy - w * axy) / r
                nz = (rz + t * dz - w * axz) / r
            if t < best_t:
                best_t = t
                best = k
                nl = nx * light[0] + ny * light[1] + nz * light[2]
                nf = nx * forward[0] + ny * forward[1] + nz * forward[2]
                best_shade = AMBIENT_WP + DIFFUSE_WP * wp.max(nl, 0.0) + HEADLIGHT_WP * wp.max(-nf, 0.0)
        out = bg_px[p]
        if best >= 0:
            out = pack(
                wp.min(rgb[best, 0] * best_shade, 255.0),
                wp.min(rgb[best, 1] * best_shade, 255.0),
                wp.min(rgb[best, 2] * best_shade, 255.0),
            )
        image[out_first + col] = out


@functools.cache
def _render_call():
    init_warp()
    return wp.jax_kernel(render_kernel, num_outputs=1)


def _sphere_bounds(camera: Camera, centre: jax.Array, radius) -> tuple[jax.Array, ...]:
    """Screen bounds ``(x_lo, x_hi, y_lo, y_hi, ahead)`` (``x / z`` and ``y / z`` in camera coordinates over
    ``tan(fovy / 2)``; ``ahead: bool``) of spheres ``centre: f32[..., 3]``, from the planes through the camera
    tangent to them; not ``ahead`` where a sphere reaches behind the camera's centre plane."""
    v = centre - jnp.asarray(camera.origin)
    x = v @ jnp.asarray(camera.right)
    y = v @ jnp.asarray(camera.up)
    z = v @ jnp.asarray(camera.forward)

    def extent(u):
        dist = jnp.sqrt(u * u + z * z)
        alpha = jnp.arcsin(jnp.minimum(radius / jnp.maximum(dist, 1e-6), 1.0))
        theta = jnp.arctan2(u, z)
        return jnp.tan(theta - alpha) / camera.tan_half, jnp.tan(theta + alpha) / camera.tan_half

    return (*extent(x), *extent(y), z > radius * 1.001)


def _box_bounds(camera: Camera, pose: jax.Array, half) -> tuple[jax.Array, ...]:
    """Screen bounds (as ``_sphere_bounds``) of boxes ``pose: f32[N, 12]`` with half-sizes ``half``: those of
    their eight projected corners (a box is their convex hull)."""
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float32)  # f32[8, 3]
    local = jnp.asarray(signs * np.asarray(half, np.float32))
    rot = pose[:, 3:].reshape(-1, 3, 3)  # world from box
    corners = pose[:, None, :3] + jnp.einsum("nij,cj->nci", rot, local)  # f32[N, 8, 3]
    v = corners - jnp.asarray(camera.origin)
    z = v @ jnp.asarray(camera.forward)
    zs = jnp.maximum(z, 1e-6) * camera.tan_half
    sx = (v @ jnp.asarray(camera.right)) / zs
    sy = (v @ jnp.asarray(camera.up)) / zs
    return sx.min(axis=1), sx.max(axis=1), sy.min(axis=1), sy.max(axis=1), (z > 1e-3).all(axis=1)


def screen_rects(camera: Camera, prims: jax.Array) -> jax.Array:
    """``i32[N, K, 4]``: ``(row_lo, row_hi, col_lo, col_hi)`` (inclusive) of the pixels whose rays can hit each
    primitive: the screen bounds of a box's projected corners, of a sphere's (1 % larger) tangent planes, of
    a capsule's two end spheres, widened by a pixel; the whole image where the primitive reaches behind the
    camera; empty (``lo > hi``) off screen."""
    size = camera.image_size
    rects = []
    for k, kind in enumerate(camera.kind):
        pose = prims[:, k]  # f32[N, 12]
        r = float(camera.size[k, 0]) * 1.01
        if kind == BOX:
            bounds = _box_bounds(camera, pose, camera.size[k])
        elif kind == SPHERE:
            bounds = _sphere_bounds(camera, pose[:, :3], r)
        else:
            axis = pose[:, 3:].reshape(-1, 3, 3)[:, :, 2] * float(camera.size[k, 1])
            ends = jnp.stack([pose[:, :3] - axis, pose[:, :3] + axis], axis=1)  # f32[N, 2, 3]
            lo_x, hi_x, lo_y, hi_y, ahead = _sphere_bounds(camera, ends, r)
            bounds = lo_x.min(1), hi_x.max(1), lo_y.min(1), hi_y.max(1), ahead.all(1)
        x_lo, x_hi, y_lo, y_hi, ahead = bounds

        def pixels(lo, hi, ahead=ahead):
            # Pixel i's ray is at 2 (i + 0.5) / S - 1 (cols; rows: up is minus that).
            first = jnp.floor((lo + 1.0) * (size / 2) - 0.5) - 1.0
            last = jnp.ceil((hi + 1.0) * (size / 2) - 0.5) + 1.0
            first = jnp.where(ahead, jnp.clip(first, 0.0, size), 0.0)
            last = jnp.where(ahead, jnp.clip(last, -1.0, size - 1.0), size - 1.0)
            return first.astype(jnp.int32), last.astype(jnp.int32)

        c0, c1 = pixels(x_lo, x_hi)
        r0, r1 = pixels(-y_hi, -y_lo)
        rects.append(jnp.stack([r0, r1, c0, c1], axis=-1))
    return jnp.stack(rects, axis=1)  # i32[N, K, 4]


def render_primitives(camera: Camera, prims: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of primitive poses ``prims: f32[N, K, 12]``; one launch ``(N, S)``."""
    prims = prims.astype(jnp.float32)
    n = prims.shape[0]
    size = camera.image_size
    pixels = size * size
    (image,) = _render_call()(
        jnp.asarray(camera.rays),
        jnp.asarray(camera.origin),
        jnp.asarray(camera.forward),
        jnp.asarray(LIGHT),
        prims,
        screen_rects(camera, prims),
        jnp.asarray(camera.kind),
        jnp.asarray(camera.size),
        jnp.asarray(camera.radius2),
        jnp.asarray(camera.rgb),
        jnp.asarray(camera.bg_t),
        jnp.asarray(camera.bg_px),
        size,
        launch_dims=(n, size),
        output_dims=(n * pixels,),
    )
    return unpack(image, n, size)  # u8[N, S, S, 3]


def render(camera: Camera, grip: jax.Array, block: jax.Array, quat: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of grip and block positions ``f32[N, 3]`` and block quaternions
    ``f32[N, 4]``."""
    return render_primitives(camera, primitive_poses(grip, block, quat))
