"""The batched Maze: a Memory-Maze-like 3-D maze of rooms and corridors seen in first person, goal reaching.

=============  ===============================================================================================
observation    ``u8[B, S, S, 3]`` (``S = image_size``, 64 by default): the first-person RGB image at the
               agent's pose, rendered by Warp kernels (``render.py``) or the pure-JAX reference
               (``reference.py``)
goal           ``u8[B, S, S, 3]``: the image seen from the goal pose
action         ``int32[B]`` in Memory Maze's {0: noop, 1: forward, 2: left, 3: right, 4: forward-left,
               5: forward-right}; turning comes first (``turn_step`` radians), then a forward move of
               ``move_step`` cells in sub-steps, each followed by pushing the agent's disc
               (``agent_radius``) out of the wall cells around it
position       ``f32[B, 2]``: ``(x, y)`` in cell units (``y`` grows down the text layout);
               ``heading: f32[B]`` in ``[0, 2 pi)``, forward ``(cos h, sin h)``; ``left`` decreases ``h``
               (the image is not mirrored)
reward         1 on the step that reaches the goal pose (within ``goal_radius`` and ``goal_heading_tol``; the
               episode then terminates), else 0
episode        truncated after ``episode_length`` steps; auto-reset draws a new start and goal pose from the
               env's own key; ``final_obs`` / ``final_pos`` / ``final_heading`` keep the pose the step reached
=============  ===============================================================================================

The maze (``layouts.py``) is one per env object, shared by the batch: generated from ``seed`` (``size`` x
``size`` cells, ``num_rooms`` rooms) or given as a named / text ``layout``. Novel rewards: ``rewards.py``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.checks import check_bool, check_choice, check_int, check_positive, check_positive_int, set_field
from envs.core import DiscreteActions, Env, EnvSpec, NovelReward, ProbeWorld, TopDown, draw_where_done, where_done
from envs.maze_raster import reference
from envs.maze_raster import render as warp_render
from envs.maze_raster.layouts import LAYOUTS, MazeLayout, make_layout
from envs.maze_raster.rewards import make_rewards
from envs.maze_raster.scene import Camera, build_scene

RENDER_IMPLS = {
    "warp": (warp_render.render, warp_render.render_step),
    "reference": (reference.render, reference.render_step),
}
ACTION_NAMES = ("noop", "forward", "left", "right", "forward_left", "forward_right")
TURN = np.array([0, 0, -1, 1, -1, 1], np.float32)  # sign of the heading change per action
FORWARD = np.array([0, 1, 0, 0, 1, 1], np.float32)
NEIGHBOURS = tuple((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1))
SAMPLE_TRIES = 16
"""Candidate positions drawn per sampled pose (rejection sampling of the free region)."""
UNROLLED_SUBSTEPS = 8
"""Collision sub-steps per move unrolled in the step; more run as a ``fori_loop``."""
MAX_SUBSTEPS = 4096
"""The most sub-steps a move may take (``move_step / (0.5 * agent_radius)``): beyond, the config is refused."""


@dataclasses.dataclass(frozen=True)
class MazeConfig:
    """Static configuration of a Maze (see the module docstring). Angles are in radians except ``fov_deg``."""

    name: ClassVar[str] = "maze"
    continuous_actions: ClassVar[bool] = False
    image_observations: ClassVar[bool] = True

    layout: str | None = None
    """``None``: generated from ``size``, ``num_rooms``, ``seed``; else a name in ``LAYOUTS`` or a text."""
    size: int = 9
    num_rooms: int = 4
    """Four rooms in the default 9x9 maze, so that pairs of rooms sharing no passage exist (the paper's "disjoint
    rooms" reward); with three the generator links every pair."""
    seed: int = 0
    image_size: int = 64
    fov_deg: float = 90.0
    agent_radius: float = 0.2
    move_step: float = 0.25
    turn_step: float = math.pi / 12
    goal_radius: float = 0.5
    goal_heading_tol: float = math.pi / 6
    episode_length: int = 100
    terminate_at_goal: bool = True
    """End the episode on reaching the goal pose (the goal-reaching task); off for reward-driven rollouts."""
    view_centre: int = 16
    """Width in pixel columns of the centre region the ``look_*`` rewards look at."""
    look_wall_distance: float = 1.5
    render_impl: Literal["warp", "reference"] = "warp"

    def __post_init__(self):
        if self.layout is not None and (not isinstance(self.layout, str) or "\n" not in self.layout):
            check_choice("layout", self.layout, (None, *LAYOUTS))
        for name in ("size", "num_rooms", "image_size", "episode_length", "view_centre"):
            set_field(self, name, check_positive_int(name, getattr(self, name)))
        set_field(self, "seed", check_int("seed", self.seed, 0))
        set_field(self, "terminate_at_goal", check_bool("terminate_at_goal", self.terminate_at_goal))
        if self.layout is None and (self.size < 7 or self.size % 2 == 0):
            raise ValueError(f"size must be an odd int >= 7, got {self.size!r}")
        if self.image_size < 8 or self.image_size % 2:
            raise ValueError(f"image_size must be an even int >= 8, got {self.image_size!r}")
        if self.render_impl == "warp" and self.image_size % 4:
            raise ValueError(f"the Warp renderer needs an image_size that is a multiple of 4, got {self.image_size!r}")
        if not 0 < self.fov_deg < 180:
            raise ValueError(f"fov_deg must be in (0, 180), got {self.fov_deg!r}")
        check_positive("agent_radius", self.agent_radius)
        if self.agent_radius >= 0.5:
            raise ValueError(f"agent_radius must be below 0.5 (half a corridor), got {self.agent_radius!r}")
        for name in ("move_step", "turn_step", "goal_radius", "goal_heading_tol", "look_wall_distance"):
            check_positive(name, getattr(self, name))
        if self.move_step / (0.5 * self.agent_radius) > MAX_SUBSTEPS:
            raise ValueError(f"move_step / agent_radius must be at most {MAX_SUBSTEPS // 2} (collision sub-steps of "
                             f"half a radius each), got move_step={self.move_step!r}, "
                             f"agent_radius={self.agent_radius!r}")
        if self.view_centre % 2 or self.view_centre > self.image_size:
            raise ValueError(f"view_centre must be even and at most image_size, got {self.view_centre!r}")
        check_choice("render_impl", self.render_impl, tuple(RENDER_IMPLS))


@struct.dataclass
class MazeState:
    """Batched Maze state; every leaf has a leading batch axis ``B``."""

    obs: jax.Array  # u8[B, S, S, 3]
    goal: jax.Array  # u8[B, S, S, 3]
    goal_pos: jax.Array  # f32[B, 2]
    goal_heading: jax.Array  # f32[B]
    pos: jax.Array  # f32[B, 2]
    heading: jax.Array  # f32[B]
    reward: jax.Array  # f32[B]
    terminated: jax.Array  # bool[B]
    truncated: jax.Array  # bool[B]
    t: jax.Array  # int32[B]: steps taken in the current episode
    key: jax.Array  # key[B]: each env's own random stream
    final_obs: jax.Array  # u8[B, S, S, 3]: the image this step reached, before any auto-reset
    final_pos: jax.Array  # f32[B, 2]
    final_heading: jax.Array  # f32[B]


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Angles in ``[0, 2 pi)``."""
    return jnp.mod(angle, jnp.float32(2 * math.pi))


def angle_diff(a: jax.Array, b: jax.Array) -> jax.Array:
    """``|a - b|`` on the circle, in ``[0, pi]``."""
    d = jnp.mod(a - b + jnp.float32(math.pi), jnp.float32(2 * math.pi)) - jnp.float32(math.pi)
    return jnp.abs(d)


class Maze(Env):
    """A batch of ``num_envs`` Mazes sharing one maze. See the module docstring for the interface."""

    name = "maze"
    has_observation_ids = True

    def __init__(self, num_envs: int, config: MazeConfig = MazeConfig()):
        check_positive_int("num_envs", num_envs)
        self.config = config
        self.num_envs = num_envs
        self.layout: MazeLayout = make_layout(config.layout, config.size, config.num_rooms, config.seed)
        self.height, self.width = self.layout.shape
        self.camera = Camera(image_size=config.image_size, fov_deg=config.fov_deg)
        self.scene = build_scene(self.layout, self.camera)
        size = config.image_size
        self.spec = EnvSpec(
            name="maze",
            num_envs=num_envs,
            obs_shape=(size, size, 3),
            obs_dtype="uint8",
            actions=DiscreteActions(len(ACTION_NAMES)),
            episode_length=config.episode_length,
        )
        self._walls = jnp.asarray(self.layout.walls)  # bool[Hg, Wg]
        self._free_cells = jnp.asarray(self.layout.free_cells)  # int32[F, 2] (row, col)
        padded = np.pad(self.layout.walls, 1, constant_values=True)
        mask = np.zeros(self.layout.shape, np.int32)
        for k, (dr, dc) in enumerate(NEIGHBOURS):
            mask |= padded[1 + dr : 1 + dr + self.height, 1 + dc : 1 + dc + self.width].astype(np.int32) << k
        self._neighbour_mask = jnp.asarray(mask.reshape(-1))  # int32[Hg * Wg]: bit k = neighbour k is a wall
        self._render, self._render_step = RENDER_IMPLS[config.render_impl]
        self.rewards: dict[str, NovelReward] = make_rewards(
            self.layout, self.scene, self.cell_index, config.view_centre, config.look_wall_distance
        )

    # ----------------------------------------------------------------------------------------------- geometry
    def cell_index(self, pos: jax.Array) -> jax.Array:
        """``int32[...]`` flat index ``row * W + col`` of the cell of each ``(x, y)`` of ``pos: f32[..., 2]``
        (clipped to the grid)."""
        col = jnp.clip(jnp.floor(pos[..., 0]).astype(jnp.int32), 0, self.width - 1)
        row = jnp.clip(jnp.floor(pos[..., 1]).astype(jnp.int32), 0, self.height - 1)
        return row * self.width + col

    # An observation's identity is its pose binned into half cells and heading bins of two turn steps (12 bins
    # of 30 degrees at the default pi / 12, a third of the 90-degree field of view). Measured on 20,000 uniform
    # poses of the default maze (mean absolute pixel difference, 0-255): two images with one id differ by 8.6
    # on average, as much as the images before and after one action (7.1 forward, 8.5 turn), against 29 for
    # random pairs; whole cells and 8 bins give 13 (coarser ids would call different views "the same"), quarter
    # cells and 24 bins 5.5 with 5x the ids (finer ones split near-identical views, e.g. a turn and back).
    ID_CELL_SPLIT = 2
    """Position bins per cell side of the observation ids (2: half cells, two forward steps wide)."""
    ID_TURNS_PER_BIN = 2
    """Turn steps per heading bin of the observation ids."""

    @property
    def num_heading_bins(self) -> int:
        """Heading bins of the observation ids: ``round(2 pi / (ID_TURNS_PER_BIN * turn_step))``, at least 1."""
        return max(1, round(2 * math.pi / (self.ID_TURNS_PER_BIN * self.config.turn_step)))

    @property
    def num_observation_ids(self) -> int:
        """Ids range over ``[0, num_observation_ids)`` (walls included; only free sub-cells occur)."""
        return self.height * self.width * self.ID_CELL_SPLIT**2 * self.num_heading_bins

    def pose_ids(self, pos: jax.Array, heading: jax.Array) -> jax.Array:
        """``int32[...]`` observation id of poses ``pos: f32[..., 2]``, ``heading: f32[...]``: the sub-cell
        (``ID_CELL_SPLIT`` per cell side, row-major) times ``num_heading_bins`` plus the heading bin."""
        split, bins = self.ID_CELL_SPLIT, self.num_heading_bins
        col = jnp.clip(jnp.floor(pos[..., 0] * split).astype(jnp.int32), 0, self.width * split - 1)
        row = jnp.clip(jnp.floor(pos[..., 1] * split).astype(jnp.int32), 0, self.height * split - 1)
        turn = jnp.floor(wrap_angle(heading) * jnp.float32(bins / (2 * math.pi))).astype(jnp.int32) % bins
        return (row * (self.width * split) + col) * bins + turn

    def observation_ids(self, state: MazeState, final: bool = False) -> jax.Array:
        """``int32[B]`` identity of what each env observes (:meth:`pose_ids` of its pose): equal ids, nearly the
        same image, so subset labels between sequences are exact over ids. ``final``: of the image the last
        step reached (``final_obs``, at ``final_pos`` / ``final_heading``)."""
        if final:
            return self.pose_ids(state.final_pos, state.final_heading)
        return self.pose_ids(state.pos, state.heading)

    def id_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One representative pose per observation id of the free region: the centre of every free sub-cell
        facing the centre of every heading bin. Returns ``pos: f32[C, 2]``, ``heading: f32[C]`` and their ids
        ``int32[C]`` (distinct, sorted). Sub-cell centres are ``1 / (2 ID_CELL_SPLIT)`` from the cell's sides,
        inside the agent's free region while ``agent_radius`` is smaller (0.2 < 0.25 by default)."""
        split, bins = self.ID_CELL_SPLIT, self.num_heading_bins
        sub = (np.arange(split, dtype=np.float32) + 0.5) / split  # f32[split]
        cells = self.layout.free_cells[:, ::-1].astype(np.float32)  # f32[F, 2] (x, y) lower corners
        offsets = np.stack(np.meshgrid(sub, sub, indexing="ij"), -1).reshape(-1, 2)[:, ::-1]  # f32[split^2, 2]
        pos = (cells[:, None] + offsets[None]).reshape(-1, 2)  # f32[F * split^2, 2]
        heading = ((np.arange(bins, dtype=np.float32) + 0.5) * (2 * math.pi / bins)).astype(np.float32)
        pos = np.repeat(pos, bins, axis=0)
        heading = np.tile(heading, len(pos) // bins)
        ids = np.asarray(self.pose_ids(jnp.asarray(pos), jnp.asarray(heading)))
        order = np.argsort(ids)
        return pos[order], heading[order], ids[order]

    def probe_world(self) -> ProbeWorld:
        """Every observation id of the free region, seen from its representative pose (:meth:`id_poses`), with
        the room of its cell."""
        pos, heading, ids = self.id_poses()
        chunk = 1024  # poses rendered per call (bounds memory)
        parts = [self.render(jnp.asarray(pos[i : i + chunk]), jnp.asarray(heading[i : i + chunk]))
                 for i in range(0, len(pos), chunk)]  # fmt: skip
        obs = np.concatenate([np.asarray(p) for p in parts])
        cell = np.asarray(self.cell_index(jnp.asarray(pos)))
        return ProbeWorld(obs=obs, pos=pos, state_id=ids, room=self.layout.room_ids.reshape(-1)[cell])

    def top_down(self) -> TopDown:
        """One bin per cell; walls blocked (a bin shows the mean over the headings of the poses in it)."""
        return TopDown(shape=(self.height, self.width), extent=(0.0, float(self.width), 0.0, float(self.height)),
                       blocked=self.layout.walls.copy())  # fmt: skip

    def _neighbour_walls(self, x: jax.Array, y: jax.Array):
        """For each of the 9 cells around the points ``(x, y)`` (``f32[N]`` each): ``(is_wall, col, row)``,
        ``bool[N]`` and the cell's lower corner ``f32[N]`` twice. One gather per point:
        ``self._neighbour_mask`` packs, per cell, which of its 9 neighbours are walls."""
        cx, cy = jnp.floor(x), jnp.floor(y)
        mask = self._neighbour_mask[self.cell_index(jnp.stack([x, y], axis=-1))]  # int32[N]
        return [(((mask >> k) & 1) == 1, cx + dc, cy + dr) for k, (dr, dc) in enumerate(NEIGHBOURS)]

    def clearance(self, pos: jax.Array) -> jax.Array:
        """``f32[N]`` distance from each position to the nearest wall cell of its 9 neighbours (0 inside)."""
        x, y = pos[:, 0], pos[:, 1]
        best = jnp.full(x.shape, jnp.inf, jnp.float32)
        for wall, lx, ly in self._neighbour_walls(x, y):
            dx = x - jnp.clip(x, lx, lx + 1.0)
            dy = y - jnp.clip(y, ly, ly + 1.0)
            best = jnp.where(wall, jnp.minimum(best, dx * dx + dy * dy), best)
        return jnp.sqrt(best)

    def _push_out(self, x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Move each disc of radius ``agent_radius`` at ``(x, y)`` out of the wall cells it overlaps."""
        radius = jnp.float32(self.config.agent_radius)
        for wall, lx, ly in self._neighbour_walls(x, y):
            qx, qy = jnp.clip(x, lx, lx + 1.0), jnp.clip(y, ly, ly + 1.0)  # nearest point of that cell's box
            dx, dy = x - qx, y - qy
            dist = jnp.sqrt(dx * dx + dy * dy)  # f32[N]
            scale = radius / jnp.maximum(dist, 1e-6)
            hit = wall & (dist < radius) & (dist > 0)
            x = jnp.where(hit, qx + dx * scale, x)
            y = jnp.where(hit, qy + dy * scale, y)
        return x, y

    def move(self, pos: jax.Array, heading: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Apply ``action: int32[N]`` to ``pos: f32[N, 2]``, ``heading: f32[N]``: turn, then move, collide."""
        action = jnp.clip(action, 0, len(ACTION_NAMES) - 1)
        heading = wrap_angle(heading + jnp.asarray(TURN)[action] * jnp.float32(self.config.turn_step))
        num_sub = max(1, math.ceil(self.config.move_step / (0.5 * self.config.agent_radius)))
        step = jnp.asarray(FORWARD)[action] * jnp.float32(self.config.move_step / num_sub)  # f32[N]
        dx, dy = jnp.cos(heading) * step, jnp.sin(heading) * step  # f32[N] each
        x, y = pos[:, 0], pos[:, 1]
        if num_sub <= UNROLLED_SUBSTEPS:  # the default's 3: unrolled
            for _ in range(num_sub):
                x, y = self._push_out(x + dx, y + dy)
        else:  # a small agent_radius: a loop inside the jit, so tracing and compiling stay bounded
            x, y = jax.lax.fori_loop(0, num_sub, lambda _, xy: self._push_out(xy[0] + dx, xy[1] + dy), (x, y))
        return jnp.stack([x, y], axis=1), heading

    def render(self, pos: jax.Array, heading: jax.Array) -> jax.Array:
        """Images ``u8[N, S, S, 3]`` at ``pos: f32[N, 2]``, ``heading: f32[N]`` (one launch)."""
        return self._render(self.scene, jnp.concatenate([pos, heading[:, None]], axis=1))

    def _poses_from_uniform(self, u: jax.Array) -> jax.Array:
        """Poses ``f32[N, 3]`` uniform over the free region (``clearance >= agent_radius``) and headings,
        from uniforms ``u: f32[N, 3 * SAMPLE_TRIES + 1]`` (rejection sampling: the first valid candidate;
        in the rare case none is valid, the first candidate's cell inset by the radius)."""
        n = u.shape[0]
        num_free = self._free_cells.shape[0]
        cand_u = u[:, :-1].reshape(n, SAMPLE_TRIES, 3)  # f32[N, T, 3]
        index = jnp.minimum((cand_u[..., 0] * num_free).astype(jnp.int32), num_free - 1)  # int32[N, T]
        cells = self._free_cells[index]  # int32[N, T, 2] (row, col)
        cand = cells[..., ::-1].astype(jnp.float32) + cand_u[..., 1:]  # f32[N, T, 2] (x, y)
        ok = (self.clearance(cand.reshape(-1, 2)) >= self.config.agent_radius).reshape(n, SAMPLE_TRIES)
        first = jnp.argmax(ok, axis=1)  # int32[N]: the first valid candidate
        r = jnp.float32(self.config.agent_radius)
        fallback = cand[:, 0] - cand_u[:, 0, 1:] + r + cand_u[:, 0, 1:] * (1 - 2 * r)  # inset in the cell
        pos = jnp.where(
            ok.any(axis=1)[:, None], jnp.take_along_axis(cand, first[:, None, None], axis=1)[:, 0], fallback
        )
        heading = wrap_angle(u[:, -1] * jnp.float32(2 * math.pi))
        return jnp.concatenate([pos, heading[:, None]], axis=1)

    def _draw(self, keys: jax.Array):
        """From per-env keys ``key[n]``: the keys to carry on, a start and a goal pose ``f32[n, 3]`` each."""
        split = jax.vmap(jax.random.split)(keys)  # key[n, 2]
        start, goal = self._draw_poses(split[:, 1])
        return split[:, 0], start, goal

    def _draw_poses(self, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        """A start and a goal pose ``f32[n, 3]`` each from the draw keys ``key[n]`` (the second half of a split)."""
        width = 3 * SAMPLE_TRIES + 1
        u = jax.vmap(lambda k: jax.random.uniform(k, (2, width)))(keys)  # f32[n, 2, width]
        poses = self._poses_from_uniform(u.reshape(-1, width)).reshape(-1, 2, 3)  # f32[n, 2, 3]
        return poses[:, 0], poses[:, 1]

    def _episodes(self, keys, start, goal, obs, goal_obs) -> MazeState:
        """The first state of new episodes from ``start``, ``goal``: ``f32[n, 3]`` poses and their images."""
        n = start.shape[0]
        return MazeState(
            obs=obs,
            goal=goal_obs,
            goal_pos=goal[:, :2],
            goal_heading=goal[:, 2],
            pos=start[:, :2],
            heading=start[:, 2],
            reward=jnp.zeros(n, jnp.float32),
            terminated=jnp.zeros(n, bool),
            truncated=jnp.zeros(n, bool),
            t=jnp.zeros(n, jnp.int32),
            key=keys,
            final_obs=obs,
            final_pos=start[:, :2],
            final_heading=start[:, 2],
        )

    def _new_episodes(self, keys: jax.Array) -> MazeState:
        keys, start, goal = self._draw(keys)
        n = start.shape[0]
        images = self._render(self.scene, jnp.concatenate([start, goal]))  # one launch: u8[2n, S, S, 3]
        return self._episodes(keys, start, goal, images[:n], images[n:])

    # ------------------------------------------------------------------------------------------------- API
    def reset(self, key: jax.Array) -> MazeState:
        """``num_envs`` new episodes: start and goal poses uniform over the free region and headings."""
        return self._new_episodes(jax.random.split(key, self.num_envs))

    def step(self, state: MazeState, action: jax.Array) -> MazeState:
        """One action per env (``action: int32[B]``), then auto-reset of finished episodes.

        The returned ``reward``, ``terminated`` and ``truncated`` are those of this transition; where it ended
        the episode, ``obs`` / ``goal`` already belong to the next episode and ``final_obs`` is the image the
        action reached. One renderer call per step (the Warp kernel renders a done env's reset images only).
        """
        n = self.num_envs
        if action.shape != (n,):
            raise ValueError(f"action must be int32[{n}], got shape {action.shape}")
        pos, heading = self.move(state.pos, state.heading, action)
        close = jnp.sqrt(jnp.sum((pos - state.goal_pos) ** 2, axis=1)) < self.config.goal_radius
        aligned = angle_diff(heading, state.goal_heading) < self.config.goal_heading_tol
        terminated = close & aligned & self.config.terminate_at_goal
        t = state.t + 1
        truncated = (t >= self.config.episode_length) & ~terminated
        done = terminated | truncated

        split = jax.vmap(jax.random.split)(state.key)  # key[B, 2]: every env's key moves on each step
        keys = split[:, 0]
        start, goal = draw_where_done(self._draw_poses, split[:, 1], done, 3)  # the next episodes' poses, where done
        pose = jnp.concatenate([pos, heading[:, None]], axis=1)  # f32[B, 3]
        # The images come selected already (the next episode's where done): only the poses are selected here.
        obs, final_obs, goal_obs = self._render_step(self.scene, pose, start, goal, done, state.goal)
        new_pos, new_heading, goal_pos, goal_heading, new_t = where_done(
            done,
            (start[:, :2], start[:, 2], goal[:, :2], goal[:, 2], jnp.zeros_like(t)),
            (pos, heading, state.goal_pos, state.goal_heading, t),
        )
        return MazeState(
            obs=obs,
            goal=goal_obs,
            goal_pos=goal_pos,
            goal_heading=goal_heading,
            pos=new_pos,
            heading=new_heading,
            reward=terminated.astype(jnp.float32),
            terminated=terminated,
            truncated=truncated,
            t=new_t,
            key=keys,
            final_obs=final_obs,
            final_pos=pos,
            final_heading=heading,
        )

    def sample_states(self, key: jax.Array, n: int) -> MazeState:
        """``n`` states with poses uniform over the free region and headings, independent of any policy."""
        n = check_positive_int("n", n)
        return self._new_episodes(jax.random.split(key, n))
