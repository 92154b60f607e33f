"""A pure-``jax.numpy`` reference of the Warp raycaster (``render.py``), mirroring its arithmetic step by
step.

For every pixel ray ``origin + t * ray`` (``camera.py``): the nearest hit over the boxes (slab test in each
box's frame: ``o' = R^T (origin - c)``, ``d' = R^T ray``, ``1 / d'`` with ``|d'|`` raised to ``TINY``), kept
where it is nearer than the static background's depth ``bg_t``; its colour times the flat shade of the hit
face's normal, truncated to a byte; elsewhere the background's colour. The Warp kernel also skips boxes whose
bounding sphere the ray misses (a conservative cull: same result).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.fetchpush_brax.camera import AMBIENT, DIFFUSE, FAR, TINY, Camera, box_poses


def _safe_inv(d):
    return 1.0 / jnp.where(jnp.abs(d) < TINY, jnp.where(d < 0, -TINY, TINY), d)


def trace(origin, rays, boxes, half, rgb, light, bg_t, bg_rgb):
    """Trace boxes over a background: ``(colour f32[N, P, 3], depth f32[N, P])``, colours truncated.

    ``origin: f32[3]``, ``rays: f32[P, 3]``, ``boxes: f32[N, NB, 12]`` (centre, row-major world-from-box
    rotation), ``half, rgb: f32[NB, 3]``, ``light: f32[3]``, ``bg_t: f32[P]``, ``bg_rgb: f32[P, 3]`` (whole
    numbers). Depth is that of the nearest box, or ``bg_t`` where no box is nearer.
    """
    boxes = jnp.asarray(boxes, jnp.float32)
    n, nb = boxes.shape[:2]
    o = jnp.asarray(origin, jnp.float32)
    d = jnp.asarray(rays, jnp.float32)  # f32[P, 3]
    light = jnp.asarray(light, jnp.float32)
    rgb = jnp.asarray(rgb, jnp.float32)
    c = boxes[..., :3]  # f32[N, NB, 3]
    r = boxes[..., 3:].reshape(n, nb, 3, 3)  # f32[N, NB, 3, 3]: world from box
    rel = o - c  # f32[N, NB, 3]
    # o'_a = sum_i R[i, a] rel_i, in the kernel's order of additions.
    ol = (
        rel[..., 0:1] * r[..., 0, :] + rel[..., 1:2] * r[..., 1, :] + rel[..., 2:3] * r[..., 2, :]
    )  # [N, NB, 3]
    dl = (
        d[None, :, None, 0:1] * r[:, None, :, 0, :]
        + d[None, :, None, 1:2] * r[:, None, :, 1, :]
        + d[None, :, None, 2:3] * r[:, None, :, 2, :]
    )  # f32[N, P, NB, 3]
    inv = _safe_inv(dl)
    h = jnp.asarray(half, jnp.float32)[None, None]  # f32[1, 1, NB, 3]
    t1 = (-h - ol[:, None]) * inv
    t2 = (h - ol[:, None]) * inv
    tmin = jnp.minimum(t1, t2)
    tmax = jnp.maximum(t1, t2)
    # Entry: the largest tmin over axes, the first axis on ties (x, then y, then z).
    axis = jnp.where(
        tmin[..., 0] >= tmin[..., 1],
        jnp.where(tmin[..., 0] >= tmin[..., 2], 0, 2),
        jnp.where(tmin[..., 1] >= tmin[..., 2], 1, 2),
    )  # int32[N, P, NB]
    tnear = jnp.maximum(jnp.maximum(tmin[..., 0], tmin[..., 1]), tmin[..., 2])
    tfar = jnp.minimum(jnp.minimum(tmax[..., 0], tmax[..., 1]), tmax[..., 2])
    hit = (tnear <= tfar) & (tnear > 0.0)
    tb = jnp.where(hit, tnear, FAR)  # f32[N, P, NB]
    # The first box on ties, as the kernel's strict "<" scan.
    best = jnp.argmin(tb, axis=-1)  # int32[N, P]
    t_box = jnp.take_along_axis(tb, best[..., None], axis=-1)[..., 0]
    ax = jnp.take_along_axis(axis, best[..., None], axis=-1)[..., 0]
    dsel = jnp.take_along_axis(dl, best[..., None, None], axis=2)[:, :, 0]  # f32[N, P, 3]
    dax = jnp.take_along_axis(dsel, ax[..., None], axis=-1)[..., 0]
    sign = jnp.where(dax > 0.0, -1.0, 1.0)
    rsel = r[jnp.arange(n)[:, None], best]  # f32[N, P, 3, 3]
    col = jnp.take_along_axis(rsel, ax[..., None, None], axis=-1)[..., 0]  # f32[N, P, 3]: R[:, axis]
    shade = col[..., 0] * light[0] + col[..., 1] * light[1] + col[..., 2] * light[2]
    shade = AMBIENT + DIFFUSE * jnp.maximum(sign * shade, 0.0)
    bg_t = jnp.asarray(bg_t, jnp.float32)[None]  # f32[1, P]
    use_box = t_box < bg_t
    colour = jnp.where(use_box[..., None], jnp.floor(rgb[best] * shade[..., None]), jnp.asarray(bg_rgb)[None])
    return colour, jnp.where(use_box, t_box, bg_t)


def render_boxes(camera: Camera, boxes: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of dynamic box poses ``boxes: f32[N, NB, 12]`` (``camera.py``)."""
    n = boxes.shape[0]
    size = camera.image_size
    px = camera.bg_px.astype(np.int64)
    bg_rgb = np.stack([px % 256, (px // 256) % 256, px // 65536], axis=1).astype(np.float32)  # f32[P, 3]
    colour, _ = trace(
        camera.origin, camera.rays, boxes, camera.half, camera.rgb, camera.light, camera.bg_t, bg_rgb
    )
    return colour.astype(jnp.uint8).reshape(n, size, size, 3)


def render(camera: Camera, grip: jax.Array, block: jax.Array, quat: jax.Array) -> jax.Array:
    """Images ``u8[N, S, S, 3]`` of grip and block positions ``f32[N, 3]`` and block quaternions
    ``f32[N, 4]``."""
    return render_boxes(camera, box_poses(grip, block, quat))
