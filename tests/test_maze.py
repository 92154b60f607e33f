"""Tests of the Maze env (envs/maze_raster): Warp vs reference renderer, hand cases, movement, rewards."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from collections import deque
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.core import where_done
from envs.maze_raster import (
    Maze,
    MazeConfig,
    generate_layout,
    make_layout,
    parse_layout,
    reference,
    save_frame_strip,
)
from envs.maze_raster import render as warp_render
from envs.maze_raster.env import angle_diff
from envs.maze_raster.rewards import centre_columns
from envs.maze_raster.scene import MARKER_RGB, RED, Camera, build_scene
from learn.crl.sharding import host_device_flags

REPO = Path(__file__).resolve().parents[1]

CORRIDOR = """
##########
R........#
##########
"""
"""One corridor along y in [1, 2); its west end wall (x in [0, 1)) is red."""

BEHIND = """
#######
#..#..#
#..#.B#
#######
"""
OPEN = BEHIND.replace("#..#..#", "#.....#").replace("#..#.B#", "#....B#")


def is_red(px):  # u8[..., 3] -> bool[...]
    p = px.astype(np.int32)
    return (p[..., 0] > 1.6 * p[..., 1]) & (p[..., 0] > 1.6 * p[..., 2]) & (p[..., 0] >= 30)


def is_blue(px):
    p = px.astype(np.int32)
    return (p[..., 2] > 1.6 * p[..., 0]) & (p[..., 2] > 1.6 * p[..., 1]) & (p[..., 2] >= 30)


def is_yellow(px):
    p = px.astype(np.int32)
    return (p[..., 0] > 2 * p[..., 2]) & (p[..., 1] > 2 * p[..., 2]) & (p[..., 0] >= 30) & (p[..., 1] >= 30)


CLASSIFIERS = {"red": is_red, "blue": is_blue, "yellow": is_yellow}


def random_poses(layout, n, seed, radius=0.2):
    """``f32[n, 3]`` poses in free cells (inset by ``radius``) with random headings."""
    rng = np.random.default_rng(seed)
    free = layout.free_cells
    cells = free[rng.integers(0, len(free), n)]
    xy = cells[:, ::-1] + radius + rng.uniform(0, 1 - 2 * radius, (n, 2))
    return np.concatenate([xy, rng.uniform(0, 2 * math.pi, (n, 1))], axis=1).astype(np.float32)


def pose(x, y, h):
    return jnp.asarray([[x, y, h]], jnp.float32)


_JITTED = {}


def reward_at(maze, name, p):
    """The reward ``name`` of ``maze`` at the pose ``p: f32[1, 3]`` (jitted once per maze and reward)."""
    key = (id(maze), name)
    if key not in _JITTED:
        template = jax.jit(lambda k: maze.sample_states(k, 1))(jax.random.key(0))
        fn = jax.jit(lambda p: maze.rewards[name](template.replace(pos=p[:, :2], heading=p[:, 2])))
        _JITTED[key] = (maze, fn)
    return float(_JITTED[key][1](p)[0])


@pytest.fixture(scope="module")
def warp_fn():
    """The Warp renderer, jitted once with the scene as a static argument's closure per call site."""
    cache = {}

    def get(scene):
        if id(scene) not in cache:
            cache[id(scene)] = (scene, jax.jit(lambda p: warp_render.render(scene, p)))
        return cache[id(scene)][1]

    return get


@pytest.fixture(scope="module")
def ref_fn():
    cache = {}

    def get(scene):
        if id(scene) not in cache:
            cache[id(scene)] = (scene, jax.jit(lambda p: reference.render_with_labels(scene, p)))
        return cache[id(scene)][1]

    return get


@pytest.fixture(scope="module")
def env():
    return Maze(16, MazeConfig())


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


