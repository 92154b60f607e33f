"""``eval.goal_reaching``: the breakdown of which GridWorld goals an agent reaches."""

from __future__ import annotations

import jax
import numpy as np
from flax import struct

import envs
from envs.gridworld_warp.env import bfs_distances
from eval.goal_reaching import breakdown, play


@struct.dataclass
class ShortestPath:
    """A scripted agent with the trained agent's ``policy()``: the map's shortest path to each env's goal."""

    env: object = struct.field(pytree_node=False)

    def policy(self):
        act = self.env.shortest_path_policy()
        return lambda state, key: act(state)


def test_shortest_paths_reach_every_goal_and_the_breakdown_counts_them():
    env = envs.make("gridworld", num_envs=256)
    result = play(env, ShortestPath(env), jax.random.key(0), env.spec.episode_length)
    out = breakdown(env, result)
    assert out["episodes"] == 256 and out["success"] == 1.0
    dist = bfs_distances(env.layout)[result["start"], result["goal"]]
    assert sum(b["n"] for b in out["by_distance"].values()) == int(np.sum((dist >= 1) & (dist <= 40)))
    pairs = out["by_room_pair"]
    assert sum(p["n"] for p in pairs.values()) == 256
    assert {"a -> a", "a -> d", "d -> a"} <= set(pairs) and all(p["success"] == 1.0 for p in pairs.values())
    assert out["same_room"]["n"] + out["other_room"]["n"] == 256
    assert out["failures_stuck"] is None  # no failures


def test_failures_are_counted_by_room_pair_and_stuck():
    env = envs.make("gridworld", num_envs=4)
    rooms = env.layout.room_ids.reshape(-1)
    a = int(np.flatnonzero(rooms == env.layout.room_names.index("a"))[0])
    d = int(np.flatnonzero(rooms == env.layout.room_names.index("d"))[0])
    result = {"start": np.array([a, a, d, d]), "goal": np.array([d, d, a, d + 1]),
              "success": np.array([True, False, False, True]), "visited": np.array([30, 2, 20, 2])}  # fmt: skip
    out = breakdown(env, result)
    assert out["success"] == 0.5
    assert out["by_room_pair"]["a -> d"] == {"n": 2, "success": 0.5}
    assert out["by_room_pair"]["d -> a"] == {"n": 1, "success": 0.0}
    assert out["failures_stuck"] == 0.5  # of the two failures, one visited at most 4 cells
