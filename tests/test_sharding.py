"""Data-parallel CRL (``learn/crl/sharding.py``) on 2 forced host devices, in a subprocess (the XLA flag must be
set before jax starts): the sharded run equals the single-device run with the same global batch, its arrays sit
where they should, and the Warp LiDAR launches once per device over that device's envs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import dataclasses, json, re
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import PartitionSpec as P
    import envs
    from envs.gridworld_warp import reference
    from learn.crl.agent import make_train
    from learn.crl.config import PRESETS
    from learn.crl.sharding import make_mesh, shard_envs

    out = {"devices": jax.device_count()}
    mesh = make_mesh()  # 0: all (2) devices
    cfg = dataclasses.replace(PRESETS["gridworld"]["tiny"], updates_per_chunk=2)

    def run(mesh):
        init, update = make_train(cfg, mesh=mesh)
        state = init(jax.random.key(3))
        first = jax.device_get(state.params)
        for _ in range(3):
            state, metrics = update(state)
        return first, state, jax.device_get(metrics)

    first, one, m1 = run(None)  # the single-device program
    _, two, m2 = run(mesh)
    out["updates"] = int(m2["updates"])
    spec = lambda x: tuple(x.sharding.spec)
    out["specs"] = {"env_obs": spec(two.env_state.obs), "env_key": spec(two.env_state.key),
                    "buffer_obs": spec(two.buffer.obs), "buffer_ptr": spec(two.buffer.ptr),
                    "rest": sorted({spec(x) for x in jax.tree.leaves(
                        (two.params, two.opt_critic, two.opt_actor, two.opt_alpha, two.key, two.updates))})}
    one, two = jax.device_get(one), jax.device_get(two)

    def diff(a, b):
        return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
                   for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    out["param_diffs"] = [float(np.max(np.abs(x - y))) for x, y in
                          zip(jax.tree.leaves(one.params), jax.tree.leaves(two.params))]
    out["opt_diff"] = diff((one.opt_critic, one.opt_actor), (two.opt_critic, two.opt_actor))
    out["moved"] = diff(first, one.params)  # training changed the parameters: the comparison is not vacuous
    out["buffer_diff"] = diff(one.buffer, two.buffer)
    out["env_diff"] = diff(one.env_state.replace(key=0), two.env_state.replace(key=0))
    out["keys_equal"] = bool(np.array_equal(jax.random.key_data(one.env_state.key),
                                            jax.random.key_data(two.env_state.key)))
    out["metrics"] = {k: [float(m1[k]), float(m2[k])] for k in ("critic_loss", "episodes", "env_steps")}

    # wp.jax_kernel under shard_map: per-device launches over half the batch, equal to the pure-JAX reference.
    env = envs.make("gridworld", num_envs=8)
    pos = env.sample_states(jax.random.key(1), 8).pos  # f32[8, 2]
    lidar = jax.jit(shard_envs(lambda p: env._lidar(env._walls, p, jnp.zeros(p.shape[:1]), 32, 20.0), mesh))
    dist = lidar(pos)
    out["lidar_err"] = float(jnp.max(jnp.abs(dist - reference.lidar(env._walls, pos, jnp.zeros(8), 32, 20.0))))
    hlo = lidar.lower(pos).compile().as_text()
    out["lidar_launch"] = re.findall(r"= f32\\[(\\d+),32\\][^ ]* custom-call\\(", hlo)
    try:
        make_train(dataclasses.replace(cfg, num_envs=15), mesh=mesh)
        out["odd_envs"] = "accepted"
    except ValueError as e:
        out["odd_envs"] = str(e)
    print("RESULT " + json.dumps(out))
""")


@pytest.fixture(scope="module")
def child() -> dict:
    """What the 2-device child measured."""
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    proc = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO, env={**os.environ, "XLA_FLAGS": flags},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def test_sharded_run_equals_single_device_run(child):
    """6 updates on 2 devices vs 1: the same experience (buffer and env state exactly), every parameter leaf and
    the optimiser states within 1e-5 (only the order of float reductions differs), parameters that moved."""
    assert child["devices"] == 2 and child["updates"] == 6
    assert child["moved"] > 1e-3
    assert len(child["param_diffs"]) >= 10
    assert max(child["param_diffs"]) < 1e-5, child["param_diffs"]
    assert child["opt_diff"] < 1e-5
    assert child["buffer_diff"] == 0.0 and child["env_diff"] == 0.0 and child["keys_equal"]
    losses, episodes, steps = (child["metrics"][k] for k in ("critic_loss", "episodes", "env_steps"))
    assert abs(losses[0] - losses[1]) < 1e-5 and episodes[0] == episodes[1] and steps == [6 * 256] * 2


def test_placement_of_the_sharded_state(child):
    """Env batch on axis 0, buffer on its env axis 1, parameters and optimiser states replicated."""
    assert child["specs"] == {"env_obs": ["data"], "env_key": ["data"], "buffer_obs": [None, "data"],
                              "buffer_ptr": [], "rest": [[]]}


def test_warp_lidar_launches_per_device_under_shard_map(child):
    """The LiDAR kernel under ``shard_map``: one launch of 4 envs per device, equal to the reference."""
    assert child["lidar_launch"] == ["4"]
    assert child["lidar_err"] < 1e-5


def test_batch_that_does_not_split_is_refused(child):
    assert "num_envs (15) must be a multiple of the number of devices (2)" in child["odd_envs"]