# ---------------------------------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"size": 8}, "odd"),
        ({"size": 5}, "odd"),
        ({"fov_deg": 180.0}, "fov_deg"),
        ({"render_impl": "opengl"}, "render_impl"),
        ({"layout": "nowhere"}, "layout"),
        ({"agent_radius": 0.6}, "agent_radius"),
        ({"move_step": 0.0}, "move_step"),
        ({"image_size": 63}, "image_size"),
        ({"image_size": 42}, "multiple of 4"),
        ({"view_centre": 3}, "view_centre"),
        ({"episode_length": 0}, "episode_length"),
        ({"agent_radius": 1e-5}, "sub-steps"),
    ],
)
def test_bad_config_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MazeConfig(**kwargs)


def test_small_agent_radius_moves_in_a_loop_as_unrolled(monkeypatch):
    """A small ``agent_radius`` (here 64 collision sub-steps) runs its sub-steps in a ``fori_loop`` (tracing stays
    bounded: 1e-3 once took minutes to compile) and moves the agents exactly as the unrolled sub-steps do."""
    from envs.maze_raster import env as maze_env

    maze = Maze(64, MazeConfig(layout="fixed9", agent_radius=0.0078125))  # 0.25 / (0.5 * r) = 64 sub-steps
    start = Maze(64, MazeConfig(layout="fixed9")).sample_states(jax.random.key(0), 64)
    pos, heading = start.pos, start.heading  # f32[64, 2], f32[64]
    action = jnp.arange(64, dtype=jnp.int32) % 6
    looped = jax.jit(maze.move)(pos, heading, action)
    monkeypatch.setattr(maze_env, "UNROLLED_SUBSTEPS", 64)
    unrolled = jax.jit(maze.move)(pos, heading, action)
    for a, b in zip(looped, unrolled):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    assert float(jnp.abs(looped[0] - pos).max()) > 0.1  # the forward actions moved
    assert float(maze.clearance(looped[0]).min()) >= maze.config.agent_radius - 1e-5


def test_make_registered_and_bad_field():
    maze = envs.make("maze", num_envs=2, layout="fixed9")
    assert isinstance(maze, Maze) and maze.spec.obs_shape == (64, 64, 3) and maze.spec.actions.n == 6
    with pytest.raises(ValueError, match="unknown config"):
        envs.make("maze", num_envs=2, colour="red")
    with pytest.raises(ValueError, match="could not fit"):
        Maze(1, MazeConfig(num_rooms=9))


# ---------------------------------------------------------------------------------------------------- layouts
@pytest.mark.parametrize("size, rooms, seed", [(9, 3, 0), (9, 2, 5), (11, 4, 1), (15, 5, 2)])
def test_generated_layout(size, rooms, seed):
    text = generate_layout(size, rooms, seed)
    assert text == generate_layout(size, rooms, seed)  # deterministic in the seed
    layout = parse_layout(text)
    assert layout.shape == (size, size)
    assert layout.num_rooms == rooms
    assert layout.red.sum() >= 2
    assert {"blue", "yellow"} <= set(layout.marker_names)
    # Every marker sits in a room's corner cell: next to two walls, inside a room.
    for x, y in layout.markers:
        r, c = int(y), int(x)
        assert layout.room_ids[r, c] >= 0
    # All free cells are connected.
    free = {tuple(c) for c in layout.free_cells}
    start = next(iter(free))
    seen, queue = {start}, deque([start])
    while queue:
        r, c = queue.popleft()
        for nb in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nb in free and nb not in seen:
                seen.add(nb)
                queue.append(nb)
    assert seen == free
    # Floors of different rooms differ.
    scene = build_scene(layout, Camera())
    floors = {
        tuple(scene.floor_rgb[np.flatnonzero(layout.room_ids.reshape(-1) == i)[0]]) for i in range(rooms)
    }
    assert len(floors) == min(rooms, 6)


@pytest.mark.parametrize(
    "text, match",
    [
        ("###\n#.\n###", "ragged"),
        ("####\n#.?#\n####", "unknown layout characters"),
        ("#####\n#B.B#\n#####", "at most once"),
        ("....\n#..#\n####", "closed"),
    ],
)
def test_parse_layout_errors(text, match):
    with pytest.raises(ValueError, match=match):
        parse_layout(text)


