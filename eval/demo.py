"""The main job, ``make demo``: the GridWorld pipeline at a size that runs on a laptop CPU.

Writes PNGs and JSON under ``--out`` (default ``runs/demo``), in ``gridworld/``:

- ``rollouts.{png,json}``: the map, LiDAR rays, a random and a shortest-path agent;
- per LiDAR range (``long_range/``, ``short_range/``): goal-model training (TensorBoard, checkpoints),
  ``diagnostics.json``, ``traversal.png``, ``rewards/reward_<name>.png`` heatmaps, ``reward_encoding.md``;
- ``reward_encoding.json`` (long range: lattice, paper, observational), ``reward_encoding.md`` (both ranges, all
  spaces)
  and ``diagnostics.json``;
- CRL pretraining of an observational-goal agent and one each on the lattice's and the paper space's latent goals
  (``crl_*/``, ``pretrain.json``: each agent's curve), then adaptation to every novel reward:
  ``novel_rewards.{json,md}`` and the star plot ``novel_rewards_star.png``;

and ``maze/frames.png``: the maze's goal image and first-person frames along a random trajectory.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from rich.console import Console

from envs.maze_raster import save_frame_strip
from eval.crl_demo import CRLDemoConfig, run_crl_demo
from eval.goal_demo import GoalDemoConfig, run_goal_demo
from eval.goal_eval import category_means
from eval.gridworld_demo import env_figures
from eval.novel_rewards import NovelRewardConfig
from eval.novel_table import group_means_text
from learn.cli import start_command


def main(argv=None) -> None:
    start_command()  # a command starts here (learn/cli.py)
    parser = argparse.ArgumentParser(description="Run the demo pipeline and write its figures.")
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--quick", action="store_true", help="tiny sizes, to check the pipeline end to end")
    args = parser.parse_args(argv)
    console = Console()
    start = time.perf_counter()
    grid = args.out / "gridworld"
    grid.mkdir(parents=True, exist_ok=True)
    with console.status("GridWorld: random and shortest-path agents"):
        stats = env_figures(grid)
    console.print(f"[bold]GridWorld agents[/]: {json.dumps(stats['agents'])}")

    maze_dir = args.out / "maze"
    maze_dir.mkdir(parents=True, exist_ok=True)
    with console.status("Maze: a strip of first-person frames"):
        save_frame_strip(maze_dir / "frames.png", num_frames=18)
    console.print(f"[bold]Maze[/]: frames along a random trajectory in {maze_dir / 'frames.png'}")

    goal_config = GoalDemoConfig()
    if args.quick:
        goal_config = dataclasses.replace(goal_config, updates=100, num_trajectories=200,
                                          reward_train=2000, reward_test=2000)  # fmt: skip
    results = run_goal_demo(grid, goal_config, log=console.print)
    for range_name, result in results.items():
        spaces = [k for k in next(iter(result["summary"].values())) if k not in ("category", "labels")]
        for cat, means in category_means(result["summary"], spaces).items():
            text = "  ".join(f"{k} {v:.3f}" for k, v in means.items() if v is not None)
            console.print(f"[bold]{range_name}[/] {cat:<13} mean AUC: {text}")
    console.print((grid / "reward_encoding.md").read_text())

    crl_config = CRLDemoConfig()
    if args.quick:
        novel = NovelRewardConfig(budget=2000, generator_steps=50, eval_episodes=20)
        crl_config = CRLDemoConfig(pretrain_env_steps=32_000, novel=novel)
    long = results[next(iter(results))]
    crl = run_crl_demo(grid, {k: long["spaces"][k] for k in ("lattice", "paper") if k in long["spaces"]}, crl_config,
                       log=console.print)  # fmt: skip
    console.print(f"[bold]CRL pretraining[/] (final success): {json.dumps(crl['pretrain'])}")
    console.print(group_means_text(grid / "novel_rewards.md"))
    console.print(f"demo finished in {time.perf_counter() - start:.0f} s; outputs under {args.out}/")


if __name__ == "__main__":
    main()
