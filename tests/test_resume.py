"""Checkpoints of CRL pretraining under faults (``learn/crl/run.py``, ``learn/checkpoint.py``): runs killed
(SIGKILL) inside a save and at a random moment resume to bit-identical parameters; damaged or foreign checkpoints
are refused untouched; so are a resume into a folder without a run and a new run into one that has one."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from learn.checkpoint import has_checkpoint, open_manager, restore_checkpoint, save_checkpoint, state_to_tree
from learn.crl import make_train, preset
from learn.crl.run import TrainArgs, parse, train
from learn.records import config_differences, config_record

REPO = Path(__file__).resolve().parents[1]
U = 5  # SGD steps per chunk
CHUNKS = 10  # chunks of a whole run
CFG = dataclasses.replace(preset("gridworld", "tiny"), updates_per_chunk=U)
RECORD = config_record(CFG)
FLAGS = ["--env", "gridworld", "--preset", "tiny", "--updates-per-chunk", str(U), "--eval-every", "1",
         "--ckpt-every", "1", "--eval-episodes", "16", "--max-wall-s", "0",
         "--total-env-steps", str(CHUNKS * U * CFG.env_steps_per_update)]
"""One chunk per evaluation and per checkpoint; the run stops after exactly ``CHUNKS * U`` updates."""

def args_for(out: Path, resume: bool = False, **overrides) -> TrainArgs:
    """The ``TrainArgs`` of ``FLAGS`` (what the children run) for ``out``."""
    args = parse(FLAGS + ["--out", str(out)] + (["--resume"] if resume else []))
    assert args.crl == CFG
    return dataclasses.replace(args, **overrides)


def steps(out: Path) -> list[int]:
    """Committed checkpoint steps in ``out/ckpt`` (orbax's uncommitted ones end in ``.orbax-checkpoint-tmp``)."""
    ckpt = out / "ckpt"
    return sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit()) if ckpt.exists() else []


