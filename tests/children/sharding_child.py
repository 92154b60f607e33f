"""The 2-device child of ``tests/test_sharding.py``: ``XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m
tests.children.sharding_child`` trains the tiny config on one device and on two, and prints ``RESULT <json>`` with
what the test checks (differences, placements, the Warp LiDAR's launches under ``shard_map``)."""

from __future__ import annotations

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.gridworld_warp import reference
from learn.crl import env_steps, make_train, preset
from learn.crl.sharding import collectives_in_branches, make_mesh, shard_envs


def run(cfg, mesh, out=None):
    """Parameters at init, the state after 3 updates and their last metrics; with ``out``, the collectives
    the compiled update runs inside conditional branches go to ``out["branch_collectives"]``."""
    init, update = make_train(cfg, mesh=mesh)
    state = init(jax.random.key(3))
    if out is not None:
        out["branch_collectives"] = collectives_in_branches(update.lower(state).compile().as_text())
    first = jax.device_get(state.params)
    for _ in range(3):
        state, metrics = update(state)
    return first, state, jax.device_get(metrics)


def diff(a, b) -> float:
    """The largest absolute difference between the leaves of two pytrees."""
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # fmt: skip


def main() -> dict:
    out = {"devices": jax.device_count()}
    mesh = make_mesh()  # 0: all (2) devices
    cfg = dataclasses.replace(preset("gridworld", "tiny"), updates_per_chunk=2)
    first, one, m1 = run(cfg, None)  # the single-device program
    _, two, m2 = run(cfg, mesh, out)
    out["updates"] = int(m2["updates"])
    spec = lambda x: tuple(x.sharding.spec)
    rest = (two.params, two.opt_critic, two.opt_actor, two.opt_alpha, two.key, two.updates)
    out["specs"] = {"env_obs": spec(two.env_state.obs), "env_key": spec(two.env_state.key),
                    "buffer_obs": spec(two.buffer.obs), "buffer_ptr": spec(two.buffer.ptr),
                    "rest": sorted({spec(x) for x in jax.tree.leaves(rest)})}  # fmt: skip
    one, two = jax.device_get(one), jax.device_get(two)
    out["param_diffs"] = [float(np.max(np.abs(x - y))) for x, y in
                          zip(jax.tree.leaves(one.params), jax.tree.leaves(two.params))]  # fmt: skip
    out["opt_diff"] = diff((one.opt_critic, one.opt_actor), (two.opt_critic, two.opt_actor))
    out["moved"] = diff(first, one.params)  # training changed the parameters: the comparison is not vacuous
    out["buffer_diff"] = diff(one.buffer, two.buffer)
    out["env_diff"] = diff(one.env_state.replace(key=0), two.env_state.replace(key=0))
    out["keys_equal"] = bool(np.array_equal(jax.random.key_data(one.env_state.key),
                                            jax.random.key_data(two.env_state.key)))  # fmt: skip
    out["metrics"] = {k: [float(m1[k]), float(m2[k])] for k in ("critic_loss", "episodes")}
    out["metrics"]["env_steps"] = [env_steps(cfg, m1["updates"]), env_steps(cfg, m2["updates"])]

    # wp.jax_kernel under shard_map: per-device launches over half the batch, equal to the pure-JAX reference.
    env = envs.make("gridworld", num_envs=8)
    pos = env.sample_states(jax.random.key(1), 8).pos  # f32[8, 2]
    lidar = jax.jit(shard_envs(lambda p: env._lidar(env._walls, p, jnp.zeros(p.shape[:1]), 32, 20.0), mesh))
    dist = lidar(pos)
    out["lidar_err"] = float(jnp.max(jnp.abs(dist - reference.lidar(env._walls, pos, jnp.zeros(8), 32, 20.0))))
    hlo = lidar.lower(pos).compile().as_text()
    out["lidar_launch"] = re.findall(r"= f32\[(\d+),32\][^ ]* custom-call\(", hlo)
    try:
        make_train(dataclasses.replace(cfg, num_envs=15), mesh=mesh)
        out["odd_envs"] = "accepted"
    except ValueError as e:
        out["odd_envs"] = str(e)
    return out


if __name__ == "__main__":
    print("RESULT " + json.dumps(main()))