def test_palette_classifiers():
    """Only the red wall is 'red', only the blue marker 'blue', only the yellow one 'yellow', at any shade."""
    layout = make_layout(None, 15, 5, 2)
    scene = build_scene(layout, Camera())
    others = np.concatenate([scene.face_rgb, scene.floor_rgb, scene.ceil_rgb, scene.marker_rgb])
    shades = np.linspace(0.25, 1.0, 16)[:, None, None]
    colours = np.floor(others[None] * shades).astype(np.uint8)  # u8[16, K, 3]
    for name, fn in CLASSIFIERS.items():
        own = np.asarray(RED if name == "red" else MARKER_RGB[name], np.float32)
        is_own = np.all(others == own, axis=1)
        assert fn(colours)[:, is_own].all(), name
        assert not fn(colours)[:, ~is_own].any(), name


# --------------------------------------------------------------------------------------------------- renderer
@pytest.mark.parametrize("size, rooms, seed, fov", [(9, 3, 0, 90.0), (11, 4, 1, 70.0), (15, 5, 2, 100.0)])
def test_warp_matches_reference(size, rooms, seed, fov, warp_fn, ref_fn):
    layout = make_layout(None, size, rooms, seed)
    scene = build_scene(layout, Camera(fov_deg=fov))
    poses = jnp.asarray(random_poses(layout, 128, seed))
    got = np.asarray(warp_fn(scene)(poses)).astype(np.int32)  # u8[N, 64, 64, 3] as int
    want = np.asarray(ref_fn(scene)(poses)[0]).astype(np.int32)
    assert got.shape == want.shape == (128, 64, 64, 3)
    close = np.all(np.abs(got - want) <= 1, axis=-1)  # bool[N, 64, 64]
    assert close.mean() >= 0.999, close.mean()
    assert (got == want).all(axis=-1).mean() >= 0.999


def test_step_kernel_matches_reference(warp_fn):
    layout = make_layout(None, 9, 3, 0)
    scene = build_scene(layout, Camera())
    n = 24
    p, s, g = (jnp.asarray(random_poses(layout, n, seed)) for seed in (1, 2, 3))
    done = jnp.asarray(np.arange(n) % 3 == 0)
    old_goal = jnp.asarray(np.random.default_rng(0).integers(0, 256, (n, 64, 64, 3), dtype=np.uint8))
    got = jax.jit(lambda *a: warp_render.render_step(scene, *a))(p, s, g, done, old_goal)
    want = jax.jit(lambda *a: reference.render_step(scene, *a))(p, s, g, done, old_goal)
    images = {k: np.asarray(warp_fn(scene)(v)) for k, v in (("p", p), ("s", s), ("g", g))}
    d = np.asarray(done)[:, None, None, None]
    expect = (
        np.where(d, images["s"], images["p"]),
        images["p"],
        np.where(d, images["g"], np.asarray(old_goal)),
    )
    for a, b, e in zip(got, want, expect, strict=True):
        np.testing.assert_array_equal(np.asarray(a), e)
        assert (np.abs(np.asarray(a).astype(int) - np.asarray(b)) <= 1).mean() >= 0.999


@pytest.fixture(scope="module")
def corridor():
    layout = parse_layout(CORRIDOR)
    return layout, build_scene(layout, Camera())


def test_wall_height_scales_as_inverse_distance(corridor, warp_fn, ref_fn):
    """Facing the corridor's end wall from depth d, the centre column's wall is ``f / d`` pixels tall."""
    layout, scene = corridor
    focal = 32.0  # (64 / 2) / tan(45 deg)
    heights = []
    for d in (1.0, 1.5, 2.0, 3.0, 4.0, 6.0):
        p = pose(1.0 + d, 1.5, math.pi)  # facing -x, the red end wall at x = 1
        img = np.asarray(warp_fn(scene)(p))[0]  # u8[64, 64, 3]
        labels = np.asarray(ref_fn(scene)(p)[1])[0]  # int32[64, 64]
        column = img[:, 32]
        height = int(np.all(column == column[32], axis=-1).sum())  # pixels of the wall's colour
        assert height == int((labels[:, 32] == 2).sum())
        assert abs(height - focal / d) <= 1.0, (d, height)
        heights.append(height * d)
    assert np.ptp(heights) <= 6.0  # height * d is constant up to the pixel grid


