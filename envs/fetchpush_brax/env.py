"""The batched FetchPush: a gripper pushes a 5 cm block on a table (Brax MJX pipeline), goal reaching.

=============  ===============================================================================================
observation    ``obs_type="state"``: ``f32[B, 25]``, Fetch's layout: grip position (3), block position (3),
               block minus grip (3), finger state (2), block rotation as Euler angles (3), block linear
               velocity minus the grip's (3), block angular velocity (3), grip velocity (3), finger velocity
               (2); velocities times the control period 0.04 s as in Gymnasium-Robotics. The fingers are
               closed (FetchPush blocks the gripper): finger state and velocity 0, as Fetch reports them.
               ``obs_type="image"``: ``u8[B, S, S, 3]`` (``S = image_size``) from a fixed camera
               (``camera``: contrastive RL's, look-at ``(1.25, 0.8, 0.4)``, distance 0.65, azimuth 90,
               elevation -40, by default; or ``workspace``, from above; ``camera.py``), rendered by a
               Warp raycaster (``render.py``) or its pure-JAX reference (``reference.py``)
goal           same shape as ``obs``: the block at the target (on the table) and the gripper next to it,
               on the side it came from (5 cm before the target along the start-to-target direction)
action         ``f32[B, 4]`` in ``[-1, 1]``: grip ``dx, dy, dz`` (times 0.05 m, added to the servo target,
               which is clipped to the workspace) and the gripper command (ignored: FetchPush blocks it)
position       ``pos: f32[B, 6]``: grip ``x, y, z`` and block ``x, y, z`` in metres (world frame)
reward         1 while the block is within ``distance_threshold`` (0.05 m) of the target, else 0; episodes
               never terminate and are truncated after ``episode_length`` (50) steps
episode        start: gripper at FetchPush's home (``scene.GRIPPER_HOME``: the fingers at the block's
               level), block uniform within 0.15 m of it (at least 0.1 m away), target uniform within
               0.15 m of home; auto-reset draws from the env's own key;
               ``final_obs`` / ``final_pos`` keep what the step reached
=============  ===============================================================================================

Physics: ``brax.io.mjcf`` loads the primitive scene (``scene.py``); each env step is 20 substeps of
``brax.mjx.pipeline.step`` (0.002 s), batched with ``jax.vmap``. To avoid XLA's batched-Cholesky deadlock
at B >= 512 on one device (``docs/architecture.md``), each device runs its envs in chunks of at most ``chunk_size`` by
``lax.map``. When there are several host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``)
and they divide the batch, the whole ``step`` (physics, rendering, auto-reset) runs on each device's share
of the batch under ``jax.shard_map``: each device renders only its own envs (a Warp call outside it ran on
the gathered batch on every device, twice the work behind Warp's one lock) and the devices need not meet
within a step. Novel rewards: ``rewards.py``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import ClassVar, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.checks import check_bool, check_choice, check_positive, check_positive_int, set_field
from envs.core import BoxActions, Env, EnvSpec, NovelReward, TopDown, where_done
from envs.fetchpush_brax import scene as S
from envs.fetchpush_brax.rewards import make_rewards

OBS_DIM = 25
CONTROL_DT = S.TIMESTEP * S.N_SUBSTEPS  # 0.04 s
ACTION_SCALE = 0.05  # metres per unit action, as Fetch's mocap control
WORKSPACE_LO = np.array([0.95, 0.3, S.GRIP_Z_MIN], np.float32)  # z: the fingertips 1.5 mm above the table
WORKSPACE_HI = np.array([1.65, 1.2, 0.8], np.float32)
FINGER_STATE = np.zeros(2, np.float32)  # Fetch's blocked finger joints
NUM_CANDIDATES = 8  # block start candidates drawn per episode (the first at least 0.1 m from the grip)


@dataclasses.dataclass(frozen=True)
class FetchPushConfig:
    """Static configuration of a FetchPush (see the module docstring)."""

    name: ClassVar[str] = "fetchpush"
    continuous_actions: ClassVar[bool] = True

    obs_type: Literal["image", "state"] = "image"
    image_size: int = 64
    render_impl: Literal["warp", "reference"] = "warp"
    camera: Literal["crl", "workspace"] = "crl"
    """The image camera (``camera.VIEWS``): contrastive RL's (the paper's stated task; a block off the table is out
    of view) or ``workspace``, from above over the table and the floor around it (every Table-1 reward in view)."""
    episode_length: int = 50
    n_substeps: int = S.N_SUBSTEPS
    """Physics substeps per env step; 20 is Fetch's (tests use fewer where exact physics does not matter)."""
    distance_threshold: float = 0.05
    terminate_at_goal: bool = False
    """Part of the env contract; FetchPush, as Gymnasium-Robotics', never ends an episode at the goal (``True``
    is refused): success is ``reward`` (the block within ``distance_threshold``)."""
    obj_range: float = 0.15
    target_range: float = 0.15
    border: float = 0.05
    """Width in metres of the table border of the ``*_table_border`` rewards."""
    chunk_size: int = 64
    """Most envs stepped by one ``vmap`` on one device (XLA's batched Cholesky deadlocks at >= 512; at
    B = 1024, state, chunks of 64 gave 8 % more env steps per CPU second than 256, 32 no more than 64)."""
    shard: bool = True
    """Split the batch over all host devices when there are several and they divide it."""

    @property
    def image_observations(self) -> bool:
        """Whether observations are images (``obs_type="image"``)."""
        return self.obs_type == "image"

    def __post_init__(self):
        check_choice("obs_type", self.obs_type, ("image", "state"))
        check_choice("render_impl", self.render_impl, ("warp", "reference"))
        check_choice("camera", self.camera, ("crl", "workspace"))
        for name in ("image_size", "episode_length", "n_substeps", "chunk_size"):
            set_field(self, name, check_positive_int(name, getattr(self, name)))
        set_field(self, "terminate_at_goal", check_bool("terminate_at_goal", self.terminate_at_goal))
        if self.image_size < 8:
            raise ValueError(f"image_size must be an int >= 8, got {self.image_size!r}")
        if self.chunk_size > 256:
            raise ValueError(
                f"chunk_size must be at most 256 (MJX deadlock at >= 512), got {self.chunk_size!r}"
            )
        if self.terminate_at_goal:
            raise ValueError("FetchPush never terminates at the goal (as Gymnasium-Robotics' FetchPush): "
                             "terminate_at_goal must be False")
        for name in ("distance_threshold", "obj_range", "target_range", "border"):
            check_positive(name, getattr(self, name))
        if self.obj_range <= 0.1:
            raise ValueError(
                f"obj_range must exceed 0.1 (the block's least distance), got {self.obj_range!r}"
            )


