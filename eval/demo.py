"""The main job, ``make demo``: the GridWorld pipeline at a size that runs on a laptop CPU.

Writes PNGs and JSON under ``--out`` (default ``runs/demo``): ``gridworld/rollouts.{png,json}`` (the map, LiDAR
rays, a random and a shortest-path agent).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rich.console import Console

from eval.gridworld_demo import env_figures


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Run the demo pipeline and write its figures.")
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    args = parser.parse_args(argv)
    console = Console()
    start = time.perf_counter()
    grid = args.out / "gridworld"
    grid.mkdir(parents=True, exist_ok=True)
    with console.status("GridWorld: random and shortest-path agents"):
        stats = env_figures(grid)
    console.print(f"[bold]GridWorld agents[/]: {json.dumps(stats['agents'])}")
    console.print(f"wrote {grid}/rollouts.png in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