def test_centre_pixel_on_red_wall(corridor, warp_fn):
    layout, scene = corridor
    maze = Maze(1, MazeConfig(layout=CORRIDOR))
    for d in (0.5, 2.0, 5.0):
        p = pose(1.0 + d, 1.5, math.pi)
        img = np.asarray(warp_fn(scene)(p))[0]
        shade = np.float32(1.0) / (np.float32(1.0) + np.float32(scene.fog) * np.float32(d))
        want = np.floor(np.asarray(RED, np.float32) * shade).astype(np.uint8)
        np.testing.assert_array_equal(img[32, 32], want)
        np.testing.assert_array_equal(img[31, 31], want)
        assert reward_at(maze, "look_red_wall", p) == 1.0
    # Facing the other (grey) end: no red pixel and no reward.
    p = pose(5.0, 1.5, 0.0)
    img = np.asarray(warp_fn(scene)(p))[0]
    assert not is_red(img).any()
    assert reward_at(maze, "look_red_wall", p) == 0.0


def test_marker_behind_wall_is_hidden(warp_fn):
    """The blue marker behind a wall shows no pixel; with that wall removed it is in the view centre."""
    shown = {}
    for name, text in (("behind", BEHIND), ("open", OPEN)):
        layout = parse_layout(text)
        ((mx, my),) = layout.markers
        x, y = 2.5, 2.5
        p = pose(x, y, math.atan2(my - y, mx - x))
        img = np.asarray(warp_fn(build_scene(layout, Camera()))(p))[0]
        maze = Maze(1, MazeConfig(layout=text))
        shown[name] = (int(is_blue(img).sum()), reward_at(maze, "look_blue", p))
    assert shown["behind"] == (0, 0.0)
    assert shown["open"][0] >= 3 and shown["open"][1] == 1.0


# --------------------------------------------------------------------------------------------------- movement
def test_forward_into_wall_never_passes_through():
    maze = Maze(4, MazeConfig(layout=CORRIDOR))
    r = maze.config.agent_radius
    pos = jnp.asarray([[5.0, 1.5], [5.0, 1.5], [1.5, 1.5], [8.5, 1.5]], jnp.float32)
    heading = jnp.asarray(
        [math.pi / 2, 3 * math.pi / 2, math.pi + 0.3, 0.7], jnp.float32
    )  # S, N, W-ish, E-ish
    move = jax.jit(maze.move)
    forward = jnp.ones(4, jnp.int32)
    for _ in range(60):
        pos, heading = move(pos, heading, forward)
        p = np.asarray(pos)
        assert (p[:, 1] >= 1 + r - 1e-5).all() and (p[:, 1] <= 2 - r + 1e-5).all()
        assert (p[:, 0] >= 1 + r - 1e-5).all() and (p[:, 0] <= 9 - r + 1e-5).all()
        assert float(maze.clearance(pos).min()) >= r - 1e-4
    # Sliding along the walls: the two diagonal movers end at the corridor's ends.
    np.testing.assert_allclose(np.asarray(pos)[2:, 0], [1 + r, 9 - r], atol=1e-3)


def test_turning_and_heading_wrap():
    maze = Maze(1, MazeConfig(layout=CORRIDOR))
    pos = jnp.asarray([[5.0, 1.5]], jnp.float32)
    heading = jnp.zeros(1, jnp.float32)
    step = maze.config.turn_step
    _, h = maze.move(pos, heading, jnp.asarray([2]))  # left: the heading decreases (wraps below 0)
    np.testing.assert_allclose(np.asarray(h), [2 * math.pi - step], rtol=1e-6)
    _, h = maze.move(pos, heading, jnp.asarray([3]))
    np.testing.assert_allclose(np.asarray(h), [step], rtol=1e-6)
    for _ in range(int(round(2 * math.pi / step))):
        _, heading = maze.move(pos, heading, jnp.asarray([3]))
        assert 0 <= float(heading[0]) < 2 * math.pi
    assert min(float(heading[0]), 2 * math.pi - float(heading[0])) < 1e-4
    p, _ = maze.move(pos, jnp.zeros(1), jnp.asarray([1]))  # forward along +x
    np.testing.assert_allclose(np.asarray(p), [[5.0 + maze.config.move_step, 1.5]], atol=1e-5)


