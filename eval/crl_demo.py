"""The CRL part of the demo: pretrain an agent on observational goals and one on the lattice goal space's
latent goals, then adapt both to every novel reward and score them by the paper's criteria."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import numpy as np

from envs import make
from eval.criteria import CRITERIA, normalise, star_plot, summarise
from eval.novel_rewards import NovelRewardConfig, adapt_and_evaluate
from learn.crl import PRESETS
from learn.crl.agent import make_agent
from learn.crl.train import TrainArgs, train


@dataclasses.dataclass(frozen=True)
class CRLDemoConfig:
    """Budgets of the demo's pretraining and novel-reward runs."""

    max_wall_s: float = 90.0
    """Pretraining wall time per agent."""
    goal_batch_size: int = 32
    """Trajectories per joint goal-space update during CRL (the lattice arrives pretrained on diverse data)."""
    seeds: int = 1
    novel: NovelRewardConfig = NovelRewardConfig(budget=4000, refine_steps=300)


def run_crl_demo(out: Path, lattice, config: CRLDemoConfig = CRLDemoConfig(), log=print) -> dict:
    """``lattice = (space, params)``: the goal space pretrained on diverse data (it keeps training jointly)."""
    space, goal_params = lattice
    agents = {}
    base = PRESETS["gridworld"]["cpu-small"]
    for name, goals, gs, gp in (("observational", "observational", None, None), ("ours", "latent_single", space,
                                                                                   goal_params)):  # fmt: skip
        cfg = dataclasses.replace(base, goals=goals, goal_batch_size=config.goal_batch_size)
        shutil.rmtree(out / f"crl_{name}", ignore_errors=True)  # the demo regenerates its outputs
        args = TrainArgs(crl=cfg, out=out / f"crl_{name}", max_wall_s=config.max_wall_s, eval_every=5,
                         ckpt_every=50)  # fmt: skip
        log(f"CRL pretraining ({name} goals) for {config.max_wall_s:.0f} s")
        curve, state = train(args, gs, verbose=False, goal_params=gp)
        last = curve[-1]
        log(f"  success {last['success']:.3f} after {last['env_steps']:,} env steps, {last['wall_s']:.0f} s")
        agents[name] = (cfg, gs, state)
    (out / "pretrain.json").write_text((out / "crl_ours" / "pretrain.json").read_text())
    (out / "pretrain_observational.json").write_text((out / "crl_observational" / "pretrain.json").read_text())

    per_agent = {}
    for name, (cfg, gs, state) in agents.items():
        _, nets, _ = make_agent(cfg, gs)
        env_kwargs = cfg.env_kwargs
        reward_names = list(make(cfg.env, num_envs=1, **env_kwargs).rewards)
        log(f"novel rewards ({name}): {len(reward_names)} rewards x {config.seeds} seeds")
        runs = [adapt_and_evaluate(cfg.env, env_kwargs, nets, state.params, gs, state.goal_params, reward_names,
                                   jax.random.key(100 + seed), config.novel) for seed in range(config.seeds)]
        per_agent[name] = {r: summarise([run[r] for run in runs]) for r in reward_names}
    env = make(base.env, num_envs=1, **base.env_kwargs)
    table = {r: {"category": env.rewards[r].category, **{a: per_agent[a][r] for a in per_agent}} for r in env.rewards}
    (out / "novel_rewards.json").write_text(json.dumps(table, indent=1))
    groups = {}
    for agent in per_agent:
        for cat in ("spatial", "observational"):
            rows = [table[r][agent] for r in table if table[r]["category"] == cat]
            groups[f"{agent} / {cat}"] = {c: float(np.mean([row[c][0] for row in rows])) for c in CRITERIA}
    star_plot(normalise(groups), out / "novel_rewards_star.png", "GridWorld: novel rewards")
    lines = ["| group | " + " | ".join(CRITERIA) + " |", "|---|" + "---|" * len(CRITERIA)]
    lines += [f"| {g} | " + " | ".join(f"{row[c]:.3f}" for c in CRITERIA) + " |" for g, row in groups.items()]
    (out / "novel_rewards.md").write_text("\n".join(lines) + "\n")
    return {"groups": groups, "pretrain": {a: json.loads((out / f"crl_{a}" / "pretrain.json").read_text())[-1]
                                           for a in agents}}  # fmt: skip
