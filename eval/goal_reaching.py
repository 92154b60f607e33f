"""Which goals a pretrained GridWorld agent misses: ``python -m eval.goal_reaching --run DIR [--episodes 4096]
[--out FILE]``.

Plays ``--episodes`` episodes of the original goal-reaching task (start and goal drawn by the env) with the agent
sampling its policy and again taking its mode, and reports success by the shortest-path distance from start to
goal (in moves), by the goal's room, by the start's and the goal's rooms, within a room or across rooms, and how
often a failed episode was stuck (visited at most a few cells) or wandered. Positions and the map are the
evaluation's, never the agent's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.gridworld_warp.env import bfs_distances
from envs.rollout import rollout
from learn.cli import check_writable_file, run_cli
from learn.crl.run import load_run
from learn.crl.trainer import Trainer


def play(env, agent, key, steps: int) -> dict:
    """One episode per env: start and goal cells, whether and when the goal was reached, distinct cells visited."""

    def record(state, action, nxt):
        return nxt.reward > 0, nxt.terminated | nxt.truncated, env.cell_index(nxt.final_pos)

    first = env.reset(key)
    # The agent (its parameters) is an argument, not a closed-over constant (docs/architecture.md).
    run = jax.jit(lambda a, k, s: rollout(env, a.policy(), k, steps, s, record))
    _, (reached, done, cells) = run(agent, key, first)
    ended = jnp.cumsum(done, axis=0) - done > 0  # an earlier step ended the first episode
    success = jnp.any(reached & ~ended, axis=0)
    live = np.asarray(~ended)  # bool[T, E]: steps of the first episode
    cells = np.asarray(cells)
    visited = np.array([len(np.unique(cells[live[:, e], e])) for e in range(cells.shape[1])])
    return {"start": np.asarray(env.cell_index(first.pos)), "goal": np.asarray(env.cell_index(first.goal_pos)),
            "success": np.asarray(success), "visited": visited}  # fmt: skip


def breakdown(env, result: dict) -> dict:
    """Success rates by distance bin, goal room and passage crossing; failures stuck or wandering."""
    layout = env.layout
    dist = bfs_distances(layout)[result["start"], result["goal"]]
    success = result["success"].astype(float)
    rooms = layout.room_ids.reshape(-1)
    names = {i: n for i, n in enumerate(layout.room_names)}
    out = {"success": float(success.mean()), "episodes": int(len(success)), "by_distance": {}, "by_goal_room": {}}
    for lo, hi in ((1, 5), (6, 10), (11, 15), (16, 20), (21, 25), (26, 40)):
        sel = (dist >= lo) & (dist <= hi)
        if sel.any():
            out["by_distance"][f"{lo}-{hi}"] = {"n": int(sel.sum()), "success": float(success[sel].mean())}
    for room in sorted(set(rooms[result["goal"]].tolist())):
        sel = rooms[result["goal"]] == room
        name = names.get(room, "passage/other")
        out["by_goal_room"][name] = {"n": int(sel.sum()), "success": float(success[sel].mean())}
    out["by_room_pair"] = {}  # "start room -> goal room": how often, and how often reached
    for a in sorted(set(rooms[result["start"]].tolist())):
        for b in sorted(set(rooms[result["goal"]].tolist())):
            sel = (rooms[result["start"]] == a) & (rooms[result["goal"]] == b)
            if sel.any():
                key = f"{names.get(a, 'passage/other')} -> {names.get(b, 'passage/other')}"
                out["by_room_pair"][key] = {"n": int(sel.sum()), "success": float(success[sel].mean())}
    same = rooms[result["start"]] == rooms[result["goal"]]
    out["same_room"] = {"n": int(same.sum()), "success": float(success[same].mean()) if same.any() else None}
    out["other_room"] = {"n": int((~same).sum()), "success": float(success[~same].mean()) if (~same).any() else None}
    failed = ~result["success"]
    out["failures_stuck"] = float((result["visited"][failed] <= 4).mean()) if failed.any() else None
    return out


def main(argv=None) -> dict:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a learn.crl.train output folder (GridWorld)")
    parser.add_argument("--episodes", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the JSON here")
    args = parser.parse_args(argv)

    def run():
        if args.out:
            check_writable_file(args.out)
        cfg, space, state = load_run(args.run)
        if cfg.env_name != "gridworld":
            raise ValueError(f"--run {args.run} is a {cfg.env_name} run; this breakdown is GridWorld's")
        env = envs.make(cfg.eval_env, num_envs=args.episodes)
        result = {}
        for mode, deterministic in (("sampled", False), ("mode", True)):
            agent = Trainer(cfg, space).agent(state, deterministic=deterministic)
            result[mode] = breakdown(env, play(env, agent, jax.random.key(args.seed), env.spec.episode_length))
            print(f"{mode}: {json.dumps(result[mode])}")
        if args.out:
            args.out.write_text(json.dumps(result, indent=1))
        return result

    return run_cli(run)


if __name__ == "__main__":
    main()