def test_thousand_random_steps(env, step):
    def body(state, key):
        k_act, _ = jax.random.split(key)
        state = step(state, env.spec.actions.sample(k_act, env.num_envs))
        stats = (
            env.clearance(state.final_pos).min(),
            jnp.isfinite(state.pos).all() & jnp.isfinite(state.heading).all(),
            jnp.all((state.heading >= 0) & (state.heading < 2 * math.pi)),
            state.terminated | state.truncated,
        )
        return state, stats

    state = env.reset(jax.random.key(1))
    state, (clear, finite, wrapped, done) = jax.jit(lambda s, k: jax.lax.scan(body, s, k))(
        state, jax.random.split(jax.random.key(2), 1000)
    )
    assert bool(finite.all()) and bool(wrapped.all())
    assert float(clear.min()) >= env.config.agent_radius - 1e-3
    assert int(done.sum()) >= env.num_envs * (1000 // env.config.episode_length)  # truncations happened
    assert int(state.t.max()) < env.config.episode_length
    assert np.isfinite(np.asarray(state.obs, np.float32)).all() and state.obs.dtype == jnp.uint8


# ----------------------------------------------------------------------------------------------- env contract
def test_reset_and_step_contract(env, step):
    state = env.reset(jax.random.key(0))
    b = env.num_envs
    assert state.obs.shape == (b, *env.spec.obs_shape) and state.obs.dtype == jnp.uint8
    assert state.goal.shape == state.obs.shape and state.pos.shape == (b, 2) and state.key.shape == (b,)
    np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(env.render(state.pos, state.heading)))
    np.testing.assert_array_equal(
        np.asarray(state.goal), np.asarray(env.render(state.goal_pos, state.goal_heading))
    )
    # Put env 0 on its goal pose: a noop terminates it with reward 1 and starts a new episode.
    state = state.replace(
        pos=state.pos.at[0].set(state.goal_pos[0]), heading=state.heading.at[0].set(state.goal_heading[0])
    )
    nxt = step(state, jnp.zeros(b, jnp.int32))
    assert bool(nxt.terminated[0]) and float(nxt.reward[0]) == 1.0 and int(nxt.t[0]) == 0
    assert not bool(nxt.terminated[1:].any()) and (np.asarray(nxt.t[1:]) == 1).all()
    np.testing.assert_array_equal(
        np.asarray(nxt.final_obs), np.asarray(env.render(nxt.final_pos, nxt.final_heading))
    )
    np.testing.assert_array_equal(np.asarray(nxt.obs), np.asarray(env.render(nxt.pos, nxt.heading)))
    np.testing.assert_array_equal(
        np.asarray(nxt.goal), np.asarray(env.render(nxt.goal_pos, nxt.goal_heading))
    )
    np.testing.assert_array_equal(np.asarray(nxt.goal[1:]), np.asarray(state.goal[1:]))
    assert not np.array_equal(np.asarray(nxt.goal_pos[0]), np.asarray(state.goal_pos[0]))  # a fresh goal
    # Truncation at episode_length.
    late = state.replace(t=jnp.full(b, env.config.episode_length - 1, jnp.int32))
    nxt = step(late, jnp.ones(b, jnp.int32))
    assert bool(nxt.truncated[1:].all()) and (np.asarray(nxt.t) == 0).all()


