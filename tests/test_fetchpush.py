"""Tests of FetchPush (envs/fetchpush_brax): physics by contact, no hang at B = 1024, images, rewards."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.fetchpush_brax import OBS_DIM, FetchPush, FetchPushConfig
from envs.fetchpush_brax import scene as S

B = 8


@pytest.fixture(scope="module")
def env():
    """State observations, Fetch's 20 substeps; one compiled step shared by the tests."""
    return envs.make("fetchpush", num_envs=B, obs_type="state")


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(env.reset)


def placed(env, reset, grip, block, key=0):
    """A reset state with the grip and block put at ``grip``, ``block`` (``f32[3]`` each, every env)."""
    state = reset(jax.random.key(key))
    grip = jnp.tile(jnp.asarray(grip, jnp.float32), (env.num_envs, 1))
    block = jnp.tile(jnp.asarray(block, jnp.float32), (env.num_envs, 1))
    q = env.make_q(grip, block)
    return state.replace(q=q, pos=env.positions(q), target=grip, qd=jnp.zeros_like(state.qd))


def run(step, state, action, num):
    action = jnp.tile(jnp.asarray(action, jnp.float32), (state.pos.shape[0], 1))
    for _ in range(num):
        state = step(state, action)
    return state


def test_bad_config():
    with pytest.raises(ValueError, match="obs_type"):
        FetchPushConfig(obs_type="pixels")
    with pytest.raises(ValueError, match="chunk_size"):
        FetchPushConfig(chunk_size=512)
    with pytest.raises(ValueError, match="num_envs"):
        FetchPush(0)
    with pytest.raises(ValueError, match="unknown config"):
        envs.make("fetchpush", num_envs=1, colour="red")


def test_spec_and_reset(env, reset):
    state = reset(jax.random.key(0))
    assert env.spec.obs_shape == (OBS_DIM,) and env.spec.actions.dim == 4 and env.spec.episode_length == 50
    assert state.obs.shape == (B, OBS_DIM) and state.goal.shape == (B, OBS_DIM) and state.pos.shape == (B, 6)
    pos = np.asarray(state.pos)
    np.testing.assert_allclose(pos[:, :3], np.tile(S.GRIPPER_HOME, (B, 1)), atol=1e-6)
    offset = np.linalg.norm(pos[:, 3:5] - S.GRIPPER_HOME[:2], axis=1)
    assert (offset >= 0.1 - 1e-6).all() and (np.abs(pos[:, 3:5] - S.GRIPPER_HOME[:2]) <= 0.15 + 1e-6).all()
    np.testing.assert_allclose(pos[:, 5], S.BLOCK_REST_Z, atol=1e-6)
    # Fetch's layout: grip, block, block - grip.
    obs = np.asarray(state.obs)
    np.testing.assert_allclose(obs[:, :6], pos, atol=1e-6)
    np.testing.assert_allclose(obs[:, 6:9], pos[:, 3:] - pos[:, :3], atol=1e-6)
    goal = np.asarray(state.goal)
    np.testing.assert_allclose(goal[:, 3:6], np.asarray(state.goal_pos), atol=1e-6)
    assert (np.linalg.norm(goal[:, 3:5] - goal[:, :2], axis=1) < 0.06).all()  # gripper next to the block


def test_the_episode_starts_at_the_push_tasks_height():
    """FetchPush starts its grip at 0.4136, the fingers at the block's level (pick-and-place's 0.555 is 0.2 m
    higher): ours at the lowest height its table-free gripper can hold, the fingertips between the table top and
    the block's top, within 1 cm of Fetch's."""
    tips = S.GRIPPER_HOME[2] + S.FINGER_TIP
    assert S.TABLE_TOP < tips < S.BLOCK_REST_Z + S.BLOCK_HALF
    assert abs(S.GRIPPER_HOME[2] - S.FETCH_PUSH_GRIP_Z) < 0.01
    assert S.GRIPPER_HOME[2] >= S.GRIP_Z_MIN - 1e-7  # the workspace's floor: the first step does not lift it


