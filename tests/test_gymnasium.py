"""Gymnasium adapters (``envs/gymnasium.py``): registration, spaces, same-step autoreset against the raw env,
termination / truncation, seeding, Gymnasium's own checker on the single-env view; Maze and FetchPush briefly."""

from __future__ import annotations

import warnings

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import envs.gymnasium as eg

B = 8
KEYS = {"observation", "achieved_goal", "desired_goal"}


@pytest.fixture(scope="module")
def grid():
    """Through Gymnasium's registry: 8 one-room GridWorlds with 20-step episodes (goals reached and missed)."""
    return gymnasium.make_vec("c2a/GridWorld-v0", num_envs=B, layout="one_room", episode_length=20)


@pytest.fixture(scope="module")
def fixed_length():
    """GridWorlds whose episodes only end by truncation (``terminate_at_goal=False``), 7 steps long."""
    return eg.make("gridworld", 4, layout="one_room", episode_length=7, terminate_at_goal=False)


# ------------------------------------------------------------------------------------------------ registry
def test_registered_ids_and_spaces(grid):
    for env_id in ("c2a/GridWorld-v0", "c2a/Maze-v0", "c2a/FetchPush-v0"):
        assert gymnasium.spec(env_id).vector_entry_point == "envs.gymnasium:VectorGoalEnv"
    assert isinstance(grid, eg.VectorGoalEnv) and grid.num_envs == B and grid.spec.id == "c2a/GridWorld-v0"
    assert grid.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP and grid.metadata["render_modes"] == []
    single = grid.single_observation_space
    assert isinstance(single, spaces.Dict) and set(single.spaces) == KEYS
    for key in KEYS:
        assert single[key] == spaces.Box(0.0, 1.0, (32,), np.float32)
        assert grid.observation_space[key] == spaces.Box(0.0, 1.0, (B, 32), np.float32)
    assert grid.observation_space == batch_space(single, B)
    assert grid.single_action_space == spaces.Discrete(4)
    assert grid.action_space == spaces.MultiDiscrete(np.full(B, 4))
    eg.register()  # idempotent
    assert sum(env_id.startswith("c2a/") for env_id in gymnasium.registry) == 3


def test_bad_arguments_are_refused(grid):
    with pytest.raises(ValueError, match="render_mode 'rgb_array' is not supported by 'gridworld'"):
        eg.make("gridworld", 2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="unknown config"):
        gymnasium.make_vec("c2a/GridWorld-v0", num_envs=2, colour="red")
    with pytest.raises(RuntimeError, match="reset"):
        eg.make("gridworld", 2).step(np.zeros(2, np.int64))
    with pytest.raises(ValueError, match="options"):
        grid.reset(seed=0, options={"reset_mask": np.ones(B, bool)})
    grid.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        grid.step(np.zeros(3, np.int64))
    with pytest.raises(ValueError, match=r"in \[0, 4\)"):
        grid.step(np.full(B, 4))
    assert grid.render() is None