def test_reference_env_matches_warp_env():
    a = Maze(8, MazeConfig(render_impl="warp"))
    b = Maze(8, MazeConfig(render_impl="reference"))
    sa, sb = jax.jit(a.reset)(jax.random.key(3)), jax.jit(b.reset)(jax.random.key(3))
    step_a, step_b = jax.jit(a.step), jax.jit(b.step)
    for i in range(3):
        act = a.spec.actions.sample(jax.random.key(10 + i), 8)
        sa, sb = step_a(sa, act), step_b(sb, act)
    np.testing.assert_allclose(np.asarray(sa.pos), np.asarray(sb.pos))
    assert (np.abs(np.asarray(sa.obs).astype(int) - np.asarray(sb.obs)) <= 1).mean() >= 0.999


def old_step(maze: Maze, state, action):
    """The env step as it was first written: every start and goal drawn and rendered every step (one render
    call for 3B poses), then ``where_done`` over the whole state (images included)."""
    n = maze.num_envs
    pos, heading = maze.move(state.pos, state.heading, action)
    close = jnp.sqrt(jnp.sum((pos - state.goal_pos) ** 2, axis=1)) < maze.config.goal_radius
    aligned = angle_diff(heading, state.goal_heading) < maze.config.goal_heading_tol
    terminated = close & aligned & maze.config.terminate_at_goal
    t = state.t + 1
    truncated = (t >= maze.config.episode_length) & ~terminated
    done = terminated | truncated
    keys, start, goal = maze._draw(state.key)
    pose = jnp.concatenate([pos, heading[:, None]], axis=1)
    images = maze._render(maze.scene, jnp.concatenate([pose, start, goal]))  # u8[3B, S, S, 3]
    obs = images[:n]
    fresh = maze._episodes(keys, start, goal, images[n : 2 * n], images[2 * n :])
    stepped = state.replace(obs=obs, pos=pos, heading=heading, t=t, key=keys)
    return where_done(done, fresh, stepped).replace(
        reward=terminated.astype(jnp.float32),
        terminated=terminated,
        truncated=truncated,
        final_obs=obs,
        final_pos=pos,
        final_heading=heading,
    )


def rollout_pair(maze: Maze, steps: int, seed: int):
    """States ``(new, old)`` of ``steps`` random-action steps of ``maze.step`` and of :func:`old_step` from one
    reset, stacked along a leading time axis."""

    def run(step):
        def body(state, key):
            state = step(state, maze.spec.actions.sample(key, maze.num_envs))
            return state, state

        return jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, steps))[1])

    state = jax.jit(maze.reset)(jax.random.key(seed))
    key = jax.random.key(seed + 1)
    return run(maze.step)(state, key), run(lambda s, a: old_step(maze, s, a))(state, key)


@pytest.mark.parametrize("impl", ["warp", "reference"])
def test_step_equals_old_formula_over_auto_resets(impl):
    """120 steps of 8 envs with frequent terminations (a wide goal region) and truncations: every state field of
    every step equals the old formula's (one render of all 3B poses, ``where_done`` over the whole state)."""
    config = MazeConfig(render_impl=impl, episode_length=12, goal_radius=2.0, goal_heading_tol=math.pi)
    maze = Maze(8, config)
    new, old = rollout_pair(maze, 120, seed=5)
    done = np.asarray(new.terminated | new.truncated)
    assert np.asarray(new.terminated).sum() >= 20 and np.asarray(new.truncated).sum() >= 20
    assert 0 < done.mean() < 1 and len({tuple(row) for row in done}) > 10  # episodes out of step across envs
    for name in new.__dataclass_fields__:
        a, b = getattr(new, name), getattr(old, name)
        if name == "key":
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_warp_env_rollout_matches_reference_env():
    """120 steps with auto-resets: the same poses, keys and episode events; images to float rounding."""
    config = dict(episode_length=12, goal_radius=2.0, goal_heading_tol=math.pi)
    warp_maze = Maze(8, MazeConfig(render_impl="warp", **config))
    ref_maze = Maze(8, MazeConfig(render_impl="reference", **config))
    a, _ = rollout_pair(warp_maze, 120, seed=6)
    b, _ = rollout_pair(ref_maze, 120, seed=6)
    for name in ("pos", "heading", "goal_pos", "goal_heading", "final_pos", "terminated", "truncated", "t"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)
    for name in ("obs", "goal", "final_obs"):
        diff = np.abs(np.asarray(getattr(a, name)).astype(int) - np.asarray(getattr(b, name)))
        assert diff.max() <= 1 and (diff == 0).mean() >= 0.999, name


