"""The CRL part of the demo: pretrain an agent on observational goals and one each on the lattice's and the paper
space's latent goals, then adapt all to every novel reward and score them by the paper's criteria."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from eval.novel_rewards import NovelRewardConfig
from eval.novel_table import novel_reward_table
from learn.crl import preset
from learn.crl.config import GoalMode
from learn.crl.run import TrainArgs, train


@dataclasses.dataclass(frozen=True)
class CRLDemoConfig:
    """Budgets of the demo's pretraining and novel-reward runs (the same for every agent)."""

    pretrain_env_steps: int = 192_000
    """Pretraining env steps per agent (3,000 updates of 64 at the ``cpu-small`` preset): the same experience and
    the same number of updates for every agent, however fast its goal space runs. 320,000 took ``make demo`` past
    its 15 minutes (goal success observational / lattice / paper 0.34 / 0.46 / 0.11 there, 0.36 /
    0.40 / 0.10 at this budget)."""
    latent_goals: GoalMode = "latent_sequence"
    """How the latent-goal agents relabel: with single observations and with sequences encoded by their space."""
    train_goal_space: bool = False
    """The goal spaces arrive pretrained on diverse data; kept fixed during CRL by default (joint training, as in the
    paper's A.4, costs about 4x the CRL update time here)."""
    goal_batch_size: int = 32
    """Trajectories per joint goal-space update during CRL (with ``train_goal_space``)."""
    novel: NovelRewardConfig = NovelRewardConfig(budget=4000, generator_steps=300)


def run_crl_demo(out: Path, spaces: dict, config: CRLDemoConfig = CRLDemoConfig(), log=print) -> dict:
    """``spaces = {name: (space, params)}``: the goal spaces pretrained on diverse data (fixed during CRL unless
    ``config.train_goal_space``), each getting its own agent beside the observational one."""
    agents = {}
    base = preset("gridworld", "cpu-small")
    entries = [("observational", "observational", None, None)]
    entries += [(name, config.latent_goals, space, params) for name, (space, params) in spaces.items()]
    for name, goals, gs, gp in entries:
        cfg = dataclasses.replace(base, goals=goals, goal_batch_size=config.goal_batch_size,
                                  train_goal_space=config.train_goal_space)
        shutil.rmtree(out / f"crl_{name}", ignore_errors=True)  # the demo regenerates its outputs
        args = TrainArgs(crl=cfg, out=out / f"crl_{name}", total_env_steps=config.pretrain_env_steps, max_wall_s=0,
                         eval_every=5, ckpt_every=50)  # fmt: skip
        log(f"CRL pretraining ({name} goals) for {config.pretrain_env_steps:,} env steps")
        curve, state = train(args, gs, verbose=False, goal_params=gp)
        last = curve[-1]
        log(f"  success {last['success']:.3f} after {last['env_steps']:,} env steps, {last['wall_s']:.0f} s")
        agents[name] = [(cfg, gs, state)]
    pretrain = {a: json.loads((out / f"crl_{a}" / "pretrain.json").read_text()) for a in agents}
    (out / "pretrain.json").write_text(json.dumps(pretrain, indent=1))
    result = novel_reward_table(agents, out, config.novel, log=log, title="GridWorld: novel rewards")
    return {"groups": result["groups"], "pretrain": {a: curve[-1] for a, curve in pretrain.items()}}
