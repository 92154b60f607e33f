"""Network building blocks shared by the goal model (``learn/goals``) and contrastive RL (``learn/crl``).

The convolutional networks (``NatureCNN``, ``ImageDecoder``) have two formulations of the same layers and the same
parameters (``impl``): ``"conv"``, XLA convolutions (``nn.Conv`` / ``nn.ConvTranspose``), and ``"matmul"``, each
layer as one matrix product over explicitly gathered windows (space-to-depth for the strided layers, sub-pixel
phases for the transposed ones). ``"auto"`` (the default) takes ``"matmul"`` on the CPU, where XLA's convolutions
are slow (and slower still inside ``lax.scan``), and ``"conv"`` on other backends.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

IMPLS = ("auto", "matmul", "conv")


class MLP(nn.Module):
    """Dense layers with ReLU between them (none after the last). ``features`` lists every layer's width;
    ``layer_norm`` puts a LayerNorm between each hidden layer's product and its ReLU."""

    features: Sequence[int]
    activate_last: bool = False
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            x = nn.Dense(width)(x)
            if i < len(self.features) - 1 or self.activate_last:
                x = nn.relu(nn.LayerNorm()(x) if self.layer_norm else x)
        return x


def _use_matmul(impl: str) -> bool:
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    return impl == "matmul" or (impl == "auto" and jax.default_backend() == "cpu")


@jax.custom_vjp
def matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    """``x @ w`` for ``x: f32[M, K]``, ``w: f32[K, N]`` whose weight gradient is the canonical product
    ``(g^T @ x)^T``: XLA's CPU backend runs that one as a library matrix product, while the contraction over the
    leading axes that autodiff writes (``x^T @ g``) falls back to a slower path. Reverse mode only."""
    return x @ w


def _matmul_fwd(x, w):
    return x @ w, (x, w)


def _matmul_bwd(res, g):
    x, w = res
    dx = jax.lax.dot_general(g, w, (((1,), (1,)), ((), ())))  # f32[M, K]
    # The barriers keep XLA from folding both transposes back into a contraction over M.
    dw = jax.lax.optimization_barrier(jax.lax.optimization_barrier(g.T) @ x).T  # f32[K, N]
    return dx, dw


matmul.defvjp(_matmul_fwd, _matmul_bwd)


class _Weights(nn.Module):
    """The ``kernel`` and ``bias`` of a convolution or dense layer, with ``nn.Conv``'s initializers, so that a
    matmul formulation has the parameters (names, shapes, initial values) of the ``nn.Conv`` it replaces."""

    shape: tuple[int, ...]

    @nn.compact
    def __call__(self) -> tuple[jax.Array, jax.Array]:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), self.shape, jnp.float32)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.shape[-1],), jnp.float32)
        return kernel, bias