def test_block_rests(env, step, reset):
    state = run(step, placed(env, reset, S.GRIPPER_HOME, [1.3, 0.75, S.BLOCK_REST_Z]), [0, 0, 0, 0], 10)
    np.testing.assert_allclose(
        np.asarray(state.pos[:, 3:]), np.tile([1.3, 0.75, S.BLOCK_REST_Z], (B, 1)), atol=2e-3
    )
    np.testing.assert_allclose(np.asarray(state.pos[:, :3]), np.tile(S.GRIPPER_HOME, (B, 1)), atol=2e-3)


def test_push_moves_block_and_it_falls_off_the_edge(env, step, reset):
    start = placed(env, reset, [1.22, 0.75, 0.43], [1.3, 0.75, S.BLOCK_REST_Z])
    state = run(step, start, [1, 0, 0, 0], 4)  # 4 steps of 5 cm towards +x
    block = np.asarray(state.pos[:, 3:])
    assert (block[:, 0] > 1.3 + 0.1).all(), block  # pushed by contact
    assert np.abs(block[:, 1] - 0.75).max() < 0.02 and np.abs(block[:, 2] - S.BLOCK_REST_Z).max() < 5e-3
    state = run(step, state, [1, 0, 0, 0], 8)  # the target stops at x = 1.65, past the edge at 1.55
    assert (np.asarray(state.pos[:, 5]) < S.TABLE_TOP - 0.05).all()  # it fell
    assert (np.asarray(env.rewards["block_off_table"](state)) == 1).all()


def test_nan_and_out_of_box_actions_are_sanitised(env, step, reset):
    """The rule of ``BoxActions``: NaN counts as 0, values beyond the box as its edge."""
    state = reset(jax.random.key(3))
    bad = jnp.tile(jnp.asarray([[jnp.nan, 5.0, -jnp.inf, jnp.nan]], jnp.float32), (B, 1))
    good = jnp.tile(jnp.asarray([[0.0, 1.0, -1.0, 0.0]], jnp.float32), (B, 1))
    a, b = step(state, bad), step(state, good)
    for leaf_a, leaf_b in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        if jnp.issubdtype(leaf_a.dtype, jnp.floating):
            assert np.isfinite(np.asarray(leaf_a)).all()
            np.testing.assert_array_equal(np.asarray(leaf_a), np.asarray(leaf_b))


def test_random_steps_no_nan_and_auto_reset(env, step, reset):
    state = reset(jax.random.key(1))
    key = jax.random.key(2)
    resets = 0
    for i in range(125):  # 125 x 8 = 1,000 env steps, over two episode ends
        key, sub = jax.random.split(key)
        state = step(state, env.spec.actions.sample(sub, B))
        assert np.isfinite(np.asarray(state.obs)).all() and np.isfinite(np.asarray(state.q)).all()
        done = np.asarray(state.truncated)
        assert done.all() == ((i + 1) % 50 == 0) and not np.asarray(state.terminated).any()
        if done.any():
            resets += 1
            np.testing.assert_array_equal(np.asarray(state.t), 0)
            np.testing.assert_allclose(
                np.asarray(state.pos[:, :3]), np.tile(S.GRIPPER_HOME, (B, 1)), atol=1e-6
            )
            np.testing.assert_allclose(
                np.asarray(state.final_obs[:, :6]), np.asarray(state.final_pos), atol=1e-6
            )
            assert not np.allclose(np.asarray(state.final_pos), np.asarray(state.pos))
        assert set(np.unique(np.asarray(state.reward))) <= {0.0, 1.0}
    assert resets == 2
    first = reset(jax.random.key(1))
    assert not np.allclose(np.asarray(state.goal_pos), np.asarray(first.goal_pos))  # fresh draws, not cached


def test_success_reward(env, step, reset):
    state = placed(env, reset, S.GRIPPER_HOME, [1.3, 0.75, S.BLOCK_REST_Z])
    state = state.replace(goal_pos=jnp.tile(jnp.array([1.3, 0.78, S.BLOCK_REST_Z]), (B, 1)))
    assert (np.asarray(step(state, jnp.zeros((B, 4))).reward) == 1).all()
    state = state.replace(goal_pos=jnp.tile(jnp.array([1.3, 0.81, S.BLOCK_REST_Z]), (B, 1)))
    assert (np.asarray(step(state, jnp.zeros((B, 4))).reward) == 0).all()


