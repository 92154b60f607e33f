"""The 2-device child of ``tests/test_fetchpush.py``: ``python -m tests.children.fetchpush_sharded_child OUT.npz``
steps image FetchPush on two forced host devices (the whole step under ``shard_map``) and saves the result."""

from __future__ import annotations

import os
import sys

os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"

import jax  # noqa: E402 (after XLA_FLAGS)
import numpy as np  # noqa: E402

import envs  # noqa: E402


def main(out: str) -> None:
    env = envs.make("fetchpush", num_envs=4, obs_type="image", n_substeps=1)
    assert env._mesh is not None and len(jax.devices()) == 2
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.key(0))
    for action in jax.random.uniform(jax.random.key(1), (3, 4, 4), minval=-1.0, maxval=1.0):
        state = step(state, action)
    np.savez(out, obs=np.asarray(state.obs), pos=np.asarray(state.pos), qd=np.asarray(state.qd))


if __name__ == "__main__":
    main(sys.argv[1])
