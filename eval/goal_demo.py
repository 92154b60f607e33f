"""The goal-model part of the demo: train goal spaces on GridWorld's diverse data, then diagnostics, the
traversal figure, heatmaps and the reward-encoding AUC table, for a long- and a short-range LiDAR.

Also a command of its own, to compare the goal spaces at a larger equal budget: ``python -m eval.goal_demo
--spaces lattice paper paper_usage --updates 1000 --out runs/goal_spaces/gridworld`` (every space on the same
data, seed and labelling; ``--long-range-only`` skips the short-range LiDAR).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
from pathlib import Path

import jax

import envs
from eval.goal_eval import auc_markdown, reward_encoding, traversal_figure, write_json
from learn.cli import check_writable, run_cli
from learn.goals import (
    LatticeConfig,
    ObservationalConfig,
    PaperConfig,
    PaperUsageConfig,
    RewardEncodingConfig,
    make_goal_space,
)
from learn.goals.labels import LABELS, Labels
from learn.goals.train import TrainConfig, make_env, train


@dataclasses.dataclass(frozen=True)
class GoalDemoConfig:
    """Sizes of the demo's goal-model runs (small enough for a laptop CPU)."""

    updates: int = 150
    """Updates of every goal space (the same optimisation budget for the lattice and the paper's space). The
    paper's GRU space is the demo's slow part (1.3 updates/s against the lattice's 16, and 10 s per reward to
    encode): at 200 the whole ``make demo`` took 14:50, too close to its 15 minutes. The
    paper's spaces are trained on the first range only."""
    spaces: tuple[str, ...] = ("lattice", "paper")
    """The trained goal spaces (``lattice``, which every run has, ``paper``, ``paper_usage``); the observational
    space needs no training and is always compared."""
    paper_warmup_fraction: float = 0.05
    """Warm-up as a fraction of the run, as in the paper (50k of 1M env steps)."""
    ranges: tuple[tuple[str, float], ...] = (("long_range", 20.0), ("short_range", 3.0))
    num_trajectories: int = 2000
    reward_train: int = 20000
    reward_test: int = 10000
    labels: Labels = "content"
    """The labelling of the goal models' training pairs (``learn/goals/labels.py``)."""
    seed: int = 0
    traverse_every_space: bool = False
    """Draw the traversal figure for every trained space (a row each); otherwise for the lattice alone. The paper
    spaces' gradient join costs about a minute per space on this CPU (5 levels, 8 starts x 200 ascent steps),
    which ``make demo`` cannot spend within its 15 minutes; ``python -m eval.goal_demo`` draws them all."""

    def __post_init__(self):
        spaces = tuple(self.spaces)
        unknown = sorted(set(spaces) - set(TRAINED))
        if unknown or "lattice" not in spaces or len(set(spaces)) != len(spaces):
            raise ValueError(f"spaces must be distinct names among {', '.join(TRAINED)}, with lattice; got "
                             f"{', '.join(spaces) or 'none'}")  # fmt: skip
        object.__setattr__(self, "spaces", spaces)


TRAINED = ("lattice", "paper", "paper_usage")
"""The goal spaces the demo trains."""


def train_config(config: GoalDemoConfig, kind: str, max_range: float, out: Path) -> TrainConfig:
    """The goal-model run of space ``kind`` (one of :data:`TRAINED`) at LiDAR range ``max_range``:
    ``config.updates`` updates (the paper's spaces warmed up for ``paper_warmup_fraction`` of them), evaluated at
    the end."""
    if kind in ("paper", "paper_usage"):
        warmup = int(config.paper_warmup_fraction * config.updates * PaperConfig().env_steps_per_update)
        goal = (PaperConfig if kind == "paper" else PaperUsageConfig)(warmup_env_steps=warmup)
    elif kind == "lattice":
        goal = LatticeConfig()
    else:
        raise ValueError(f"unknown goal space {kind!r}; the demo trains {', '.join(TRAINED)}")
    return TrainConfig(env=envs.make_config("gridworld", max_range=max_range), goal_space=goal, labels=config.labels,
                       updates=config.updates, eval_every=config.updates, chunk=math.gcd(100, config.updates),
                       num_trajectories=config.num_trajectories, seed=config.seed, out=out)  # fmt: skip