def test_novel_rewards_on_hand_placed_states(env, reset):
    # (gripper xy, block xyz) -> the rewards that must be 1 (the others 0).
    cases = [
        ((1.2, 0.6), (1.4, 0.9, 0.425), {"gripper_region_left", "gripper_region_bottom", "block_region_right",
                                         "block_region_top"}),
        ((1.0, 0.75), (1.53, 0.6, 0.425), {"gripper_off_table", "block_table_border", "block_region_right",
                                           "block_region_bottom"}),
        ((1.3 - 0.01, 1.08), (1.7, 0.75, 0.025), {"gripper_table_border", "gripper_region_top",
                                                  "gripper_region_left", "block_off_table"}),
        ((1.3, 0.75 - 0.01), (1.3, 0.75, 0.2), {"gripper_region_bottom", "block_off_table"}),
    ]  # fmt: skip
    assert len(env.rewards) == 12
    assert {r.category for r in env.rewards.values()} == {"gripper", "object"}
    for grip, block, expected in cases:
        pos = jnp.asarray([[*grip, 0.5, *block]], jnp.float32)  # f32[1, 6]
        state = reset(jax.random.key(0)).replace(pos=jnp.tile(pos, (B, 1)))
        got = {name for name, r in env.rewards.items() if float(r(state)[0]) == 1.0}
        assert got == expected, (grip, block)
        for r in env.rewards.values():
            assert r(state).shape == (B,) and r(state).dtype == jnp.float32


def test_sample_states(env):
    states = jax.jit(env.sample_states, static_argnums=1)(jax.random.key(3), 512)
    pos = np.asarray(states.pos)
    assert states.obs.shape == (512, OBS_DIM) and pos.shape == (512, 6)
    off = np.asarray(env.rewards["block_off_table"](states))
    assert 0.2 < off.mean() < 0.7  # off-table block positions included
    assert np.asarray(env.rewards["gripper_off_table"](states)).mean() > 0.2
    over = off == 0
    np.testing.assert_allclose(pos[over, 5], S.BLOCK_REST_Z)
    np.testing.assert_allclose(pos[~over, 5], S.BLOCK_HALF)
    # every block whole on the table top or clear of the table's sides (none inside the table)
    dist = np.abs(pos[:, 3:5] - S.TABLE_POS[:2])  # f32[512, 2]
    assert np.all(dist[over] <= S.TABLE_HALF[:2] - S.BLOCK_HALF + 1e-6)
    assert np.all(np.any(dist[~over] >= S.TABLE_HALF[:2] + S.BLOCK_HALF - 1e-6, axis=1))
    for r in ("top", "left", "bottom", "right"):
        assert np.asarray(env.rewards[f"block_region_{r}"](states)).mean() > 0.1


@pytest.mark.timeout(900)  # a deadlock fails it; a loaded 2-core CPU must not
def test_no_hang_at_batch_1024():
    """MJX under vmap at B >= 512 on one device deadlocked in XLA's batched Cholesky: chunks of 256 (the
    largest allowed; the default is 64) avoid it."""
    big = envs.make("fetchpush", num_envs=1024, obs_type="state", n_substeps=1, chunk_size=256)
    state = big.reset(jax.random.key(0))
    state = jax.jit(big.step)(state, big.spec.actions.sample(jax.random.key(1), 1024))
    assert np.isfinite(np.asarray(state.obs)).all()


# ----------------------------------------------------------------------------------------------------- images
@pytest.fixture(scope="module")
def image_env():
    return envs.make("fetchpush", num_envs=4, obs_type="image", n_substeps=1)


@pytest.fixture(scope="module")
def renderers(image_env):
    from envs.fetchpush_brax import reference, render

    camera = image_env.camera
    return (
        jax.jit(lambda g, b, q: render.render(camera, g, b, q)),
        jax.jit(lambda g, b, q: reference.render(camera, g, b, q)),
    )