# ------------------------------------------------------------------------------------- steps and autoreset
def test_random_steps_match_the_env_with_same_step_autoreset(grid):
    """300 random steps: every output equals the raw env's, stepped from the same state with the same actions;
    where an episode ends, ``final_obs`` holds the state's ``final_obs`` and the finished episode's goal."""
    obs, info = grid.reset(seed=7)
    assert info == {} and obs in grid.observation_space
    raw_step = jax.jit(grid.unwrapped.env.step)
    state = grid.unwrapped.state
    grid.action_space.seed(7)
    goal = obs["desired_goal"]
    counts = {"terminated": 0, "truncated": 0, "new_obs": 0}
    for _ in range(300):
        action = grid.action_space.sample()  # int64[B]
        obs, reward, terminated, truncated, info = grid.step(action)
        state = raw_step(state, jax.numpy.asarray(action, jax.numpy.int32))
        assert obs in grid.observation_space
        assert {k: v.dtype for k, v in obs.items()} == dict.fromkeys(KEYS, np.float32)
        assert reward.dtype == np.float64 and terminated.dtype == bool and truncated.dtype == bool
        assert reward.shape == terminated.shape == truncated.shape == (B,)
        np.testing.assert_array_equal(obs["observation"], state.obs)
        np.testing.assert_array_equal(obs["achieved_goal"], state.obs)
        np.testing.assert_array_equal(obs["desired_goal"], state.goal)
        np.testing.assert_array_equal(reward, state.reward)
        np.testing.assert_array_equal(reward, terminated.astype(np.float64))  # GridWorld: 1 at the goal, else 0
        np.testing.assert_array_equal(terminated, state.terminated)
        np.testing.assert_array_equal(truncated, state.truncated)
        assert not np.any(terminated & truncated)
        done = terminated | truncated
        if done.any():
            np.testing.assert_array_equal(info["_final_obs"], done)
            for j in range(B):
                last = info["final_obs"][j]
                if not done[j]:
                    assert last is None
                    continue
                assert last in grid.single_observation_space
                np.testing.assert_array_equal(last["observation"], state.final_obs[j])
                np.testing.assert_array_equal(last["achieved_goal"], state.final_obs[j])
                np.testing.assert_array_equal(last["desired_goal"], goal[j])  # the finished episode's goal
                counts["new_obs"] += not np.array_equal(last["observation"], obs["observation"][j])
        else:
            assert info == {}
        counts["terminated"] += int(terminated.sum())
        counts["truncated"] += int(truncated.sum())
        goal = obs["desired_goal"]
    # Both ways of ending occurred, and the returned observations after them are the next episodes' (nearly all differ).
    assert counts["terminated"] >= 5 and counts["truncated"] >= 5, counts
    assert counts["new_obs"] >= 0.9 * (counts["terminated"] + counts["truncated"]), counts
    assert grid.unwrapped._step._cache_size() == 1  # compiled once


def test_truncated_exactly_at_episode_length(fixed_length):
    env = fixed_length
    obs, _ = env.reset(seed=1)
    env.action_space.seed(1)
    for t in range(1, 22):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated.any() and not reward.any()
        assert truncated.all() == (t % 7 == 0) and truncated.any() == (t % 7 == 0), t
        if t % 7 == 0:
            assert all(last in env.single_observation_space for last in info["final_obs"])
            assert info["_final_obs"].all()
    # ``max_episode_steps`` is the episode length.
    short = eg.make("gridworld", 2, layout="one_room", max_episode_steps=3, terminate_at_goal=False)
    short.reset(seed=0)
    truncs = [short.step(np.zeros(2, np.int64))[3].all() for _ in range(6)]
    assert truncs == [False, False, True, False, False, True]


def test_seeding_is_deterministic(fixed_length):
    env = fixed_length
    actions = np.random.default_rng(0).integers(0, 4, (10, 4))

    def run(seed):
        first, _ = env.reset(seed=seed)
        steps = [env.step(a)[0]["observation"] for a in actions]
        return first["observation"], np.stack(steps)

    a0, a = run(3)
    b0, b = run(3)
    np.testing.assert_array_equal(a0, b0)
    np.testing.assert_array_equal(a, b)
    c0, c = run(4)
    assert not np.array_equal(a0, c0) and not np.array_equal(a, c)
    # An unseeded reset continues the seeded generator: the same after the same seed, new episodes each time.
    env.reset(seed=3)
    d1 = env.reset()[0]["observation"]
    env.reset(seed=3)
    d2 = env.reset()[0]["observation"]
    np.testing.assert_array_equal(d1, d2)
    assert not np.array_equal(d1, a0)
    # Another adapter, the same seed: the same episodes.
    other = eg.make("gridworld", 4, layout="one_room", episode_length=7, terminate_at_goal=False)
    np.testing.assert_array_equal(other.reset(seed=3)[0]["observation"], a0)