def snapshot(out: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``out``."""
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file()}


def restore_latest(out: Path) -> tuple[dict, dict]:
    """The latest checkpoint of ``out`` as :func:`state_to_tree` leaves, and its metadata (no training, no jit)."""
    manager = open_manager(out / "ckpt", read_only=True)
    like = jax.eval_shape(make_train(CFG)[0], jax.random.key(CFG.seed))
    state, meta = restore_checkpoint(manager, manager.latest_step(), like, RECORD)
    manager.close()
    return state_to_tree(state), meta


def assert_same_state(tree: dict, ref: dict) -> None:
    assert tree.keys() == ref.keys()
    differ = [k for k in ref if tree[k].dtype != ref[k].dtype or tree[k].tobytes() != ref[k].tobytes()]
    assert differ == [], f"{len(differ)} of {len(ref)} leaves differ: {differ[:10]}"


@pytest.fixture(scope="module")
def child_env(tmp_path_factory):
    """Environment of the training children: one persistent XLA cache, so that only the first compiles."""
    cache = tmp_path_factory.mktemp("xla_cache")
    return {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}


def start_child(env: dict, out: Path, *extra: str, kill_at_save: int | None = None) -> subprocess.Popen:
    """``train`` on ``FLAGS`` for ``out`` in a child process (stdout and stderr in its ``stdout``)."""
    env = {**env, "KILL_AT_SAVE": str(kill_at_save)} if kill_at_save is not None else env
    return subprocess.Popen([sys.executable, "-m", "tests.children.resume_child", *FLAGS, "--out", str(out), *extra],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def finish(child: subprocess.Popen) -> tuple[int, str]:
    log = child.communicate(timeout=300)[0].decode(errors="replace")
    return child.returncode, log[-3000:]


@pytest.fixture(scope="module")
def reference(tmp_path_factory, child_env):
    """An uninterrupted run (in a child): its output dir, curve, final state as leaves, and seconds per chunk."""
    out = tmp_path_factory.mktemp("reference")
    rc, log = finish(start_child(child_env, out))
    assert rc == 0, log
    tree, meta = restore_latest(out)
    curve = json.loads((out / "pretrain.json").read_text())
    assert meta["curve"] == curve
    per_chunk = float(np.median(np.diff([p["wall_s"] for p in curve])))
    return out, curve, tree, per_chunk


# ------------------------------------------------------------------------------------------------ kills
def test_killed_runs_resume_to_bit_identical_parameters(reference, child_env, tmp_path):
    """Kill 1: inside the save of chunk 3 (the previous checkpoint must stay usable). Kill 2: the resumed run,
    at a random moment after its first new checkpoint. A last resume then finishes the run: its state (every
    leaf: parameters, optimisers, buffer, env state, PRNG keys) and its curve equal the uninterrupted run's."""
    ref_out, ref_curve, ref_tree, per_chunk = reference
    assert [p["env_steps"] for p in ref_curve] == [(c + 1) * U * CFG.env_steps_per_update for c in range(CHUNKS)]
    out = tmp_path / "run"

    rc, log = finish(start_child(child_env, out, kill_at_save=3 * U))
    assert rc == -signal.SIGKILL, log
    assert steps(out) == [U, 2 * U]  # chunk 3's save never committed ...
    assert (out / "ckpt" / f"{3 * U}.orbax-checkpoint-tmp" / "state").is_dir()  # ... though its files were written

    rng = np.random.default_rng()
    target = int(rng.integers(3, CHUNKS - 3)) * U  # wait for this checkpoint, then kill within about a chunk
    delay = float(rng.uniform(0.0, per_chunk))
    child = start_child(child_env, out, "--resume")
    deadline = time.monotonic() + 300
    while (not steps(out) or steps(out)[-1] < target) and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(delay)
    running = child.poll() is None
    child.kill()
    _, log = finish(child)
    assert running, f"the resumed child ended before the kill (target {target}, delay {delay:.3f} s): {log}"
    killed_at = steps(out)[-1]
    assert target <= killed_at < CHUNKS * U, (killed_at, target, delay)

    rc, log = finish(start_child(child_env, out, "--resume"))
    assert rc == 0, log
    tree, meta = restore_latest(out)
    assert_same_state(tree, ref_tree)
    curve = json.loads((out / "pretrain.json").read_text())
    assert [(p["env_steps"], p["success"]) for p in curve] == [(p["env_steps"], p["success"]) for p in ref_curve]
    assert steps(out) == steps(ref_out) == [(CHUNKS - 1) * U, CHUNKS * U]


def test_checkpoint_round_trips_the_whole_state(tmp_path, monkeypatch):
    """A save and restore give back every leaf, from a folder named relative to the working directory (as a CLI's
    ``--out runs/...`` names it; orbax's writer refused relative paths at the first save)."""
    init, _ = make_train(CFG)
    state = init(jax.random.key(CFG.seed))
    monkeypatch.chdir(tmp_path)
    manager = open_manager(Path("ckpt"))
    save_checkpoint(manager, 0, state, RECORD, 1.5, [{"env_steps": 0, "wall_s": 0.0, "success": 0.25}])
    restored, meta = restore_checkpoint(manager, 0, jax.eval_shape(lambda: state), RECORD)
    manager.close()
    assert (tmp_path / "ckpt" / "0").is_dir()
    assert_same_state(state_to_tree(restored), state_to_tree(state))
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        assert a.dtype == b.dtype and a.shape == b.shape  # typed PRNG keys come back as keys
    assert jax.dtypes.issubdtype(restored.key.dtype, jax.dtypes.prng_key)
    assert jax.dtypes.issubdtype(restored.env_state.key.dtype, jax.dtypes.prng_key)
    assert np.array_equal(jax.random.key_data(restored.env_state.key), jax.random.key_data(state.env_state.key))
    assert meta["wall_s"] == 1.5 and meta["curve"][0]["success"] == 0.25 and meta["config"]["seed"] == CFG.seed


def test_resuming_a_finished_run_trains_no_further(reference, tmp_path):
    ref_out, ref_curve, ref_tree, _ = reference
    out = tmp_path / "run"
    shutil.copytree(ref_out, out)
    curve, state = train(args_for(out, resume=True), verbose=False)
    assert curve == ref_curve and steps(out) == steps(ref_out)
    assert_same_state(state_to_tree(state), ref_tree)


# ------------------------------------------------------------------------------------- refused checkpoints
def _biggest(step_dir: Path) -> Path:
    return max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip_byte(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))


DAMAGE = {
    "truncated array file": (lambda d: _truncate(_biggest(d)), "cannot be read"),
    "deleted array file": (lambda d: _biggest(d).unlink(), "cannot be read"),
    # A flipped byte is caught by the checksum, or before it by the compressed store's own check: both refuse.
    "flipped byte": (lambda d: _flip_byte(_biggest(d)), "corrupt: its arrays do not match the checksum|cannot be read"),
    "truncated metadata": (lambda d: _truncate(d / "meta" / "metadata"), "cannot be read"),
    "deleted metadata": (lambda d: (d / "meta" / "metadata").unlink(), "cannot be read"),
}


