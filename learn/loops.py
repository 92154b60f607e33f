"""Chunks of training steps: one jitted ``lax.scan``, or a Python loop over one jitted step (the one rule).

XLA's CPU backend runs convolutions 9-30x slower inside a ``lax.scan`` body than in a plain jit (measured with
jax 0.10.2 on a 2-core CPU: the Nature CNN's gradient on 512 64x64 images took 0.43 s per step jitted alone and
10.9 s inside a scan). The project's CNNs therefore run on the CPU as matrix products (``learn/nets.py``), which
are as fast inside a scan as outside (0.26 s against 0.32 s per step): every chunk scans in one jit, on every
backend. The Python loop stays for a config that asks for it (``loop_updates=True``, e.g. with ``impl="conv"``
convolutions on the CPU); both give the same result from the same keys. Both trainers (``learn/goals/train.py``,
``learn/crl/trainer.py``) take this rule from :func:`loop_steps`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def loop_steps(override: bool | None = None) -> bool:
    """Whether a chunk of steps should loop in Python (``True``) rather than scan: only where ``override`` asks."""
    return bool(override)


def make_chunk(step: Callable, length: int, loop: bool, jit_kwargs: dict | None = None) -> Callable:
    """``chunk(carry, xs, *consts) -> (carry, ys)``: ``length`` applications of ``step(carry, x, *consts) -> (carry,
    y)``, with ``ys`` stacked along axis 0 as ``lax.scan`` stacks them (``xs``: a pytree with leading axis
    ``length``, or ``None``; ``consts``: arrays every step reads, e.g. the training data, never donated).

    ``loop=False``: one ``jax.jit`` of ``lax.scan``; ``loop=True``: a Python loop over one jitted ``step``.
    ``jit_kwargs`` go to every ``jax.jit`` (e.g. ``donate_argnums=0`` to donate the carry).
    """
    jit_kwargs = dict(jit_kwargs or {})
    if not loop:

        def scanned(carry, xs, *consts):
            return jax.lax.scan(lambda c, x: step(c, x, *consts), carry, xs, length=length)

        return jax.jit(scanned, **jit_kwargs)
    step_jit = jax.jit(step, **jit_kwargs)
    stack = jax.jit(lambda ys: jax.tree.map(lambda *y: jnp.stack(y), *ys))

    def chunk(carry, xs, *consts):
        ys = []
        for i in range(length):
            x = None if xs is None else jax.tree.map(lambda a, i=i: a[i], xs)
            carry, y = step_jit(carry, x, *consts)
            ys.append(y)
        return carry, stack(ys)

    return chunk
