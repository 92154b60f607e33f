"""What a hostile but fair user meets at the command line: refusals whose last line is the reason (naming the
file and the flag), outputs never overwritten, nothing written before a refusal, strict JSON."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import envs
from learn.goals import LatticeConfig, PairConfig
from learn.goals.train import TrainConfig, train
from learn.records import write_record

REPO = Path(__file__).resolve().parents[1]
TINY_GOALS = dict(num_trajectories=8, heldout_trajectories=4, trajectory_length=8, trajectories_per_update=4,
                  updates=2, chunk=2, eval_every=2, progress=False)  # fmt: skip
SMALL_LATTICE = LatticeConfig(obs_features=8, hidden=8, lattice_dim=8, batch_size=16,
                              pairs=PairConfig(max_x=4, max_y=8, max_pieces=3))  # fmt: skip


def cli(*args: str, env: dict | None = None) -> tuple[int, list[str]]:
    """Run ``python -m ...`` in the repository; its exit code and the lines of its stderr."""
    proc = subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})  # fmt: skip
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def goal_model(tmp_path_factory) -> Path:
    """A tiny GridWorld goal model."""
    out = tmp_path_factory.mktemp("goal_model") / "model"
    train(TrainConfig(env=envs.make_config("gridworld", layout="one_room"), goal_space=SMALL_LATTICE, out=out,
                      **TINY_GOALS), log=lambda _: None)  # fmt: skip
    return out


def test_goal_model_is_never_overwritten(goal_model):
    before = {p.name: p.stat().st_mtime_ns for p in goal_model.iterdir()}
    config = TrainConfig(env=envs.make_config("gridworld", layout="one_room"), goal_space=SMALL_LATTICE,
                         out=goal_model, **TINY_GOALS)  # fmt: skip
    with pytest.raises(ValueError, match="already holds a run .*nothing was overwritten"):
        train(config, log=lambda _: None)
    assert {p.name: p.stat().st_mtime_ns for p in goal_model.iterdir()} == before


def test_killed_goal_model_run_resumes_to_the_uninterrupted_result(goal_model, tmp_path):
    """A goal-model run killed after its checkpoint at update 2 (here: its log raises at update 4) continues with
    ``resume=True`` to the parameters and history of the run that was never stopped, bit for bit; the finished
    run drops its ``ckpt/``. Resuming a finished run, or a folder with no checkpoint, is refused; a new run over
    an unfinished one is refused with the hint to resume."""
    from learn.checkpoint import load_params

    config = TrainConfig(env=envs.make_config("gridworld", layout="one_room"), goal_space=SMALL_LATTICE,
                         out=tmp_path / "run", **dict(TINY_GOALS, updates=6, eval_every=2), ckpt_every=2)  # fmt: skip
    reference = dataclasses.replace(config, out=tmp_path / "reference")
    seen = []
    _, ref_params, ref_history = train(reference, log=lambda _: None,
                                       on_diagnostics=lambda step, space, params, diag: seen.append(step))  # fmt: skip
    assert seen == [2, 4, 6]  # every eval_every updates, with the space's parameters (eval.goal_curve's hook)

    def dies_at_update_4(line):
        if line.startswith("update 4:"):
            raise KeyboardInterrupt("killed")

    with pytest.raises(KeyboardInterrupt):
        train(config, log=dies_at_update_4)
    assert not (config.out / "goal_config.json").exists() and (config.out / "ckpt" / "2").is_dir()
    with pytest.raises(ValueError, match="pass --resume to continue an unfinished run"):
        train(config, log=lambda _: None)
    lines = []
    _, params, history = train(config, log=lines.append, resume=True)
    assert lines[1] == "resumed from update 2" or lines[1].startswith("resumed from update 2 ")
    same = jax.tree.map(lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b))), params, ref_params)
    assert all(jax.tree.leaves(same))
    timing = ("wall_s", "updates_per_s")
    assert [{k: v for k, v in row.items() if k not in timing} for row in history] == [
        {k: v for k, v in row.items() if k not in timing} for row in ref_history]  # fmt: skip
    saved = load_params(config.out / "checkpoint", ref_params)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), saved, ref_params)))
    assert not (config.out / "ckpt").exists()
    with pytest.raises(ValueError, match="holds a finished goal model"):
        train(config, log=lambda _: None, resume=True)
    with pytest.raises(ValueError, match="no goal-model run to resume"):
        train(dataclasses.replace(config, out=tmp_path / "empty"), log=lambda _: None, resume=True)
    assert not (tmp_path / "empty").exists()
    (tmp_path / "early" / "ckpt").mkdir(parents=True)  # killed before its first checkpoint: a new run may start
    _, params, _ = train(dataclasses.replace(config, out=tmp_path / "early"), log=lambda _: None)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), params, ref_params)))


def test_diagnostics_are_strict_json(goal_model):
    """No bare NaN: an undefined AUC (one room: nothing to tell apart) is null."""
    text = (goal_model / "diagnostics.json").read_text()
    diag = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} in diagnostics.json"))
    assert diag["bag_auc"]["mean"] is None
    with pytest.raises(ValueError):
        write_record(goal_model.parent / "nan.json", {"x": float("nan")})


@pytest.mark.slow
def test_resume_into_a_folder_without_a_run_ends_with_the_reason(tmp_path):
    missing = tmp_path / "no_such_run"
    code, err = cli("learn.crl.train", "--preset", "tiny", "--resume", "--out", str(missing))
    assert code == 2 and err[-1].startswith("error: --resume:") and str(missing) in err[-1], err[-3:]
    assert not missing.exists()


@pytest.mark.slow
def test_goal_model_of_another_env_names_the_flag(goal_model, tmp_path):
    """A GridWorld goal model (LiDAR vectors) given to a maze agent (images): refused, the last line names the
    folder and --goal-model."""
    code, err = cli("learn.crl.train", "--env", "maze", "--preset", "tiny", "--goals", "latent_single",
                    "--goal-model", str(goal_model), "--out", str(tmp_path / "run"))  # fmt: skip
    assert code == 2 and "--goal-model" in err[-1] and str(goal_model) in err[-1], err[-3:]
    assert "trained on gridworld observations of shape (32,)" in err[-1]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_broken_goal_config_names_the_file(goal_model, tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "checkpoint").mkdir()
    (broken / "goal_config.json").write_text("{not json")
    code, err = cli("learn.crl.train", "--preset", "tiny", "--goals", "latent_single", "--goal-model", str(broken),
                    "--out", str(tmp_path / "run"))  # fmt: skip
    assert code == 2 and "goal_config.json" in err[-1] and "not valid JSON" in err[-1], err[-3:]


@pytest.mark.slow
def test_impossible_device_count_leaves_no_folder(tmp_path):
    out = tmp_path / "run"
    code, err = cli("learn.crl.train", "--preset", "tiny", "--devices", str(jax.device_count() + 2), "--out",
                    str(out))  # fmt: skip
    assert code == 2 and "devices" in err[-1], err[-3:]
    assert not out.exists()


def test_unwritable_output_is_found_before_the_work(tmp_path):
    from learn.cli import check_writable

    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(ValueError, match="cannot write into the output folder"):
        check_writable(blocked / "out")


@pytest.mark.parametrize(
    "name, fields, match",
    [
        ("gridworld", {"terminate_at_goal": "no"}, "terminate_at_goal must be True or False"),
        ("maze", {"terminate_at_goal": 0}, "terminate_at_goal must be True or False"),
        ("fetchpush", {"terminate_at_goal": "yes"}, "terminate_at_goal must be True or False"),
        ("gridworld", {"episode_length": True}, "episode_length must be an int"),
        ("fetchpush", {"episode_length": True}, "episode_length must be an int"),
        ("gridworld", {"layout": 123}, "unknown layout 123"),
        ("gridworld", {"max_range": float("inf")}, "max_range must be finite"),
        ("maze", {"seed": -1}, "seed must be >= 0"),
    ],
)
def test_env_config_fields_are_checked(name, fields, match):
    with pytest.raises(ValueError, match=match):
        envs.make(name, num_envs=2, **fields)


def test_numpy_integers_are_taken_as_ints_and_sample_sizes_checked():
    import numpy as np

    grid = envs.make("gridworld", num_envs=2, episode_length=np.int64(30))
    maze = envs.make("maze", num_envs=2, size=np.int64(9))
    assert type(grid.config.episode_length) is int and grid.config.episode_length == 30
    assert type(maze.config.size) is int and maze.config == envs.make("maze", num_envs=2).config
    with pytest.raises(ValueError, match="n must be a positive int, got -1"):
        grid.sample_states(jax.random.key(0), -1)


def test_a_room_without_passage_is_refused():
    text = "\n".join(["#######", "#aa#bb#", "#aa#bb#", "#######"])
    with pytest.raises(ValueError, match=r"not connected: 4 free cells \(rooms \['b'\]\)"):
        envs.make("gridworld", num_envs=2, layout=text)
    envs.make("gridworld", num_envs=2, layout=text.replace("#aa#bb#\n#aa", "#aa=bb#\n#aa", 1))  # with a passage


def test_ast_parse_is_safe_across_threads():
    """conftest serialises ``ast.parse`` (CPython 3.11.7's AST conversion shares its recursion counter between
    threads). A garbage collection inside the main thread's parse runs a finalizer that has another thread parse
    meanwhile (as tensorstore's threads do through pytest's unraisable hook): both parses must succeed. Without
    the lock the main thread's raises ``SystemError: AST constructor recursion depth mismatch``."""
    import ast
    import gc
    import threading

    source = (Path(__file__).resolve().parents[1] / "learn" / "crl" / "config.py").read_text()
    elsewhere = []

    def parse_elsewhere():
        elsewhere.append(type(ast.parse(source)).__name__)

    class ParsesElsewhere:
        def __del__(self):
            if not hasattr(ParsesElsewhere, "thread"):
                ParsesElsewhere.thread = threading.Thread(target=parse_elsewhere)
                ParsesElsewhere.thread.start()
                ParsesElsewhere.thread.join(timeout=0.5)  # with the lock it waits for the main thread's parse

    def at_depth(n, f):  # the two parses start at different stack depths
        return at_depth(n - 1, f) if n else f()

    threshold = gc.get_threshold()
    gc.collect()
    gc.set_threshold(300)  # the next collection falls inside the parse's conversion, which allocates thousands
    try:
        a, b = ParsesElsewhere(), ParsesElsewhere()
        a.other, b.other = b, a  # cyclic: only the collector frees them
        del a, b
        tree = at_depth(50, lambda: ast.parse(source))
    finally:
        gc.set_threshold(*threshold)
    ParsesElsewhere.thread.join(timeout=30)
    assert type(tree).__name__ == "Module" and elsewhere == ["Module"]
