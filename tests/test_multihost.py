"""Multi-host training exercised on one machine: two processes (a localhost coordinator, one CPU device each,
JAX's gloo CPU collectives) train CRL data-parallel through the CLI and reach the state of one process with two
host devices; the checkpoint is written once from every host's part, and a two-process run resumes from it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from learn.checkpoint import open_manager, restore_checkpoint, state_to_tree
from learn.crl.run import read_run_config
from learn.crl.sharding import host_device_flags
from learn.crl.trainer import Trainer
from learn.records import config_record

REPO = Path(__file__).resolve().parents[1]
U, CHUNKS = 2, 3  # updates per chunk; chunks per run
FLAGS = ["learn.crl.train", "--preset", "tiny", "--updates-per-chunk", str(U), "--eval-every", "1", "--ckpt-every", "1",
         "--eval-episodes", "16", "--max-wall-s", "0"]  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def total(chunks: int) -> list[str]:
    return ["--total-env-steps", str(chunks * U * 16 * 16)]  # tiny: 16 envs x 16 steps per update


def run_two_processes(out: Path, *extra: str) -> list[str]:
    """The CLI in two processes of one CPU device each, joined through a localhost coordinator."""
    port = free_port()
    env = {**os.environ, "XLA_FLAGS": host_device_flags(None, os.environ.get("XLA_FLAGS", ""))}  # one device each
    procs = [subprocess.Popen([sys.executable, "-m", *FLAGS, "--out", str(out), *extra, "--coordinator",
                               f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)], cwd=REPO,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for i in range(2)]  # fmt: skip
    logs = [p.communicate(timeout=600)[0].decode(errors="replace") for p in procs]
    for p, log in zip(procs, logs):
        assert p.returncode == 0, log[-3000:]
    assert "training on 2 device(s) of 2 process(es)" in logs[0], logs[0][-3000:]  # one mesh over both processes
    return logs


def run_one_process_two_devices(out: Path, *extra: str) -> None:
    env = {**os.environ, "XLA_FLAGS": host_device_flags(2, os.environ.get("XLA_FLAGS", ""))}
    proc = subprocess.run([sys.executable, "-m", *FLAGS, "--out", str(out), *extra, "--devices", "2"], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def latest_tree(out: Path) -> tuple[dict, int]:
    cfg, space = read_run_config(out)
    manager = open_manager(out / "ckpt", read_only=True)
    like = jax.eval_shape(Trainer(cfg, space).init, jax.random.key(cfg.seed))
    step = manager.latest_step()
    state, _ = restore_checkpoint(manager, step, like, config_record(cfg))
    manager.close()
    return state_to_tree(state), step


def assert_close(tree: dict, ref: dict) -> None:
    assert tree.keys() == ref.keys()
    for k in ref:
        a, b = np.asarray(tree[k], np.float64), np.asarray(ref[k], np.float64)
        assert a.shape == b.shape and np.max(np.abs(a - b), initial=0.0) < 1e-5, k


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_two_processes_equal_one_process_with_two_devices_and_resume(tmp_path):
    two, ref = tmp_path / "two_processes", tmp_path / "one_process"
    run_two_processes(two, *total(CHUNKS))
    run_one_process_two_devices(ref, *total(CHUNKS))
    tree, step = latest_tree(two)
    ref_tree, ref_step = latest_tree(ref)
    assert step == ref_step == CHUNKS * U
    assert_close(tree, ref_tree)  # every leaf: parameters, optimisers, buffer, env state, keys
    assert (two / "pretrain.json").read_text().count("env_steps") == CHUNKS  # written once, by process 0
    # A two-process run resumes from that checkpoint and goes on as the one-process run does.
    run_two_processes(two, *total(CHUNKS + 2), "--resume")
    run_one_process_two_devices(ref, *total(CHUNKS + 2), "--resume")
    tree, step = latest_tree(two)
    ref_tree, _ = latest_tree(ref)
    assert step == (CHUNKS + 2) * U
    assert_close(tree, ref_tree)