SHARDED_CHILD = textwrap.dedent("""
    import json, math, os
    import jax, numpy as np, warp as wp
    import envs
    from envs import warp_setup
    from learn.crl.sharding import make_mesh, shard_envs

    kw = dict(episode_length=12, goal_radius=2.0, goal_heading_tol=math.pi)
    full = envs.make("maze", num_envs=8, **kw)
    half = shard_envs(envs.make("maze", num_envs=4, **kw).step, make_mesh(2))

    def run(step):
        def body(state, key):
            state = step(state, full.spec.actions.sample(key, 8))
            return state, (state.obs, state.goal, state.final_obs, state.pos, state.t)
        return jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 40))[1])

    state = full.reset(jax.random.key(2))
    one, two = (jax.device_get(run(step)(state, jax.random.key(3))) for step in (full.step, half))
    cpu_only = os.environ.get("WARP_JAX_SERIAL_CPU") != "1" and not wp.is_cuda_available()
    out = {"devices": jax.device_count(), "concurrent": [warp_setup.concurrent_cpu_launches, cpu_only],
           "equal": [bool(np.array_equal(a, b)) for a, b in zip(one, two)], "resets": int((one[4] == 0).sum())}
    print("RESULT " + json.dumps(out))
""")


def test_sharded_step_equals_one_device():
    """On 2 host devices (a subprocess), the step under ``shard_map`` (each device's Warp launch over its 4
    envs, the launches concurrent) gives what one device gives, bit for bit, over 40 steps with resets."""
    flags = host_device_flags(2, os.environ.get("XLA_FLAGS", ""))
    proc = subprocess.run([sys.executable, "-c", SHARDED_CHILD], cwd=REPO, env={**os.environ, "XLA_FLAGS": flags},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    out = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1][len("RESULT "):])
    assert out["devices"] == 2 and out["resets"] >= 16
    assert out["equal"] == [True] * 5
    lifted, cpu_only = out["concurrent"]
    assert lifted == cpu_only  # the FFI lock is lifted where Warp has no CUDA device


def test_sample_states_uniform(env):
    n = 2000
    states = jax.jit(lambda k: env.sample_states(k, n))(jax.random.key(4))
    assert states.obs.shape == (n, 64, 64, 3)
    assert float(env.clearance(states.pos).min()) >= env.config.agent_radius - 1e-5
    h = np.asarray(states.heading)
    assert (h >= 0).all() and (h < 2 * math.pi).all() and abs(h.mean() - math.pi) < 0.2
    cells = np.asarray(env.cell_index(states.pos))
    free = env.layout.free_cells[:, 0] * env.width + env.layout.free_cells[:, 1]
    counts = np.array([(cells == c).sum() for c in free])
    assert counts.sum() == n and counts.min() > 0  # every free cell is visited


# ---------------------------------------------------------------------------------------------------- rewards
@pytest.fixture(scope="module")
def view_samples():
    """Poses of a 11x11 maze, half aimed at a marker, with Warp images and the env's rewards."""
    maze = Maze(1, MazeConfig(size=11, num_rooms=4, seed=1))
    n = 384
    layout = maze.layout
    poses = random_poses(layout, n, 7)
    rng = np.random.default_rng(8)
    for i in range(0, n, 2):
        mx, my = layout.markers[rng.integers(0, len(layout.markers))]
        poses[i, 2] = math.atan2(my - poses[i, 1], mx - poses[i, 0]) + rng.normal(0, 0.1)
    poses[:, 2] = np.mod(poses[:, 2], 2 * math.pi)
    state = maze.sample_states(jax.random.key(0), n)
    state = state.replace(pos=jnp.asarray(poses[:, :2]), heading=jnp.asarray(poses[:, 2]))
    images = np.asarray(warp_render.render(maze.scene, jnp.asarray(poses)))  # u8[n, 64, 64, 3]
    rewards = jax.jit(lambda s: {k: r(s) for k, r in maze.rewards.items()})(state)
    return maze, state, images, {k: np.asarray(v) for k, v in rewards.items()}