@struct.dataclass
class FetchPushState:
    """Batched FetchPush state; every leaf has a leading batch axis ``B``."""

    obs: jax.Array  # f32[B, 25] or u8[B, S, S, 3]
    goal: jax.Array  # same as obs
    goal_pos: jax.Array  # f32[B, 3]: the block's target
    pos: jax.Array  # f32[B, 6]: grip xyz, block xyz
    reward: jax.Array  # f32[B]
    terminated: jax.Array  # bool[B]
    truncated: jax.Array  # bool[B]
    t: jax.Array  # int32[B]
    key: jax.Array  # key[B]
    q: jax.Array  # f32[B, 10]: slide offsets of the grip from home (3), block free joint (7)
    qd: jax.Array  # f32[B, 9]
    qacc_warmstart: jax.Array  # f32[B, 9]: the solver's warm start, carried between steps
    target: jax.Array  # f32[B, 3]: the grip servo's target (world frame)
    final_obs: jax.Array  # like obs: what this step reached, before any auto-reset
    final_pos: jax.Array  # f32[B, 6]


def quat_to_euler(quat: jax.Array) -> jax.Array:
    """``f32[N, 3]`` Euler angles (Gymnasium-Robotics' ``mat2euler`` convention, roll-pitch-yaw about the
    fixed x, y, z axes) of unit quaternions ``f32[N, 4]`` ``(w, x, y, z)``."""
    w, x, y, z = (quat[:, i] for i in range(4))
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw], axis=1)