def _space_to_depth(x: jax.Array, b: int) -> jax.Array:
    """``[N, b*H, b*W, C] -> [N, H, W, b*b*C]``, channels ordered (row in block, column in block, C)."""
    n, h, w, c = x.shape
    x = x.reshape(n, h // b, b, w // b, b, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(n, h // b, w // b, b * b * c)


def _kernel_space_to_depth(kernel: jax.Array, b: int) -> jax.Array:
    """A ``[m*b, m*b, C, O]`` kernel of stride ``b`` as the ``[m, m, b*b*C, O]`` stride-1 kernel over
    ``_space_to_depth(x, b)``."""
    kh, kw, c, o = kernel.shape
    kernel = kernel.reshape(kh // b, b, kw // b, b, c, o).transpose(0, 2, 1, 3, 4, 5)
    return kernel.reshape(kh // b, kw // b, b * b * c, o)


def _windows(x: jax.Array, kh: int, kw: int, oh: int, ow: int) -> jax.Array:
    """Stride-1 windows ``[N, >=oh+kh-1, >=ow+kw-1, C] -> [N, oh, ow, kh*kw*C]``, ordered (row, column, C)."""
    return jnp.concatenate([x[:, a : a + oh, b : b + ow] for a in range(kh) for b in range(kw)], axis=-1)


def _layer1_windows(s1: jax.Array, th: int, tw: int) -> jax.Array:
    """Layer 1's 2x2 windows over its space-to-depth input ``s1: [N, 2th+1, 2tw+1, D]`` at the outputs
    ``(2I + p, 2J + q)``: ``[N, th, tw, 4, 4D]``, axis 3 ordered (p, q), the last (row, column, D)."""

    def at(r, c):  # s1[:, r + 2I, c + 2J] for I < th, J < tw
        return s1[:, r : r + 2 * th - 1 : 2, c : c + 2 * tw - 1 : 2]

    phases = [[at(p + a, q + b) for a in range(2) for b in range(2)] for p in range(2) for q in range(2)]
    return jnp.stack([jnp.concatenate(window, axis=-1) for window in phases], axis=3)


def _nature_cnn_matmul(x: jax.Array, w1, w2, w3, wd) -> jax.Array:
    """The Nature CNN as four matrix products; ``x: [N, H, W, C]`` (``u8`` pixels, or floats), each ``w*`` a
    ``(kernel, bias)`` pair; returns ``f32[N, F]``, the VALID convolutions' result.

    Layer 1 (8x8, stride 4) is a 2x2 stride-1 window over the 4x4 space-to-depth input. Its output positions are
    gathered in the order layer 2 wants: layer 2 (4x4, stride 2) is a 2x2 window over the 2x2 space-to-depth of
    layer 1's output, so layer 1 computes output ``(2I + p, 2J + q)`` as row ``(I, J, p, q)`` and its
    ``[N * th * tw * 4, 32]`` result is that space-to-depth map as it is. Rows and columns no later layer reads
    (the VALID remainder: layer 1's 15th row and column at 64x64) are not computed."""
    (k1, b1), (k2, b2), (k3, b3), (kd, bd) = w1, w2, w3, wd
    n, h, w, c = x.shape
    o1h, o1w = (h - 8) // 4 + 1, (w - 8) // 4 + 1
    o2h, o2w = (o1h - 4) // 2 + 1, (o1w - 4) // 2 + 1
    o3h, o3w = o2h - 2, o2w - 2
    th, tw = o2h + 1, o2w + 1  # layer 2's space-to-depth cells; layer 1 computes 2th x 2tw of its o1h x o1w
    s1 = _space_to_depth(x[:, : 4 * (2 * th + 1), : 4 * (2 * tw + 1)], 4)  # [N, 2th+1, 2tw+1, 16C]
    p1 = _layer1_windows(s1, th, tw).reshape(n * th * tw * 4, 64 * c)
    if x.dtype == jnp.uint8:
        p1 = p1.astype(jnp.float32) / 255.0  # f32[N*th*tw*4, 64C]
    else:
        p1 = p1.astype(jnp.promote_types(x.dtype, jnp.float32))
    a1 = nn.relu(matmul(p1, _kernel_space_to_depth(k1, 4).reshape(64 * c, 32)) + b1)  # f32[N*th*tw*4, 32]
    s2 = a1.reshape(n, th, tw, 4 * 32)  # the 2x2 space-to-depth of layer 1's output (cropped to 2th x 2tw)
    p2 = _windows(s2, 2, 2, o2h, o2w).reshape(n * o2h * o2w, 512)
    a2 = nn.relu(matmul(p2, _kernel_space_to_depth(k2, 2).reshape(512, 64)) + b2)  # f32[N*o2h*o2w, 64]
    p3 = _windows(a2.reshape(n, o2h, o2w, 64), 3, 3, o3h, o3w).reshape(n * o3h * o3w, 576)
    a3 = nn.relu(matmul(p3, k3.reshape(576, 64)) + b3)  # f32[N*o3h*o3w, 64]
    return nn.relu(matmul(a3.reshape(n, o3h * o3w * 64), kd) + bd)  # f32[N, F]


class NatureCNN(nn.Module):
    """The Nature-DQN encoder (Mnih et al. 2015) for ``uint8[..., 64, 64, 3]`` (or float in [0, 1]) images.

    Conv 32x8x8/4, 64x4x4/2, 64x3x3/1 (VALID), then Dense ``features`` (256), ReLU throughout. Leading axes are
    kept. ``impl`` picks the formulation (module docstring); both have the parameters of ``nn.Conv`` layers
    ``Conv_0..2`` and ``Dense_0``. Images need at least 36x36 pixels (a non-empty layer 3); the matmul
    formulation leaves smaller ones to the convolutions (which cannot initialise a Dense layer of no inputs).
    """

    features: int = 256
    impl: str = "auto"

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        lead = images.shape[:-3]
        x = images.reshape((-1,) + images.shape[-3:])
        h, w, c = x.shape[1:]
        if _use_matmul(self.impl) and min(h, w) >= 36:
            o3h, o3w = ((h - 8) // 4 - 3) // 2 - 1, ((w - 8) // 4 - 3) // 2 - 1  # layer 3's output size
            weights = (
                _Weights((8, 8, c, 32), name="Conv_0")(),
                _Weights((4, 4, 32, 64), name="Conv_1")(),
                _Weights((3, 3, 64, 64), name="Conv_2")(),
                _Weights((o3h * o3w * 64, self.features), name="Dense_0")(),
            )
            return _nature_cnn_matmul(x, *weights).reshape(lead + (self.features,))
        if x.dtype == jnp.uint8:
            x = x.astype(jnp.float32) / 255.0
        x = nn.relu(nn.Conv(32, (8, 8), strides=(4, 4), padding="VALID")(x))
        x = nn.relu(nn.Conv(64, (4, 4), strides=(2, 2), padding="VALID")(x))
        x = nn.relu(nn.Conv(64, (3, 3), strides=(1, 1), padding="VALID")(x))
        x = nn.relu(nn.Dense(self.features)(x.reshape((x.shape[0], -1))))
        return x.reshape(lead + (self.features,))


class ObsEncoder(nn.Module):
    """Observation encoder by modality: the Nature CNN for images (rank-3 observations), an MLP for vectors."""

    features: int = 256
    hidden: int = 256

    @nn.compact
    def __call__(self, obs: jax.Array, obs_rank: int) -> jax.Array:
        if obs_rank == 3:
            return NatureCNN(self.features)(obs)
        if obs_rank != 1:
            raise ValueError(f"observations must be vectors or HxWxC images, got rank {obs_rank}")
        return MLP((self.hidden, self.features), activate_last=True)(obs)


def _transpose_padding(k: int, s: int) -> int:
    """The leading padding of ``lax.conv_transpose(..., padding="SAME")`` on the stride-dilated input."""
    return k - 1 if s > k - 1 else int(np.ceil((k + s - 2) / 2))


def _phase_kernel(kernel: jax.Array, s: int) -> tuple[jax.Array, int, int]:
    """A ``[k, k, C, O]`` SAME transposed-convolution kernel of stride ``s`` as a stride-1 kernel producing the
    ``s x s`` output phases as channels: ``([w, w, C, s*s*O], lo, w)``, the window ``w`` wide from input offset
    ``lo``, channels ordered (row phase, column phase, O); taps a phase does not use are zero.

    Output ``s*m + phi`` of ``conv_transpose`` is ``sum_t x[m + (phi + t - pad) / s] kernel[t]`` over the taps
    ``t`` with ``phi + t - pad`` divisible by ``s`` (one axis; the other is the same)."""
    k = kernel.shape[0]
    pad = _transpose_padding(k, s)
    offset = {(phi, t): (phi + t - pad) // s for phi in range(s) for t in range(k) if (phi + t - pad) % s == 0}
    lo, hi = min(offset.values()), max(offset.values())
    w = hi - lo + 1
    taps = np.full((s, w), k)  # taps[phi, window offset]: the kernel tap, or k for none (a zero row)
    for (phi, t), o in offset.items():
        taps[phi, o - lo] = t
    padded = jnp.pad(kernel, ((0, 1), (0, 1), (0, 0), (0, 0)))  # tap k is zero
    kc = padded[taps.T[:, None, :, None], taps.T[None, :, None, :]]  # [w, w, s, s, C, O]
    c, o = kernel.shape[2:]
    return kc.transpose(0, 1, 4, 2, 3, 5).reshape(w, w, c, s * s * o), lo, w


WINDOW_BYTES = 160 * 2**20
"""Above this many bytes of gathered windows, ``_conv_transpose_matmul`` gathers along the columns only."""


def _conv_transpose_matmul(x: jax.Array, kernel: jax.Array, bias: jax.Array, s: int) -> jax.Array:
    """``nn.ConvTranspose(strides=(s, s), padding="SAME")`` on ``x: f32[N, H, W, C]`` as a stride-1 window over
    the input producing the ``s x s`` output phases at once (``_phase_kernel``), then depth-to-space: one matrix
    product. Returns ``f32[N, s*H, s*W, O]``.

    When the ``w x w`` windows would exceed ``WINDOW_BYTES`` (the 8x8 kernel at large batches: 25 taps), only the
    ``w`` column taps are gathered and the row taps become extra output columns, summed over shifted rows
    afterwards (``w`` times fewer gathered bytes, for ``w`` times the product's output). Plain ``@``: here the
    transposes of ``matmul``'s weight gradient fuse with the window sums and cost more than they save."""
    n, h, wd, c = x.shape
    o = kernel.shape[-1]
    kc, lo, w = _phase_kernel(kernel, s)  # [w, w, C, s*s*O]
    xp = jnp.pad(x, ((0, 0), (-lo, w - 1 + lo), (-lo, w - 1 + lo), (0, 0)))  # [N, H+w-1, W+w-1, C]
    if n * h * wd * w * w * c * 4 <= WINDOW_BYTES:
        p = _windows(xp, w, w, h, wd).reshape(n * h * wd, w * w * c)
        y = p @ kc.reshape(w * w * c, s * s * o)  # f32[N*H*W, s*s*O]
    else:
        p = _windows(xp, 1, w, h + w - 1, wd).reshape(n * (h + w - 1) * wd, w * c)
        kr = kc.reshape(w, w * c, s * s * o).transpose(1, 0, 2).reshape(w * c, w * s * s * o)
        z = (p @ kr).reshape(n, h + w - 1, wd, w, s * s * o)  # row tap a of output row m sits at row m + a
        y = sum(z[:, a : a + h, :, a] for a in range(w))  # f32[N, H, W, s*s*O]
    y = y.reshape(n, h, wd, s, s, o).transpose(0, 1, 3, 2, 4, 5).reshape(n, s * h, s * wd, o)
    return y + bias


class ImageDecoder(nn.Module):
    """Vector -> ``f32[N, 64, 64, 3]`` in [0, 1] by transposed convolutions (the Nature CNN reversed).

    ``impl`` picks the formulation (module docstring); both have the parameters of ``nn.ConvTranspose`` layers
    ``ConvTranspose_0..2`` after ``Dense_0``."""

    impl: str = "auto"

    @nn.compact
    def __call__(self, g: jax.Array) -> jax.Array:
        x = nn.relu(nn.Dense(8 * 8 * 64)(g)).reshape((-1, 8, 8, 64))
        if _use_matmul(self.impl):
            x = nn.relu(_conv_transpose_matmul(x, *_Weights((4, 4, 64, 64), name="ConvTranspose_0")(), 2))  # 16x16
            x = nn.relu(_conv_transpose_matmul(x, *_Weights((4, 4, 64, 32), name="ConvTranspose_1")(), 2))  # 32x32
            return nn.sigmoid(_conv_transpose_matmul(x, *_Weights((8, 8, 32, 3), name="ConvTranspose_2")(), 2))
        x = nn.relu(nn.ConvTranspose(64, (4, 4), strides=(2, 2))(x))  # 16x16
        x = nn.relu(nn.ConvTranspose(32, (4, 4), strides=(2, 2))(x))  # 32x32
        return nn.sigmoid(nn.ConvTranspose(3, (8, 8), strides=(2, 2))(x))  # 64x64