def _far_away(camera, n):
    """``f32[n, K, 12]`` primitive poses all behind the camera (culled), identity rotations."""
    from envs.fetchpush_brax.camera import NUM_PRIMS

    pose = np.concatenate([camera.origin - 10.0 * camera.forward, np.eye(3).reshape(9)]).astype(np.float32)
    return np.tile(pose, (n, NUM_PRIMS, 1))


def _compare(warp_img, ref_img):
    diff = np.abs(warp_img.astype(int) - ref_img.astype(int)).max(axis=-1)
    assert (diff <= 1).mean() >= 0.999, (diff > 1).mean()


def test_warp_renderer_matches_reference(image_env, renderers):
    states = jax.jit(image_env.sample_states, static_argnums=1)(jax.random.key(5), 64)
    q = states.q
    grip = states.pos[:, :3]
    # Tilted blocks too: random unit quaternions.
    quat = jax.random.normal(jax.random.key(6), (64, 4))
    quat = jnp.concatenate([q[:32, 6:10], quat[32:] / jnp.linalg.norm(quat[32:], axis=1, keepdims=True)])
    block = q[:, 3:6].at[32:, 2].set(S.BLOCK_REST_Z + 0.01)
    warp_img, ref_img = (np.asarray(f(grip, block, quat)) for f in renderers)
    assert warp_img.shape == (64, 64, 64, 3) and warp_img.dtype == np.uint8
    _compare(warp_img, ref_img)
    # sample_states renders with the Warp kernel (yaw-only quaternions: the first 32 are unchanged).
    np.testing.assert_array_equal(np.asarray(states.obs[:32]), warp_img[:32])


def test_warp_renderer_matches_reference_on_random_primitives(image_env):
    """Every primitive (boxes, the sphere, the capsule) at random positions in front of the camera, near and
    far, with random rotations: kernel and reference agree."""
    from envs.fetchpush_brax import camera as C
    from envs.fetchpush_brax import reference, render

    camera = image_env.camera
    n, k = 48, C.NUM_PRIMS
    keys = jax.random.split(jax.random.key(7), 3)
    depth = jax.random.uniform(keys[0], (n, k, 1), minval=0.03, maxval=1.2)  # some reach behind the camera
    side = jax.random.uniform(keys[1], (n, k, 2), minval=-0.35, maxval=0.35) * depth
    centre = (
        jnp.asarray(camera.origin)
        + depth * jnp.asarray(camera.forward)
        + side[..., :1] * jnp.asarray(camera.right)
        + side[..., 1:] * jnp.asarray(camera.up)
    )
    quat = jax.random.normal(keys[2], (n * k, 4))
    rot = C.quat_to_mat(quat / jnp.linalg.norm(quat, axis=1, keepdims=True)).reshape(n, k, 9)
    prims = jnp.concatenate([centre, rot], axis=-1).astype(jnp.float32)  # f32[n, K, 12]
    warp_img = np.asarray(jax.jit(lambda p: render.render_primitives(camera, p))(prims))
    ref_img = np.asarray(jax.jit(lambda p: reference.render_primitives(camera, p))(prims))
    background = np.asarray(reference.render_primitives(camera, _far_away(camera, 1)))[0]
    covered = (ref_img != background).any(axis=-1).mean()
    assert covered > 0.1, covered  # the primitives fill a good part of the images
    _compare(warp_img, ref_img)


def _one_primitive_image(camera, index, pose, rgb=(200.0, 0.0, 0.0)):
    """The Warp image ``u8[S, S, 3]`` of primitive ``index`` alone at ``pose: f32[12]``, coloured ``rgb``."""
    import dataclasses

    from envs.fetchpush_brax import render

    camera = dataclasses.replace(camera, rgb=np.tile(np.asarray(rgb, np.float32), (camera.rgb.shape[0], 1)))
    prims = _far_away(camera, 1)
    prims[0, index] = pose
    return np.asarray(render.render_primitives(camera, jnp.asarray(prims)))[0]


def _red(image):
    """Where ``image: u8[S, S, 3]`` shows the pure-red test colour (no background colour lacks green)."""
    return (image[..., 0] > 0) & (image[..., 1] == 0) & (image[..., 2] == 0)