def state_obs(q: jax.Array, qd: jax.Array) -> jax.Array:
    """Fetch's 25-dim observation ``f32[N, 25]`` from ``q: f32[N, 10]``, ``qd: f32[N, 9]``."""
    n = q.shape[0]
    grip = q[:, :3] + jnp.asarray(S.GRIPPER_HOME)
    block = q[:, 3:6]
    grip_vel = qd[:, :3] * CONTROL_DT
    block_vel = qd[:, 3:6] * CONTROL_DT
    # MuJoCo's free-joint angular velocity is in the body frame; Fetch reports the world-frame one.
    block_angvel = _rotate(q[:, 6:10], qd[:, 6:9]) * CONTROL_DT
    return jnp.concatenate(
        [
            grip,
            block,
            block - grip,
            jnp.broadcast_to(jnp.asarray(FINGER_STATE), (n, 2)),
            quat_to_euler(q[:, 6:10]),
            block_vel - grip_vel,
            block_angvel,
            grip_vel,
            jnp.zeros((n, 2), jnp.float32),
        ],
        axis=1,
    )  # f32[N, 25]


def _rotate(quat: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate ``v: f32[N, 3]`` by unit quaternions ``quat: f32[N, 4]`` ``(w, x, y, z)``."""
    w, u = quat[:, :1], quat[:, 1:]
    t = 2 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def make_template(sys):
    """A Brax MJX pipeline state to put each env's ``qpos`` / ``qvel`` / warm start / ``ctrl`` in before its
    substeps (``mjx.step`` recomputes every other field): ``mjx.make_data`` plus zeros for Brax's extra
    fields, shaped by ``jax.eval_shape`` of ``pipeline.init`` (2 s; compiling that ``mjx.forward`` took
    17 s here)."""
    from brax.mjx import pipeline
    from brax.mjx.base import State
    from mujoco import mjx

    q0, qd0 = jnp.asarray(sys.init_q), jnp.zeros(sys.qd_size())
    shapes = jax.eval_shape(lambda: pipeline.init(sys, q0, qd0))
    zeros = functools.partial(jax.tree.map, lambda a: jnp.zeros(a.shape, a.dtype))
    fields = dict(mjx.make_data(sys).__dict__, contact=zeros(shapes.contact))
    return State(q=q0, qd=qd0, x=zeros(shapes.x), xd=zeros(shapes.xd), **fields)


class FetchPush(Env):
    """A batch of ``num_envs`` FetchPush envs. See the module docstring for the interface."""

    name = "fetchpush"
    has_observation_ids = True

    def __init__(self, num_envs: int, config: FetchPushConfig = FetchPushConfig()):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if not isinstance(config, FetchPushConfig):
            raise ValueError(f"config must be a FetchPushConfig, got {type(config).__name__}")
        from brax.io import mjcf
        from brax.mjx import pipeline

        self.config = config
        self.num_envs = num_envs
        self.sys = mjcf.loads(S.fetchpush_xml())
        self._pipeline = pipeline
        size = config.image_size
        obs_shape = (OBS_DIM,) if config.obs_type == "state" else (size, size, 3)
        self.spec = EnvSpec(
            name="fetchpush",
            num_envs=num_envs,
            obs_shape=obs_shape,
            obs_dtype="float32" if config.obs_type == "state" else "uint8",
            actions=BoxActions(4),
            episode_length=config.episode_length,
        )
        self.rewards: dict[str, NovelReward] = make_rewards(config.border)
        self._template = make_template(self.sys)
        if config.obs_type == "image":
            from envs.fetchpush_brax import camera

            self.camera = camera.make_camera(size, config.camera)
            if config.render_impl == "warp":
                from envs.fetchpush_brax import render as impl
            else:
                from envs.fetchpush_brax import reference as impl
            self._render_impl = impl.render
        devices = jax.devices()
        self._mesh = None
        if config.shard and len(devices) > 1 and num_envs % len(devices) == 0:
            auto = (jax.sharding.AxisType.Auto,)  # inputs may come unsharded: shard_map splits them
            self._mesh = jax.make_mesh((len(devices),), ("envs",), axis_types=auto, devices=devices)

    def for_devices(self, num_devices: int) -> FetchPush:
        """One device's share of the batch, with no sharding of its own (it runs inside ``shard_map``)."""
        if self.num_envs % num_devices:
            raise ValueError(f"num_envs ({self.num_envs}) must be a multiple of the number of devices ({num_devices})")
        return self.replace_config(self.num_envs // num_devices, shard=False)

    ID_BIN = 0.025
    """Side in metres of the position bins of the observation ids (the top-down heatmaps' bins)."""

    def observation_ids(self, state: FetchPushState, final: bool = False) -> jax.Array:
        """``int32[B]`` simulator-state identity of each observation: the gripper's ``x, y, z`` and the block's
        ``x, y`` in bins of ``ID_BIN`` over the workspace, and whether the block is on the table (``final``: of
        ``final_pos``). Two images with one id differ by at most a bin's move of the gripper and the block (about
        two pixels at 64x64); the block's rotation is not in the id. State, not observation: an ablation."""
        pos = state.final_pos if final else state.pos  # f32[B, 6]
        lo = jnp.asarray(WORKSPACE_LO)
        counts = np.ceil((WORKSPACE_HI - WORKSPACE_LO) / self.ID_BIN).astype(np.int32)  # int32[3]
        grip = jnp.clip(jnp.floor((pos[:, 0:3] - lo) / self.ID_BIN).astype(jnp.int32), 0, counts - 1)
        block = jnp.clip(jnp.floor((pos[:, 3:5] - lo[:2]) / self.ID_BIN).astype(jnp.int32), 0, counts[:2] - 1)
        on_table = (pos[:, 5] >= S.TABLE_TOP).astype(jnp.int32)
        grip_id = (grip[:, 0] * counts[1] + grip[:, 1]) * counts[2] + grip[:, 2]
        block_id = (block[:, 0] * counts[1] + block[:, 1]) * 2 + on_table
        return grip_id * int(counts[0] * counts[1] * 2) + block_id

    def top_down(self) -> TopDown:
        """The workspace seen from above (``sample_states``' range of ``x, y``) in 2.5 cm bins; ``y`` grows away
        from the camera (up on the page)."""
        lo, hi = WORKSPACE_LO, WORKSPACE_HI
        shape = (round(float(hi[1] - lo[1]) / 0.025), round(float(hi[0] - lo[0]) / 0.025))
        extent = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        return TopDown(shape=shape, extent=extent, blocked=np.zeros(shape, bool), y_down=False)

    def reward_xy(self, state, reward: NovelReward) -> jax.Array:
        """The block's ``x, y`` for object rewards, the gripper's for the others."""
        return state.pos[:, 3:5] if reward.category == "object" else state.pos[:, 0:2]

    # -------------------------------------------------------------------------------------------- physics
    def _physics_one(self, q, qd, warm, ctrl):
        """``n_substeps`` Brax MJX substeps of one env: ``q: f32[10]``, ``qd, warm: f32[9]``,
        ``ctrl: f32[3]``."""
        data = self._template.replace(qpos=q, qvel=qd, qacc_warmstart=warm, ctrl=ctrl)

        def body(data, _):
            return self._pipeline.step(self.sys, data, ctrl), ()

        data, _ = jax.lax.scan(body, data, None, length=self.config.n_substeps)
        return data.qpos, data.qvel, data.qacc_warmstart

    def _physics_local(self, q, qd, warm, ctrl):
        """The physics of a batch on one device, in chunks of at most ``chunk_size`` envs (``lax.map``)."""
        n = q.shape[0]
        chunk = min(self.config.chunk_size, n)
        step = jax.vmap(self._physics_one)
        if n <= chunk:
            return step(q, qd, warm, ctrl)
        num = -(-n // chunk)
        pad = num * chunk - n
        args = [
            jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]) if pad else a for a in (q, qd, warm, ctrl)
        ]
        args = [a.reshape(num, chunk, *a.shape[1:]) for a in args]  # f32[C, chunk, ...]
        out = jax.lax.map(lambda a: step(*a), args)
        return tuple(o.reshape(num * chunk, *o.shape[2:])[:n] for o in out)

    def physics(self, q, qd, warm, ctrl):
        """One env step of physics for the batch: ``(q, qd, qacc_warmstart)`` after ``n_substeps`` substeps.

        ``q: f32[N, 10]``, ``qd, warm: f32[N, 9]``, ``ctrl: f32[N, 3]`` (servo targets relative to home).
        """
        if self._mesh is None or q.shape[0] % self._mesh.size:
            return self._physics_local(q, qd, warm, ctrl)
        spec = jax.sharding.PartitionSpec("envs")
        sharded = jax.shard_map(
            self._physics_local, mesh=self._mesh, in_specs=(spec,) * 4, out_specs=(spec,) * 3, check_vma=False
        )
        return sharded(q, qd, warm, ctrl)

    # ------------------------------------------------------------------------------------------ observing
    def make_q(self, grip: jax.Array, block: jax.Array, quat: jax.Array | None = None) -> jax.Array:
        """``q: f32[N, 10]`` from grip positions ``f32[N, 3]``, block positions ``f32[N, 3]`` and quaternions
        ``f32[N, 4]`` (identity when ``None``)."""
        if quat is None:
            quat = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32), (grip.shape[0], 4))
        return jnp.concatenate([grip - jnp.asarray(S.GRIPPER_HOME), block, quat], axis=1).astype(jnp.float32)

    @staticmethod
    def positions(q: jax.Array) -> jax.Array:
        """``pos: f32[N, 6]`` (grip xyz, block xyz) from ``q: f32[N, 10]``."""
        return jnp.concatenate([q[:, :3] + jnp.asarray(S.GRIPPER_HOME), q[:, 3:6]], axis=1)

    def render(self, q: jax.Array) -> jax.Array:
        """Camera images ``u8[N, S, S, 3]`` of configurations ``q: f32[N, 10]`` (one renderer launch)."""
        if self.config.obs_type != "image":
            raise ValueError("render needs obs_type='image'")
        return self._render_impl(self.camera, q[:, :3] + jnp.asarray(S.GRIPPER_HOME), q[:, 3:6], q[:, 6:10])

    def observe(self, q: jax.Array, qd: jax.Array) -> jax.Array:
        """Observations of configurations ``q: f32[N, 10]``, ``qd: f32[N, 9]`` (state vectors or images)."""
        if self.config.obs_type == "state":
            return state_obs(q, qd)
        return self.render(q)

    # ------------------------------------------------------------------------------------------- episodes
    def _draw(self, keys: jax.Array):
        """From per-env keys ``key[n]``: keys to carry on, start ``q: f32[n, 10]``, goal ``q``, target."""
        split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)  # key[n, 3]
        n = keys.shape[0]
        home = jnp.asarray(S.GRIPPER_HOME)
        cfg = self.config
        cand = jax.vmap(lambda k: jax.random.uniform(k, (NUM_CANDIDATES, 2), minval=-1.0, maxval=1.0))(
            split[:, 1]
        )  # f32[n, K, 2]
        cand = cand * cfg.obj_range
        ok = jnp.sqrt(jnp.sum(cand**2, axis=-1)) >= 0.1  # bool[n, K]
        first = jnp.argmax(ok, axis=1)
        offset = jnp.take_along_axis(cand, first[:, None, None], axis=1)[:, 0]  # f32[n, 2]
        # None valid (probability ~ 0.35^8): push the first candidate out to 0.1 m.
        norm = jnp.maximum(jnp.sqrt(jnp.sum(offset**2, axis=1, keepdims=True)), 1e-6)
        offset = jnp.where(ok.any(axis=1)[:, None], offset, offset / norm * 0.1)
        z = jnp.full((n, 1), S.BLOCK_REST_Z, jnp.float32)
        block = jnp.concatenate([home[:2] + offset, z], axis=1)  # f32[n, 3]
        grip = jnp.broadcast_to(home, (n, 3))
        tgt = jax.vmap(lambda k: jax.random.uniform(k, (2,), minval=-1.0, maxval=1.0))(split[:, 2])
        target = jnp.concatenate([home[:2] + tgt * cfg.target_range, z], axis=1)  # f32[n, 3]
        direction = target[:, :2] - block[:, :2]
        direction = direction / jnp.maximum(jnp.sqrt(jnp.sum(direction**2, axis=1, keepdims=True)), 1e-6)
        goal_grip = jnp.concatenate([target[:, :2] - 0.05 * direction, z + 0.005], axis=1)
        return split[:, 0], self.make_q(grip, block), self.make_q(goal_grip, target), target

    def _episodes(self, keys, q, target, obs, goal_obs) -> FetchPushState:
        n = q.shape[0]
        pos = self.positions(q)
        zeros9 = jnp.zeros((n, 9), jnp.float32)
        return FetchPushState(
            obs=obs,
            goal=goal_obs,
            goal_pos=target,
            pos=pos,
            reward=jnp.zeros(n, jnp.float32),
            terminated=jnp.zeros(n, bool),
            truncated=jnp.zeros(n, bool),
            t=jnp.zeros(n, jnp.int32),
            key=keys,
            q=q,
            qd=zeros9,
            qacc_warmstart=zeros9,
            target=pos[:, :3],
            final_obs=obs,
            final_pos=pos,
        )

    def _new_episodes(self, keys: jax.Array) -> FetchPushState:
        keys, q, goal_q, target = self._draw(keys)
        n = q.shape[0]
        obs = self.observe(jnp.concatenate([q, goal_q]), jnp.zeros((2 * n, 9), jnp.float32))
        return self._episodes(keys, q, target, obs[:n], obs[n:])

    # ------------------------------------------------------------------------------------------------ API
    def reset(self, key: jax.Array) -> FetchPushState:
        """``num_envs`` new episodes (see the module docstring)."""
        return self._new_episodes(jax.random.split(key, self.num_envs))

    def step(self, state: FetchPushState, action: jax.Array) -> FetchPushState:
        """One action per env (``action: f32[B, 4]``), then auto-reset of finished episodes.

        ``reward``, ``terminated`` and ``truncated`` are this transition's; where it ended the episode,
        ``obs`` and ``goal`` belong to the next one and ``final_obs`` / ``final_pos`` hold what the
        action reached. Images: the stepped configurations are rendered every step; the next
        episodes' start and goal images only on steps where some episode ended (``lax.cond``: with
        equal episode lengths, every 50th step; with several devices, where some episode on that device
        ended). With several host devices that divide the batch, each runs this on its share of the envs
        (``jax.shard_map``; the module docstring says why).
        """
        n = self.num_envs
        if action.shape != (n, 4):
            raise ValueError(f"action must be f32[{n}, 4], got shape {action.shape}")
        if self._mesh is None:
            return self._step_local(state, action)
        spec = jax.sharding.PartitionSpec("envs")
        sharded = jax.shard_map(
            self._step_local, mesh=self._mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False
        )
        return sharded(state, action)

    def _step_local(self, state: FetchPushState, action: jax.Array) -> FetchPushState:
        """``step`` on a share of the batch (all of it on one device): ``action: f32[n, 4]``."""
        n = action.shape[0]
        # A jitted step cannot raise: NaN counts as 0, the rest is clipped to the box (BoxActions' rule).
        action = jnp.clip(jnp.nan_to_num(action.astype(jnp.float32), nan=0.0), -1.0, 1.0)
        target = jnp.clip(
            state.target + ACTION_SCALE * action[:, :3], jnp.asarray(WORKSPACE_LO), jnp.asarray(WORKSPACE_HI)
        )  # f32[n, 3]
        ctrl = target - jnp.asarray(S.GRIPPER_HOME)
        q, qd, warm = self._physics_local(state.q, state.qd, state.qacc_warmstart, ctrl)
        pos = self.positions(q)  # f32[n, 6]
        reward = (
            jnp.sqrt(jnp.sum((pos[:, 3:] - state.goal_pos) ** 2, axis=1)) < self.config.distance_threshold
        )
        t = state.t + 1
        truncated = t >= self.config.episode_length
        terminated = jnp.zeros(n, bool)
        done = truncated

        keys, q0, goal_q, goal_pos = self._draw(state.key)
        if self.config.obs_type == "state":
            final_obs = state_obs(q, qd)
            new_obs, new_goal = state_obs(q0, jnp.zeros_like(qd)), state_obs(goal_q, jnp.zeros_like(qd))
        else:
            final_obs = self.render(q)

            def fresh_images():
                images = self.render(jnp.concatenate([q0, goal_q]))
                return images[:n], images[n:]

            new_obs, new_goal = jax.lax.cond(done.any(), fresh_images, lambda: (final_obs, state.goal))
        fresh = self._episodes(keys, q0, goal_pos, new_obs, new_goal)
        stepped = state.replace(obs=final_obs, pos=pos, t=t, key=keys, q=q, qd=qd, qacc_warmstart=warm,
                                target=target)  # fmt: skip
        return where_done(done, fresh, stepped).replace(
            reward=reward.astype(jnp.float32),
            terminated=terminated,
            truncated=truncated,
            final_obs=final_obs,
            final_pos=pos,
        )

    def sample_states(self, key: jax.Array, n: int) -> FetchPushState:
        """``n`` states independent of any policy: grip ``x, y`` uniform over the workspace (the table and
        0.1 m around it), ``z`` uniform in ``[0.42, 0.6]``; block ``x, y`` uniform over the same area (so some
        off the table), resting on the table top (a centre within 2.5 cm of an edge pulled in) or, off it, on the
        floor (a centre within 2.5 cm of the table's side pushed out, clear of the table), with a uniform yaw.
        Each observed (rendered for images); the goals are those of fresh episodes."""
        n = check_positive_int("n", n)
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        k1, k2 = jax.random.split(key)
        lo, hi = jnp.asarray(WORKSPACE_LO), jnp.asarray(WORKSPACE_HI)
        u = jax.random.uniform(k1, (n, 6))
        grip = jnp.stack(
            [
                lo[0] + u[:, 0] * (hi[0] - lo[0]),
                lo[1] + u[:, 1] * (hi[1] - lo[1]),
                lo[2] + u[:, 2] * (0.6 - lo[2]),
            ],
            axis=1,
        )
        bxy = jnp.stack([lo[0] + u[:, 3] * (hi[0] - lo[0]), lo[1] + u[:, 4] * (hi[1] - lo[1])], axis=1)
        # A centre over the table rests on it, pulled in to hold the whole block; one off it rests on the floor,
        # pushed out to clear the table's sides (no block inside the table).
        centre, half = jnp.asarray(S.TABLE_POS[:2]), jnp.asarray(S.TABLE_HALF[:2])
        rel = bxy - centre  # f32[n, 2]
        over = jnp.all(jnp.abs(rel) <= half, axis=1)  # bool[n]
        inside = centre + jnp.clip(rel, -(half - S.BLOCK_HALF), half - S.BLOCK_HALF)
        gap = jnp.abs(rel) - half  # f32[n, 2]: > 0 on the sides the centre lies beyond
        beyond = gap >= jnp.max(gap, axis=1, keepdims=True)  # bool[n, 2]: the side it left by the most
        pushed = jnp.where(beyond, jnp.sign(rel) * jnp.maximum(jnp.abs(rel), half + S.BLOCK_HALF), rel)
        bxy = jnp.where(over[:, None], inside, centre + pushed)
        bz = jnp.where(over, S.BLOCK_REST_Z, S.BLOCK_HALF)
        yaw = u[:, 5] * jnp.float32(2 * math.pi)
        quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], axis=1)
        q = self.make_q(grip, jnp.concatenate([bxy, bz[:, None]], axis=1), quat)
        keys, _, goal_q, target = self._draw(jax.random.split(k2, n))
        obs = self.observe(jnp.concatenate([q, goal_q]), jnp.zeros((2 * n, 9), jnp.float32))
        return self._episodes(keys, q, target, obs[:n], obs[n:])