# After a failed read, tensorstore's callbacks meet orbax's closed event loop ("Event loop is closed", ignored).
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_checkpoint_is_refused_and_left_as_it_was(reference, tmp_path, damage):
    ref_out = reference[0]
    out = tmp_path / "run"
    shutil.copytree(ref_out, out)
    latest = out / "ckpt" / str(CHUNKS * U)
    fn, problem = DAMAGE[damage]
    fn(latest)
    before = snapshot(out)
    with pytest.raises(ValueError, match=problem) as info:
        train(args_for(out, resume=True, total_env_steps=(CHUNKS + 2) * U * CFG.env_steps_per_update),
              verbose=False)
    assert str(latest) in str(info.value) and f"resume from step {(CHUNKS - 1) * U}" in str(info.value)
    assert snapshot(out) == before


@pytest.mark.parametrize("field", ["seed", "batch_size", "num_envs", "env.max_range"])
def test_checkpoint_of_another_config_is_refused(reference, tmp_path, field):
    ref_out = reference[0]
    out = tmp_path / "run"
    shutil.copytree(ref_out, out)
    before = snapshot(out)
    if field == "env.max_range":
        crl = dataclasses.replace(CFG, env=dataclasses.replace(CFG.env, max_range=3.0))
    else:
        crl = dataclasses.replace(CFG, **{field: getattr(CFG, field) + 1})
    with pytest.raises(ValueError, match=rf"is from another config \(fields differing: {field}\)") as info:
        train(dataclasses.replace(args_for(out, resume=True), crl=crl), verbose=False)
    assert str(out / "ckpt" / str(CHUNKS * U)) in str(info.value)
    assert snapshot(out) == before


def test_existing_run_without_resume_is_refused_untouched(reference, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    before = snapshot(out)
    with pytest.raises(ValueError, match="already holds a run"):
        train(dataclasses.replace(args_for(out), crl=dataclasses.replace(CFG, seed=3)), verbose=False)
    assert snapshot(out) == before  # config.json included


def test_resume_into_a_folder_without_a_run_is_refused(tmp_path):
    """``--resume`` into an empty or mistyped folder names the folder and what it lacks, and writes nothing."""
    for out in (tmp_path / "empty", tmp_path / "no_such_folder"):
        if out.name == "empty":
            out.mkdir()
        with pytest.raises(ValueError, match=f"--resume: {out} holds no run to resume"):
            train(args_for(out, resume=True), verbose=False)
        assert not out.exists() or list(out.iterdir()) == []


def test_a_record_from_before_a_field_was_added_still_matches():
    """A run folder written before a config field existed resumes where the field holds its default, and is
    refused, naming the field, where it does not; changed and removed fields are named as before."""
    cfg = preset("gridworld", "tiny")
    record = config_record(cfg)
    old = {k: v for k, v in record.items() if k != "abstract_fraction"}  # as written before the field existed
    assert config_differences(old, cfg) == []
    assert config_differences(old, dataclasses.replace(cfg, abstract_fraction=0.9)) == ["abstract_fraction"]
    assert config_differences(record, dataclasses.replace(cfg, batch_size=cfg.batch_size * 2)) == ["batch_size"]
    assert config_differences({**record, "gone": 1}, cfg) == ["gone"]
    env_old = {**record, "env": {k: v for k, v in record["env"].items() if k != "layout"}}
    assert config_differences(env_old, cfg) == ([] if cfg.env.layout == type(cfg.env)().layout else ["env.layout"])


def test_a_ckpt_folder_without_a_committed_step_holds_no_checkpoint(tmp_path):
    """A run killed before its first save leaves ``ckpt/`` empty or with orbax's temporary step folder only:
    nothing to resume (``eval.paper`` then starts the run afresh instead of failing on ``--resume``)."""
    ckpt = tmp_path / "ckpt"
    assert not has_checkpoint(ckpt)
    ckpt.mkdir()
    assert not has_checkpoint(ckpt)
    (ckpt / "5.orbax-checkpoint-tmp-1765950000").mkdir()
    assert not has_checkpoint(ckpt)
    (ckpt / "5").mkdir()
    assert has_checkpoint(ckpt)