def _check_mask(image, distance, radius, band=0.03):
    """Pixels whose ray passes within ``radius`` (``distance: f64[S, S]``, from the primitive's core) are
    red, the others not, except within ``band`` (relative) of the silhouette."""
    red = _red(image)
    inside, outside = distance < radius * (1 - band), distance > radius * (1 + band)
    assert inside.sum() > 50, inside.sum()
    assert red[inside].all() and not red[outside].any()


def test_sphere_covers_its_disc(image_env):
    from envs.fetchpush_brax import camera as C

    camera = image_env.camera
    size = camera.image_size
    rays = camera.rays.astype(np.float64)
    unit = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    p = 20 * size + 37  # the sphere's centre on this pixel's ray, 0.4 m away
    radius = float(camera.size[4, 0])
    centre = camera.origin + 0.4 * unit[p]
    pose = np.concatenate([centre, np.eye(3).reshape(9)]).astype(np.float32)
    image = _one_primitive_image(camera, 4, pose, rgb=(100.0, 0.0, 0.0))
    line = np.linalg.norm(np.cross(centre - camera.origin, unit), axis=1).reshape(size, size)
    _check_mask(image, line, radius)
    # Lambert shading: on the centre ray the normal is -ray.
    n = -unit[p]
    shade = C.AMBIENT + C.DIFFUSE * max(n @ C.LIGHT, 0) + C.HEADLIGHT * max(-(n @ camera.forward), 0)
    assert abs(int(image[20, 37, 0]) - int(100 * shade)) <= 1, (image[20, 37], 100 * shade)


def test_capsule_silhouette(image_env):
    camera = image_env.camera
    size = camera.image_size
    radius, half = (float(x) for x in camera.size[5, :2])
    # The axis along image right (the rotation's third column), 0.35 m in front of the camera.
    axis = camera.right.astype(np.float64)
    c0 = camera.up.astype(np.float64)
    rot = np.stack([c0, np.cross(axis, c0), axis], axis=1)
    assert np.isclose(np.linalg.det(rot), 1.0)
    centre = camera.origin + 0.35 * camera.forward
    pose = np.concatenate([centre, rot.reshape(9)]).astype(np.float32)
    image = _one_primitive_image(camera, 5, pose)
    unit = camera.rays / np.linalg.norm(camera.rays, axis=1, keepdims=True)
    segment = centre + np.linspace(-half, half, 801)[:, None] * axis  # f64[801, 3]
    rel = segment - camera.origin
    dist = np.linalg.norm(np.cross(rel[None], unit[:, None]), axis=-1).min(axis=1).reshape(size, size)
    _check_mask(image, dist, radius)
    red = _red(image)
    cols = np.nonzero(red.any(axis=0))[0]
    rows = np.nonzero(red.any(axis=1))[0]
    assert cols.size > rows.size  # a stadium lying along the image's rows


def _block_column(image, empty):
    changed = (image != empty).any(axis=-1)
    cols = np.nonzero(changed.any(axis=0))[0]
    assert cols.size, "block not visible"
    return cols.mean()


def test_block_moved_left_appears_left(renderers):
    warp_render = renderers[0]
    grip = jnp.tile(jnp.array([1.3, 1.0, 0.6]), (3, 1))
    block = jnp.array([[1.3, 0.8, S.BLOCK_REST_Z], [1.15, 0.8, S.BLOCK_REST_Z], [1.3, 0.8, 0.2]])  # last: hidden
    quat = jnp.tile(jnp.array([1.0, 0, 0, 0]), (3, 1))
    images = np.asarray(warp_render(grip, block, quat))
    assert _block_column(images[1], images[2]) < _block_column(images[0], images[2]) - 5
    assert abs(_block_column(images[0], images[2]) - 32) < 8  # x = 1.3 is near the centre (looking at 1.25)
    block_px = images[0][(images[0] != images[2]).any(axis=-1)]
    assert block_px.max() < 80  # Fetch's dark block on its white table


@pytest.fixture(scope="module")
def image_step(image_env):
    return jax.jit(image_env.step)


@pytest.fixture(scope="module")
def image_reset(image_env):
    return jax.jit(image_env.reset)