def run_goal_demo(out: Path, config: GoalDemoConfig = GoalDemoConfig(), log=print) -> dict:
    """Train, evaluate and write everything under ``out`` (the demo's ``gridworld/`` folder)."""
    results = {}
    for range_name, max_range in config.ranges:
        folder = out / range_name
        spaces = {}
        trained = {}
        diagnostics = {}
        first = range_name == config.ranges[0][0]
        for kind in config.spaces:
            if kind != "lattice" and not first:
                continue
            log(f"{range_name}: training the {kind} goal space for {config.updates} updates ({config.labels} labels)")
            tcfg = train_config(config, kind, max_range, folder / f"goal_model_{kind}")
            shutil.rmtree(tcfg.out, ignore_errors=True)  # the demo regenerates its outputs
            space, params, history = train(tcfg, log=log)
            diagnostics[kind] = {"updates": config.updates, "wall_s": history[-1]["wall_s"],
                                 **history[-1]["diagnostics"]}  # fmt: skip
            trained[kind] = (space, params)
            if kind == "lattice":
                spaces["lattice_join"] = (space, params, RewardEncodingConfig(method="join"))
                spaces["lattice_optimise"] = (space, params, None)
            else:
                spaces[kind] = (space, params, None)
        traversed = trained if config.traverse_every_space else {"lattice": trained["lattice"]}
        log(f"{range_name}: traversing the hierarchy in {', '.join(traversed)}")
        traversal = traversal_figure(make_env(tcfg), traversed, jax.random.key(config.seed), folder / "traversal.png")
        env = envs.make("gridworld", max_range=max_range)
        spaces["observational"] = (make_goal_space(ObservationalConfig(), env.spec.obs_shape), {}, None)
        log(f"{range_name}: encoding {len(env.rewards)} rewards into goals of {len(spaces)} goal spaces")
        table = reward_encoding(env, spaces, jax.random.key(config.seed + 1), config.reward_train, config.reward_test,
                                out=folder / "rewards")  # fmt: skip
        columns = list(spaces)
        summary = {r: {"category": row["category"], "lattice": row["lattice_join"],
                       **{k: row[k] for k in TRAINED[1:] if k in row}, "observational": row["observational"],
                       "labels": config.labels} for r, row in table.items()}  # fmt: skip
        write_json(folder / "reward_encoding_all.json", table)
        write_json(folder / "diagnostics.json", diagnostics)
        write_json(folder / "traversal.json", traversal)
        (folder / "reward_encoding.md").write_text(auc_markdown(table, columns, f"GridWorld, {range_name} LiDAR"))
        results[range_name] = {"summary": summary, "table": table, "diagnostics": diagnostics, "spaces": trained}
    long = next(iter(results))
    write_json(out / "reward_encoding.json", results[long]["summary"])
    write_json(out / "diagnostics.json", {r: v["diagnostics"] for r, v in results.items()})
    (out / "reward_encoding.md").write_text("".join(
        (out / name / "reward_encoding.md").read_text() + "\n" for name, _ in config.ranges
    ))  # fmt: skip
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m eval.goal_demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--spaces", nargs="+", default=list(GoalDemoConfig.spaces), choices=TRAINED,
                        help="trained goal spaces (lattice always; observational is always compared)")
    parser.add_argument("--updates", type=int, default=GoalDemoConfig.updates, help="updates of every space")
    parser.add_argument("--labels", default=GoalDemoConfig.labels, choices=LABELS)
    parser.add_argument("--seed", type=int, default=GoalDemoConfig.seed)
    parser.add_argument("--long-range-only", action="store_true", help="skip the short-range LiDAR")
    parser.add_argument("--out", type=Path, default=Path("runs/goal_spaces/gridworld"))
    args = parser.parse_args(argv)

    def work():
        config = GoalDemoConfig(updates=args.updates, spaces=tuple(args.spaces), labels=args.labels,
                                seed=args.seed, traverse_every_space=True)  # fmt: skip
        if args.long_range_only:
            config = dataclasses.replace(config, ranges=config.ranges[:1])
        check_writable(args.out)
        results = run_goal_demo(args.out, config)
        write_json(args.out / "goal_demo_config.json", dataclasses.asdict(config))
        for range_name, result in results.items():
            print(f"{range_name}: diagnostics {result['diagnostics']}")
        print((args.out / "reward_encoding.md").read_text())

    run_cli(work)


if __name__ == "__main__":
    main()
