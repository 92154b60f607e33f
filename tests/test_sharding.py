"""Data-parallel CRL (``learn/crl/sharding.py``) on 2 forced host devices, in a subprocess (the XLA flag must be
set before jax starts): the sharded run equals the single-device run with the same global batch, its arrays sit
where they should, and the Warp LiDAR launches once per device over that device's envs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from learn.crl.sharding import host_device_flags

REPO = Path(__file__).resolve().parents[1]

@pytest.fixture(scope="module")
def child() -> dict:
    """What the 2-device child measured."""
    flags = host_device_flags(2, os.environ.get("XLA_FLAGS", ""))
    proc = subprocess.run([sys.executable, "-m", "tests.children.sharding_child"], cwd=REPO,
                          env={**os.environ, "XLA_FLAGS": flags}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def test_host_device_flags_replace_the_count_and_keep_a_users_flags():
    """A child's ``XLA_FLAGS``: a forced device count already there is replaced (never doubled), other flags stay,
    ``None`` removes the count, and a count below one is refused."""
    user = "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=4"
    assert host_device_flags(2, user) == "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=2"
    assert host_device_flags(None, user) == "--xla_cpu_enable_fast_math=false"
    assert host_device_flags(3) == "--xla_force_host_platform_device_count=3"
    with pytest.raises(ValueError, match="positive"):
        host_device_flags(0, user)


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


def test_no_collective_inside_a_conditional(child):
    """The sharded update runs every collective outside ``conditional`` branches: XLA:CPU may order a branch's
    collective differently on two devices and deadlock them (``learn.crl.sharding.collectives_in_branches``)."""
    assert child["branch_collectives"] == []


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