@pytest.mark.timeout(900)  # a deadlock fails it; a loaded 2-core CPU must not
def test_step_sharded_over_two_devices_equals_one_device(image_reset, image_step, tmp_path):
    """With two host devices the whole step (physics, Warp rendering, resets) runs per device under
    ``shard_map``: the same results as on one device."""
    import subprocess
    import sys

    out = tmp_path / "sharded.npz"
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-m", "tests.children.fetchpush_sharded_child", str(out)], cwd=repo,
                          capture_output=True, text=True, timeout=880)
    assert proc.returncode == 0, proc.stderr[-2000:]
    sharded = np.load(out)
    state = image_reset(jax.random.key(0))
    for action in jax.random.uniform(jax.random.key(1), (3, 4, 4), minval=-1.0, maxval=1.0):
        state = image_step(state, action)
    np.testing.assert_allclose(sharded["pos"], np.asarray(state.pos), atol=1e-5)
    np.testing.assert_allclose(sharded["qd"], np.asarray(state.qd), atol=1e-4)
    diff = np.abs(sharded["obs"].astype(int) - np.asarray(state.obs).astype(int)).max(axis=-1)
    assert (diff <= 1).mean() >= 0.999


def test_image_env_steps_and_resets(image_env, image_reset, image_step):
    state = image_reset(jax.random.key(0))
    assert (
        state.obs.shape == (4, 64, 64, 3)
        and state.obs.dtype == jnp.uint8
        and state.goal.shape == state.obs.shape
    )
    assert not np.array_equal(np.asarray(state.obs), np.asarray(state.goal))
    step = image_step
    for _ in range(50):
        new = step(state, jnp.zeros((4, 4)))
        if not new.truncated.any():
            np.testing.assert_array_equal(np.asarray(new.goal), np.asarray(state.goal))
        state = new
    assert np.asarray(state.truncated).all()
    q = state.q
    np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(image_env.render(q)))
    assert not np.array_equal(np.asarray(state.final_obs), np.asarray(state.obs))


def test_workspace_camera_sees_block_and_gripper_everywhere():
    """``camera="workspace"``: kernel and reference agree, and the block and the gripper are in view in nearly
    every diverse state, the block off the table too (contrastive RL's camera sees none of those)."""
    from envs.fetchpush_brax import reference, render

    env = envs.make("fetchpush", num_envs=4, obs_type="image", n_substeps=1, camera="workspace")
    camera = env.camera
    states = jax.jit(env.sample_states, static_argnums=1)(jax.random.key(8), 256)
    q = states.q
    grip, block, quat = q[:, :3] + jnp.asarray(S.GRIPPER_HOME), q[:, 3:6], q[:, 6:10]
    warp_render = jax.jit(lambda g, b, r: render.render(camera, g, b, r))
    images = np.asarray(warp_render(grip, block, quat))  # u8[256, 64, 64, 3]
    _compare(images, np.asarray(jax.jit(lambda g, b, r: reference.render(camera, g, b, r))(grip, block, quat)))
    np.testing.assert_array_equal(np.asarray(states.obs), images)
    away = jnp.broadcast_to(jnp.asarray([10.0, 10.0, -5.0]), block.shape)  # out of every view
    block_seen = np.any(images != np.asarray(warp_render(grip, away, quat)), axis=(1, 2, 3))  # bool[256]
    no_grip = np.asarray(warp_render(away + 1.0, block, quat))
    grip_seen = np.any(images != no_grip, axis=(1, 2, 3))
    alone_seen = np.any(no_grip != np.asarray(warp_render(away + 1.0, away, quat)), axis=(1, 2, 3))
    off = np.asarray(env.rewards["block_off_table"](states)) > 0
    assert 0.3 < off.mean() < 0.7
    assert block_seen.mean() >= 0.95 and block_seen[off].mean() >= 0.9, (block_seen.mean(), block_seen[off].mean())
    assert alone_seen.all()  # only the gripper above it ever hides the block
    assert grip_seen.all()
    with pytest.raises(ValueError, match="camera"):
        FetchPushConfig(camera="side")