@pytest.mark.parametrize("colour", ["red", "blue", "yellow"])
def test_look_rewards_agree_with_pixels(view_samples, colour):
    """``look_red_wall`` / ``look_<marker>`` is 1 exactly when such pixels are in the centre columns."""
    maze, _, images, rewards = view_samples
    centre = images[:, :, centre_columns(64, maze.config.view_centre)]  # u8[n, 64, C, 3]
    seen = CLASSIFIERS[colour](centre).any(axis=(1, 2))
    reward = rewards["look_red_wall" if colour == "red" else f"look_{colour}"]
    assert set(np.unique(reward)) <= {0.0, 1.0}
    assert 5 <= reward.sum() <= len(reward) - 5  # both outcomes occur
    assert (seen == (reward == 1)).mean() >= 0.99  # tolerance: rounding at a column's edge


def test_look_wall_agrees_with_wall_height(view_samples):
    """``look_wall`` is 1 iff every centre column's wall is nearer than ``look_wall_distance``; on screen its
    upper half then covers at least the rows whose ceiling lies beyond that distance."""
    maze, _, images, rewards = view_samples
    scene = maze.scene
    cols = centre_columns(64, maze.config.view_centre)
    ceiling = np.all(images[:, :32][:, :, cols] == scene.ceil_rgb[None, :32, None].astype(np.uint8), axis=-1)
    up_wall = (
        (~ceiling).sum(axis=1).min(axis=1)
    )  # int[n]: fewest wall rows above the horizon in a centre column
    n_limit = int((scene.d_row[:32] > maze.config.look_wall_distance).sum())
    reward = rewards["look_wall"]
    assert 5 <= reward.sum() <= len(reward) - 5
    assert (up_wall[reward == 1] >= n_limit).all()
    assert (up_wall[reward == 0] <= n_limit).all()


def test_spatial_rewards_agree_with_rooms(view_samples):
    maze, state, _, rewards = view_samples
    rooms = maze.layout.room_ids[
        np.floor(np.asarray(state.pos[:, 1])).astype(int), np.floor(np.asarray(state.pos[:, 0])).astype(int)
    ]
    for i, name in enumerate(maze.layout.room_names):
        np.testing.assert_array_equal(rewards[f"room_{name}"], (rooms == i).astype(np.float32))
    pairs = [k for k in rewards if k.startswith("rooms_")]
    assert pairs
    for k in pairs:
        a, b = k.split("_")[1:]
        np.testing.assert_array_equal(rewards[k], np.maximum(rewards[f"room_{a}"], rewards[f"room_{b}"]))
    assert {r.category for r in maze.rewards.values()} == {"spatial", "observational"}


def test_save_frame_strip(tmp_path):
    from PIL import Image

    path = tmp_path / "strip.png"
    grid = save_frame_strip(path, num_frames=6, frames_per_row=6, scale=1)
    assert grid.shape == (64, 6 * 64, 3)
    assert np.array_equal(np.asarray(Image.open(path)), grid)
    assert len(np.unique(grid.reshape(-1, 3), axis=0)) > 20  # a picture, not a blank


def test_default_maze_has_disjoint_rooms_and_refuses_the_reward_without_them():
    """Four rooms by default, two pairs of which share no passage; where every pair is linked (three rooms here)
    there is no disjoint-rooms reward at all, rather than one over adjacent rooms."""
    maze = Maze(1, MazeConfig())
    assert maze.layout.num_rooms == 4
    pairs = sorted(k for k in maze.rewards if k.startswith("rooms_"))
    assert pairs == ["rooms_a_d", "rooms_b_c"]
    linked = Maze(1, MazeConfig(num_rooms=3))
    assert not any(k.startswith("rooms_") for k in linked.rewards)
    assert {k for k in maze.rewards if k.startswith("look_")} == {"look_wall", "look_red_wall", "look_blue",
                                                                  "look_yellow"}  # fmt: skip