def test_returned_arrays_are_fresh(fixed_length):
    obs, _ = fixed_length.reset(seed=0)
    before = obs["achieved_goal"].copy()
    obs["observation"][:] = -1.0  # the user owns what they get
    np.testing.assert_array_equal(obs["achieved_goal"], before)
    obs2, *_ = fixed_length.step(np.zeros(4, np.int64))
    assert obs2["observation"].min() >= 0.0 and obs2["observation"].flags.writeable


# ---------------------------------------------------------------------------------------- single-env view
def test_single_env_passes_gymnasiums_checker():
    env = gymnasium.make("c2a/GridWorld-v0", layout="one_room", episode_length=5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)] == []
    single = env.unwrapped
    assert single.observation_space["observation"] == spaces.Box(0.0, 1.0, (32,), np.float32)
    obs, _ = env.reset(seed=5)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(0)
        steps += 1
        assert isinstance(reward, float) and type(terminated) is bool and type(truncated) is bool
        assert obs in single.observation_space
    assert (terminated and steps <= 5) or (truncated and steps == 5)
    # The episode's last observation, not the auto-reset one.
    np.testing.assert_array_equal(obs["observation"], single.vector.state.final_obs[0])
    with pytest.raises(RuntimeError, match="reset"):
        single.step(0)
    env.close()


# --------------------------------------------------------------------------------------- Maze, FetchPush
def test_maze_noop_truncates_and_renders():
    env = gymnasium.make_vec("c2a/Maze-v0", num_envs=2, episode_length=4, image_size=16, render_mode="rgb_array")
    assert env.single_observation_space["observation"] == spaces.Box(0, 255, (16, 16, 3), np.uint8)
    assert env.action_space == spaces.MultiDiscrete([6, 6])
    obs, _ = env.reset(seed=0)
    first = obs["observation"]
    for t in range(1, 9):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.int64))  # noop
        assert obs in env.observation_space and obs["observation"].dtype == np.uint8
        assert not terminated.any() and not reward.any()
        np.testing.assert_array_equal(truncated, np.full(2, t % 4 == 0))
        if t % 4:
            np.testing.assert_array_equal(obs["observation"], first)  # noop: the view does not change
        else:
            for j in range(2):  # the last image of the episode is still the first one; the new one differs
                np.testing.assert_array_equal(info["final_obs"][j]["observation"], first[j])
                assert not np.array_equal(obs["observation"][j], first[j])
            first = obs["observation"]
    frames = env.render()
    assert len(frames) == 2 and all(np.array_equal(f, o) for f, o in zip(frames, obs["observation"]))
    env.close()


def test_rendering_maze_through_gymnasium_warns_nothing():
    """``gymnasium.make`` reads the class's render modes before building the env: they must offer ``rgb_array``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gymnasium.make("c2a/Maze-v0", episode_length=4, image_size=16, render_mode="rgb_array")
        env.reset(seed=0)
        env.step(0)
        frame = env.render()
    assert [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)] == []
    assert frame.shape == (16, 16, 3) and frame.dtype == np.uint8
    env.close()


def test_fetchpush_state_steps():
    env = gymnasium.make_vec("c2a/FetchPush-v0", num_envs=2, obs_type="state", n_substeps=1, episode_length=3)
    assert env.single_observation_space["observation"] == spaces.Box(-np.inf, np.inf, (25,), np.float32)
    assert env.single_action_space == spaces.Box(-1.0, 1.0, (4,), np.float32)
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    for t in range(1, 5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space and np.isfinite(obs["observation"]).all()
        assert not terminated.any() and set(np.unique(reward)) <= {0.0, 1.0}
        np.testing.assert_array_equal(truncated, np.full(2, t == 3))
        if t == 3:
            for j in range(2):
                np.testing.assert_array_equal(info["final_obs"][j]["observation"], env.unwrapped.state.final_obs[j])
    for bad in (np.full((2, 4), np.nan), np.full((2, 4), 1.5), np.full((2, 4), -np.inf)):
        with pytest.raises(ValueError, match=r"finite and in \[-1.0, 1.0\]"):
            env.step(bad.astype(np.float32))
    env.close()
