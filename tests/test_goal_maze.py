"""The goal model on the maze: observation ids, random-action diverse data, training config, a tiny learning
run of the lattice space on maze images with its diagnostics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import diverse
from envs.diverse import collect
from envs.maze_raster import MazeConfig
from eval.goal_curve import curve_config
from learn.goals import LatticeConfig, PairConfig, make_goal_space
from learn.goals.diagnostics import heldout_pair_metrics, run_diagnostics
from learn.goals.train import TrainConfig, default_config, make_data, make_env, make_update, parse, shift_images, train

TINY_MAZE = MazeConfig(image_size=40)
"""The default 9x9 maze (four rooms) at 40x40 pixels: the smallest size the Nature CNN takes is 36."""


# ------------------------------------------------------------------------------------------- observation ids
@pytest.fixture(scope="module")
def maze():
    return envs.make("maze", num_envs=4, image_size=40)


def test_observation_ids_bin_pose(maze):
    """Same pose, same id; another sub-cell or another heading bin, another id; ``final`` reads the final pose."""
    assert maze.num_heading_bins == 12  # 2 turn steps of pi / 12 per bin
    state = maze.reset(jax.random.key(0))
    pos = jnp.array([[1.3, 1.3], [1.3, 1.3], [1.3, 1.7], [2.3, 1.3]], jnp.float32)  # (x, y)
    heading = jnp.array([0.1, 0.1 + 2 * math.pi, 0.1, 0.1], jnp.float32)
    state = state.replace(pos=pos, heading=heading, final_pos=pos[::-1], final_heading=heading + 0.6)
    ids = np.asarray(maze.observation_ids(state))
    assert ids[0] == ids[1], "a heading and the same heading + 2 pi are one pose"
    assert len({ids[0], ids[2], ids[3]}) == 3, "half a cell down and a cell right are other sub-cells"
    # x = 1.3 -> sub-column 2, y = 1.3 -> sub-row 2; W = 9 cells -> 18 sub-columns; heading 0.1 -> bin 0.
    assert ids[0] == (2 * 18 + 2) * 12 + 0
    turned = np.asarray(maze.pose_ids(pos[:1], jnp.array([0.1 + math.pi / 6])))  # one bin further (30 degrees)
    assert turned[0] == ids[0] + 1
    final = np.asarray(maze.observation_ids(state, final=True))
    np.testing.assert_array_equal(final, np.asarray(maze.pose_ids(pos[::-1], heading + 0.6)))
    assert final[3] == ids[0] + 1  # 0.1 + 0.6 rad is in bin 1


def test_id_poses_cover_every_id_once(maze):
    pos, heading, ids = maze.id_poses()
    assert len(ids) == len(maze.layout.free_cells) * 4 * 12 == len(np.unique(ids))
    np.testing.assert_array_equal(np.asarray(maze.pose_ids(jnp.asarray(pos), jnp.asarray(heading))), ids)
    assert ids.min() >= 0 and ids.max() < maze.num_observation_ids
    assert float(maze.clearance(jnp.asarray(pos)).min()) >= maze.config.agent_radius, "poses in the free region"


# ---------------------------------------------------------------------------------------------- diverse data
def test_collect_trajectories_never_cross_an_episode_end():
    """Short episodes and goal termination are overridden; consecutive ids are neighbours in (sub-row,
    sub-column, heading bin), as one action moves at most 0.25 cells and turns 15 degrees (a reset would jump)."""
    env = envs.make("maze", image_size=40, episode_length=5)
    obs, ids = collect(env, jax.random.key(0), num=10, length=16, max_envs=4)
    assert obs.shape == (10, 16, 40, 40, 3) and obs.dtype == jnp.uint8 and ids.shape == (10, 16)
    ids = np.asarray(ids)
    bins, sub_w = env.num_heading_bins, env.width * env.ID_CELL_SPLIT
    cell, turn = ids // bins, ids % bins
    d_row, d_col = np.abs(np.diff(cell // sub_w, axis=1)), np.abs(np.diff(cell % sub_w, axis=1))
    d_turn = np.abs((np.diff(turn, axis=1) + bins // 2) % bins - bins // 2)
    assert d_row.max() <= 1 and d_col.max() <= 1 and d_turn.max() <= 1
    assert len(np.unique(ids)) > 40, "random starts: the trajectories cover many ids"
    same = np.flatnonzero(np.diff(ids, axis=1).reshape(-1) == 0)  # no-op steps and small moves
    assert len(same) > 0
    # Equal arguments (another env object of the same config) get the kept collection; another key new data,
    # equal to a fresh collection's.
    again = collect(envs.make("maze", num_envs=3, image_size=40, episode_length=5), jax.random.key(0), num=10,
                    length=16, max_envs=4)  # fmt: skip
    assert again[0] is obs
    other = collect(env, jax.random.key(1), num=10, length=16, max_envs=4)
    assert bool((other[0] != obs).any())
    diverse.forget()
    fresh = collect(env, jax.random.key(0), num=10, length=16, max_envs=4)
    assert fresh[0] is not obs and bool((fresh[0] == obs).all()) and bool((fresh[1] == ids).all())


# -------------------------------------------------------------------------------------------------- config
def test_train_config_envs_and_flags():
    assert TrainConfig(env=envs.make_config("gridworld", max_range=3.0)).env.max_range == 3.0
    assert TrainConfig(env=TINY_MAZE).env.image_size == 40
    with pytest.raises(ValueError, match="env config"):
        TrainConfig(env="maze")
    with pytest.raises(ValueError, match="labels"):
        TrainConfig(labels="cells")
    config = parse(["--env", "maze", "--env.size", "11", "--updates", "20", "--chunk", "10"])
    assert (type(config.env).name, config.env.size, config.updates) == ("maze", 11, 20)
    assert config.num_trajectories == default_config("maze").num_trajectories == 1000
    assert config.labels == "content", "labels come from the observations by default"
    assert parse(["--env.max-range", "3"]).env.max_range == 3.0
    paper = parse(["--goal-space", "paper", "--goal-space.gru-size", "64", "--labels", "temporal"])
    assert (type(paper.goal_space).kind, paper.goal_space.gru_size, paper.labels) == ("paper", 64, "temporal")


# ------------------------------------------------------------------------------------------ a learning run
SMALL_GOAL = LatticeConfig(obs_features=64, hidden=64, lattice_dim=64, batch_size=128, learning_rate=1e-3,
                           pairs=PairConfig(max_x=8, max_y=32, max_pieces=6))  # fmt: skip


@pytest.fixture(scope="module")
def maze_run(tmp_path_factory):
    config = TrainConfig(env=TINY_MAZE, goal_space=SMALL_GOAL, labels="state", num_trajectories=64,
                         heldout_trajectories=16, trajectory_length=32, trajectories_per_update=4, updates=50, chunk=50,
                         eval_every=50, progress=False, out=tmp_path_factory.mktemp("goal_maze"))  # fmt: skip
    space, params, history = train(config, log=lambda _: None)
    _, held = make_data(make_env(config), config, jax.random.key(1))  # other held-out trajectories
    return config, space, params, history, held


def test_lattice_learns_on_maze_images(maze_run):
    """Seed 0, 50 updates: held-out accuracy 0.85 (negatives 0.69) against 0.54 (negatives 0.00) untrained."""
    config, space, params, history, (held_obs, held_ids, _) = maze_run
    held = history[-1]["diagnostics"]["heldout_pairs"]
    assert held["acc"] >= 0.8 and held["acc_neg"] >= 0.6, held
    assert held["acc_cross"] >= 0.75 and held["acc_single"] >= 0.7, held
    before = heldout_pair_metrics(space, space.init(jax.random.key(3)), jax.random.key(5), held_obs, held_ids)
    after = heldout_pair_metrics(space, params, jax.random.key(5), held_obs, held_ids)
    assert before["acc"] < 0.6 and before["acc_neg"] < 0.2, before
    assert after["acc"] > before["acc"] + 0.2, (before, after)


def test_maze_diagnostics_and_outputs(maze_run):
    config, space, params, history, (held_obs, held_ids, held_state) = maze_run
    diag = history[-1]["diagnostics"]
    assert diag["num_ids"] == 40 * 4 * 12  # every id of the default maze's 40 free cells has a probe
    assert 0.5 * diag["num_ids"] < diag["distinct_single_codes"] <= diag["num_ids"]
    assert set(diag["bag_auc"]) == {"room_0", "room_1", "room_2", "room_3", "mean"}
    assert diag["membership_auc"] > 0.8, diag["membership_auc"]
    summary = json.loads((config.out / "summary.json").read_text())
    assert summary["env"] == "maze" and summary["updates"] == 50 and summary["updates_per_s"] > 0
    assert summary["labels"] == "state"
    assert json.loads((config.out / "diagnostics.json").read_text())["num_ids"] == diag["num_ids"]
    # Without a probe world (an env with ids only): codes of one held-out observation per distinct id.
    bare = run_diagnostics(space, params, None, held_obs, held_ids, held_state, jax.random.key(2))
    assert bare["num_ids"] == len(np.unique(np.asarray(held_ids))) and "bag_auc" not in bare
    assert 0 < bare["distinct_single_codes"] <= bare["num_ids"]


# ------------------------------------------------------------------------------------------- augmentation
def test_shift_images_crops_each_image_at_its_own_offset():
    images = jax.random.randint(jax.random.key(0), (2, 3, 8, 8, 3), 0, 256).astype(jnp.uint8)  # u8[B, L, H, W, C]
    shifted = np.asarray(shift_images(jax.random.key(1), images, 2))
    assert shifted.shape == images.shape and shifted.dtype == np.uint8
    padded = np.pad(np.asarray(images), ((0, 0), (0, 0), (2, 2), (2, 2), (0, 0)), mode="edge")
    offsets = set()
    for b in range(2):
        for t in range(3):
            found = [(i, j) for i in range(5) for j in range(5)
                     if np.array_equal(padded[b, t, i : i + 8, j : j + 8], shifted[b, t])]  # fmt: skip
            assert found, f"image {b, t} is no shift of its original"
            offsets.add(found[0])
    assert len(offsets) > 1, "every image got the same offset"
    # the update shifts what it trains on: the same draws give another loss
    obs = jax.random.randint(jax.random.key(2), (4, 8, 40, 40, 3), 0, 256).astype(jnp.uint8)
    ids = jnp.arange(32, dtype=jnp.int32).reshape(4, 8)
    space = make_goal_space(SMALL_GOAL, (40, 40, 3))
    losses = []
    for shift in (0, 4):
        config = TrainConfig(env=TINY_MAZE, goal_space=SMALL_GOAL, num_trajectories=4, trajectory_length=8,
                             trajectories_per_update=2, image_shift=shift, updates=1, chunk=1)  # fmt: skip
        tx, update = make_update(space, config)
        params = space.init(jax.random.key(3))
        _, _, metrics = update(params, tx.init(params), jnp.int32(0), jax.random.key(4), obs, ids)
        losses.append(float(metrics["loss"]))
    assert np.isfinite(losses).all() and losses[0] != losses[1], losses
    with pytest.raises(ValueError, match="image observations"):
        TrainConfig(env=envs.make_config("gridworld"), image_shift=2)
    with pytest.raises(ValueError, match="image_shift"):
        TrainConfig(env=TINY_MAZE, image_shift=-1)


def test_goal_curve_takes_training_flags_after_a_separator():
    flags = ["--trajectories-per-update", "16", "--goal-space.lattice-dim", "128", "--image-shift", "2",
             "--goal-space.pairs.weights", "1", "1", "0.5", "0.5", "1", "1.5", "1.5"]  # fmt: skip
    config = curve_config("maze", "lattice", "content", 600, 300, 1, Path("unused"), flags)
    assert (config.trajectories_per_update, config.goal_space.lattice_dim, config.image_shift) == (16, 128, 2)
    assert config.goal_space.pairs.weights == (1.0, 1.0, 0.5, 0.5, 1.0, 1.5, 1.5)
    assert (config.updates, config.eval_every, config.seed, config.num_trajectories) == (600, 300, 1, 1000)
    assert curve_config("fetchpush", "lattice", "content", 600, 600, 0, Path("unused")).env.camera == "workspace"
    for flag in ("--updates", "--seed=2", "--out"):
        with pytest.raises(ValueError, match="the curve sets it itself"):
            curve_config("maze", "lattice", "content", 600, 600, 0, Path("unused"), [flag, "2"])
