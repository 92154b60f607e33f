"""``python -m eval.paper`` at toy size on every env: each stage's outputs in their published shapes, a finished
stage kept on a second run, a folder of another config refused, the budget flags."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

import envs
from eval.criteria import CRITERIA
from eval.goal_eval import PROBE_MAX_DIM
from eval.paper import (
    PRETRAIN_POINTS,
    STAGES,
    PaperRun,
    make_preset,
    pretrain_every,
    with_agents,
    with_budgets,
    with_camera,
)
from learn.records import config_record, write_record


def run_toy(env_name: str, out, **changes) -> dict:
    config = dataclasses.replace(make_preset(env_name, "toy"), **changes)
    return PaperRun(config, out, log=lambda _: None).run()


@pytest.mark.slow
@pytest.mark.timeout(1500)
@pytest.mark.parametrize("env_name", ["gridworld", "maze", "fetchpush"])
def test_pipeline_at_toy_size(env_name, tmp_path):
    results = run_toy(env_name, tmp_path)
    assert set(results) == set(STAGES)
    env = envs.make(make_preset(env_name, "toy").env)
    # Reward encoding: the published JSON shape, an AUC per space, and a heatmap per reward.
    table = json.loads((tmp_path / "reward_encoding.json").read_text())
    assert set(table) == set(env.rewards)
    for reward, row in table.items():
        assert set(row) == {"category", "lattice", "paper", "observational", "labels"}
        assert row["category"] == env.rewards[reward].category and row["labels"] == "content"
        assert all(row[k] is None or 0.0 <= row[k] <= 1.0 for k in ("lattice", "paper", "observational"))
        assert (tmp_path / "heatmaps" / f"reward_{reward}.png").stat().st_size > 0
    # ... and beside it the linear probe of each distinct space's goals (the lattice once for its two encoders;
    # observational goals only where they are narrow enough: LiDAR and the toy FetchPush's state, not 64x64 images).
    probes = [row["probe"] for row in json.loads((tmp_path / "reward_encoding_all.json").read_text()).values()]
    assert all(set(p) == {"lattice", "paper", "observational"} for p in probes)
    assert all(p[k] is None or 0.0 <= p[k] <= 1.0 for p in probes for k in p)
    assert any(p["lattice"] is not None for p in probes)
    if math.prod(env.spec.obs_shape) <= PROBE_MAX_DIM:
        assert any(p["observational"] is not None for p in probes)
    else:
        assert all(p["observational"] is None for p in probes)
    # Pretraining: every agent and seed; novel rewards: every agent (the lattice twice) over its seeds.
    config = make_preset(env_name, "toy")
    for agent in config.agents:
        for seed in range(config.seeds):
            assert (tmp_path / "crl" / f"{agent}_s{seed}" / "finished.json").exists()
    novel = json.loads((tmp_path / "novel_rewards.json").read_text())
    assert set(novel) == set(env.rewards)
    agents = set(config.agents) | {"lattice-generator"}
    assert all(set(row) == {"category"} | agents for row in novel.values())
    categories = {r.category for r in env.rewards.values()}
    assert set(results["novel_rewards"]["groups"]) == {f"{a} / {c}" for a in agents for c in categories}
    assert all(0.0 <= v[c] <= 1.0 for v in results["novel_rewards"]["groups"].values() for c in CRITERIA)
    if env_name == "gridworld":  # a second run keeps every finished stage; another config is refused
        before = {p: p.stat().st_mtime_ns for p in (tmp_path / "stages").iterdir()}
        logs = []
        PaperRun(make_preset(env_name, "toy"), tmp_path, log=logs.append).run()
        assert all(f"[{stage}] finished earlier: kept" in logs for stage in STAGES)
        assert {p: p.stat().st_mtime_ns for p in (tmp_path / "stages").iterdir()} == before
        # --until: the stages up to it, and nothing after (a later call goes on from there).
        part = tmp_path / "until"
        assert set(PaperRun(make_preset(env_name, "toy"), part, log=logs.append).run(until="goal_models")) == {
            "goal_models"}
        assert [p.name for p in (part / "stages").iterdir()] == ["goal_models.json"] and not (part / "crl").exists()
        with pytest.raises(ValueError, match="unknown until"):
            PaperRun(make_preset(env_name, "toy"), part).run(until="heatmaps")
        with pytest.raises(ValueError, match="another config .*seeds"):
            run_toy(env_name, tmp_path, seeds=3)
        # A novel-reward stage killed before its end continues from the adaptations it had finished.
        (tmp_path / "stages" / "novel_rewards.json").unlink()
        table = (tmp_path / "novel_rewards.json").read_text()
        logs = []
        PaperRun(make_preset(env_name, "toy"), tmp_path, log=logs.append).run()
        kept = [line for line in logs if "finished earlier, kept" in line and " run " in line]
        assert len(kept) == len(list((tmp_path / "novel_rewards_runs").iterdir())) == 2 * 4  # 4 agents x 2 seeds
        assert (tmp_path / "novel_rewards.json").read_text() == table
        # ... and from the rewards it had finished within an adaptation.
        (tmp_path / "stages" / "novel_rewards.json").unlink()
        entry_path = sorted((tmp_path / "novel_rewards_runs").iterdir())[0]
        entry = json.loads(entry_path.read_text())
        kept_rewards = list(entry["criteria"])[:2]
        entry["criteria"] = {r: entry["criteria"][r] for r in kept_rewards}
        entry_path.write_text(json.dumps(entry))
        logs = []
        PaperRun(make_preset(env_name, "toy"), tmp_path, log=logs.append).run()
        assert f"2 of {len(env.rewards)} rewards finished earlier, kept" in "\n".join(logs)
        assert set(json.loads(entry_path.read_text())["criteria"]) == set(env.rewards)
        assert (tmp_path / "novel_rewards.json").read_text() == table



def test_budget_flags_set_every_space_alike_and_refuse_bad_values():
    base = make_preset("maze", "cpu")
    config = with_budgets(base, seeds=1, goal_updates=300, pretrain_env_steps=250_000)
    assert (config.seeds, config.lattice_updates, config.paper_updates, config.pretrain_env_steps) == (
        1, 300, 300, 250_000)  # fmt: skip
    assert with_budgets(base) == base
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match=r"--seeds must be (a positive|an) int"):
            with_budgets(base, seeds=bad)


def test_pretraining_evaluates_about_twenty_times_and_never_less_often_than_every_five_chunks():
    """The cpu presets' agents evaluate (and checkpoint) every 5 chunks or at about ``PRETRAIN_POINTS`` points:
    GridWorld's 200 chunks every 10, the maze's 391 every 20, FetchPush's 196 every 10 (20 points each); a short
    run every 5."""
    for env_name, chunks, every in (("gridworld", 200, 10), ("maze", 391, 20), ("fetchpush", 196, 10)):
        config = make_preset(env_name, "cpu")
        crl = config.crl
        assert -(-config.pretrain_env_steps // (crl.env_steps_per_update * crl.updates_per_chunk)) == chunks
        assert pretrain_every(crl, config.pretrain_env_steps) == every
        assert PRETRAIN_POINTS <= -(-chunks // every) <= PRETRAIN_POINTS + 1
    toy = make_preset("maze", "toy")
    assert pretrain_every(toy.crl, toy.pretrain_env_steps) == 5
    assert pretrain_every(make_preset("maze", "cpu").crl, 64_000) == 5  # 50 chunks: every 5, as before


def test_fetchpush_runs_on_one_camera_everywhere():
    """FetchPush's presets use the workspace camera for the goal models, the agents and the evaluation alike;
    ``--camera`` changes all three and is refused for other envs."""
    for name in ("cpu", "paper"):
        config = make_preset("fetchpush", name)
        assert {config.env.camera, config.goal_model.env.camera, config.crl.env.camera} == {"workspace"}
        crl = with_camera(config, "crl")
        assert {crl.env.camera, crl.goal_model.env.camera, crl.crl.env.camera} == {"crl"}
        assert with_camera(config, None) == config
    with pytest.raises(ValueError, match="fetchpush only"):
        with_camera(make_preset("maze", "cpu"), "crl")


def test_agent_flags_set_every_agent_and_are_recorded(tmp_path):
    """``--layer-norm`` and ``--explore-epsilon`` change every agent of the run (one CRL config for all of them) and
    nothing else, refuse an impossible probability, and are part of the recorded config: a folder of a run
    without them refuses one with them."""
    tuned = make_preset("gridworld", "cpu").crl  # learn.crl.config.CPU_SMALL_TUNED
    assert (tuned.network.layer_norm, tuned.explore_epsilon) == (True, 0.7)
    base = make_preset("maze", "cpu")
    assert base.crl.network.layer_norm is False and with_agents(base) == base
    config = with_agents(base, layer_norm=True, explore_epsilon=0.3)
    assert (config.crl.network.layer_norm, config.crl.explore_epsilon) == (True, 0.3)
    assert dataclasses.replace(config, crl=base.crl) == base
    assert with_agents(config, layer_norm=False, explore_epsilon=base.crl.explore_epsilon) == base
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="--explore-epsilon must be in"):
            with_agents(base, explore_epsilon=bad)
    write_record(tmp_path / "paper_run.json", config_record(base))
    with pytest.raises(ValueError, match="another config.*layer_norm"):
        PaperRun(with_agents(base, layer_norm=True), tmp_path, log=lambda _: None).run()


def test_the_demos_goal_model_runs_are_valid_configs(tmp_path):
    """``make demo``'s goal-model runs (and ``--quick``'s) build: every space at the same number of updates, in
    chunks that divide it (160 updates once failed only after the demo had started)."""
    from eval.goal_demo import GoalDemoConfig, train_config

    for config in (GoalDemoConfig(), dataclasses.replace(GoalDemoConfig(), updates=100)):
        runs = [train_config(config, kind, r, tmp_path) for kind in ("lattice", "paper", "paper_usage")
                for _, r in config.ranges]  # fmt: skip
        assert [type(t.goal_space).kind for t in runs[::2]] == ["lattice", "paper", "paper_usage"]
        assert {t.updates for t in runs} == {config.updates} and all(t.updates % t.chunk == 0 for t in runs)
    with pytest.raises(ValueError, match="multiple of chunk"):
        from learn.goals.train import TrainConfig

        TrainConfig(updates=160, chunk=100)
