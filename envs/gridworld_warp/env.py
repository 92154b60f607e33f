"""The batched GridWorld: multi-room maps, egocentric LiDAR observations, a goal-reaching task.

=============  ===============================================================================================
observation    ``f32[B, R]``: LiDAR distances divided by ``max_range`` (in [0, 1]); ray ``k`` points at
               ``2*pi*k/R`` counter-clockwise from +x (rays are world-aligned: heading 0)
goal           ``f32[B, R]``: the observation taken at the goal cell
action         ``int32[B]`` in {0: +x (east), 1: -x (west), 2: +y (south, next row), 3: -y (north)}; a move
               into a wall leaves the agent where it is
position       ``f32[B, 2]``: ``(x, y)`` of the agent, always a cell centre
reward         1 on the step that reaches the goal cell (the episode then terminates), else 0
episode        truncated after ``episode_length`` steps; auto-reset draws a new start and goal from the env's
               own key; ``final_obs`` / ``final_pos`` keep the finished episode's last observation
=============  ===============================================================================================
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import ClassVar, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.checks import check_bool, check_choice, check_positive, check_positive_int, set_field
from envs.core import DiscreteActions, Env, EnvSpec, NovelReward, ProbeWorld, TopDown, draw_where_done, where_done
from envs.gridworld_warp import reference
from envs.gridworld_warp.layouts import LAYOUTS, Layout, make_layout
from envs.gridworld_warp.render import lidar as warp_lidar
from envs.gridworld_warp.render import observe_step as warp_observe_step
from envs.gridworld_warp.rewards import make_rewards, reward_masks

LIDAR_IMPLS = {
    "warp": (warp_lidar, warp_observe_step),
    "reference": (reference.lidar, reference.observe_step),
}
MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], np.int32)  # (dcol, drow) per action


@dataclasses.dataclass(frozen=True)
class GridWorldConfig:
    """Static configuration of a GridWorld. ``layout`` is a layout name or a text layout (``layouts.py``)."""

    name: ClassVar[str] = "gridworld"
    continuous_actions: ClassVar[bool] = False
    image_observations: ClassVar[bool] = False

    layout: str = "four_rooms"
    room_shapes: tuple[tuple[str, str], ...] = ()
    """``(letter, shape)`` pairs for a text layout's rooms; named layouts come with their own."""
    num_rays: int = 32
    max_range: float = 20.0
    """In cells. 20 is long range (an observation nearly identifies the cell); about 3 is short range."""
    episode_length: int = 50
    lidar_impl: Literal["warp", "reference"] = "warp"
    terminate_at_goal: bool = True
    """False: episodes only end by truncation (fixed-length episodes, as for novel rewards); reward stays 0."""

    def __post_init__(self):
        if not isinstance(self.layout, str) or "\n" not in self.layout:
            check_choice("layout", self.layout, tuple(LAYOUTS))
        for name in ("num_rays", "episode_length"):
            set_field(self, name, check_positive_int(name, getattr(self, name)))
        set_field(self, "max_range", check_positive("max_range", self.max_range))
        check_choice("lidar_impl", self.lidar_impl, tuple(LIDAR_IMPLS))
        set_field(self, "terminate_at_goal", check_bool("terminate_at_goal", self.terminate_at_goal))


@struct.dataclass
class GridWorldState:
    """Batched GridWorld state; every leaf has a leading batch axis ``B``."""

    obs: jax.Array  # f32[B, R]
    goal: jax.Array  # f32[B, R]
    goal_pos: jax.Array  # f32[B, 2]
    pos: jax.Array  # f32[B, 2]
    reward: jax.Array  # f32[B]
    terminated: jax.Array  # bool[B]
    truncated: jax.Array  # bool[B]
    t: jax.Array  # int32[B]: steps taken in the current episode
    key: jax.Array  # key[B]: each env's own random stream
    final_obs: jax.Array  # f32[B, R]: the observation this step reached, before any auto-reset
    final_pos: jax.Array  # f32[B, 2]


def bfs_distances(layout: Layout) -> np.ndarray:
    """``int32[H*W, H*W]`` shortest-path lengths in moves between cells; -1 where unreachable or a wall."""
    height, width = layout.shape
    n = height * width
    dist = np.full((n, n), -1, np.int32)
    for start in map(tuple, layout.free_cells):
        src = start[0] * width + start[1]
        dist[src, src] = 0
        queue = deque([start])
        while queue:
            r, c = queue.popleft()
            d = dist[src, r * width + c]
            for dc, dr in MOVES:
                rr, cc = r + dr, c + dc
                if not layout.walls[rr, cc] and dist[src, rr * width + cc] < 0:
                    dist[src, rr * width + cc] = d + 1
                    queue.append((rr, cc))
    return dist


class GridWorld(Env):
    """A batch of ``num_envs`` GridWorlds sharing one map. See the module docstring for the interface."""

    name = "gridworld"
    has_observation_ids = True

    def __init__(self, num_envs: int, config: GridWorldConfig = GridWorldConfig()):
        check_positive_int("num_envs", num_envs)
        self.config = config
        self.num_envs = num_envs
        self.layout = make_layout(config.layout, dict(config.room_shapes) or None)
        self.height, self.width = self.layout.shape
        self.spec = EnvSpec(
            name="gridworld",
            num_envs=num_envs,
            obs_shape=(config.num_rays,),
            obs_dtype="float32",
            actions=DiscreteActions(len(MOVES)),
            episode_length=config.episode_length,
        )
        free = self.layout.free_cells  # int32[F, 2] (row, col)
        if len(free) < 2:
            raise ValueError("the layout needs at least two free cells (a start and a goal)")
        self._free_cells = jnp.asarray(free)
        self._walls = jnp.asarray(self.layout.walls)
        self._lidar, self._observe_step = LIDAR_IMPLS[config.lidar_impl]
        self.reward_masks = reward_masks(self.layout)  # name -> (category, bool[H, W], description)
        self.rewards: dict[str, NovelReward] = make_rewards(self.reward_masks, self.cell_index)

    # ----------------------------------------------------------------------------------------------- geometry
    def cell_index(self, pos: jax.Array) -> jax.Array:
        """``int32[...]`` flat index ``row * W + col`` of the cell holding each ``(x, y)`` in ``pos: f32[..., 2]``."""
        col = jnp.clip(jnp.floor(pos[..., 0]).astype(jnp.int32), 0, self.width - 1)
        row = jnp.clip(jnp.floor(pos[..., 1]).astype(jnp.int32), 0, self.height - 1)
        return row * self.width + col

    def observation_ids(self, state: GridWorldState, final: bool = False) -> jax.Array:
        """``int32[B]`` identity of what each env observes (its cell): equal ids, equal observations, so subset
        labels between sequences are exact. ``final``: of the observation the last step reached (``final_obs``)."""
        return self.cell_index(state.final_pos if final else state.pos)

    def observe(self, pos: jax.Array) -> jax.Array:
        """Observations ``f32[N, R]`` at positions ``f32[N, 2]`` (one LiDAR launch)."""
        heading = jnp.zeros(pos.shape[:1], jnp.float32)
        dist = self._lidar(self._walls, pos, heading, self.config.num_rays, self.config.max_range)
        return dist / jnp.float32(self.config.max_range)

    def _random_cells(self, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
        """Two distinct free cells per row, as cell-centre positions ``f32[n, 2]`` each."""
        num_free = self._free_cells.shape[0]
        k_start, k_goal = jax.random.split(key)
        start = jax.random.randint(k_start, (n,), 0, num_free)
        # A goal different from the start: shift by 1..F-1 cells in the free-cell list.
        goal = (start + jax.random.randint(k_goal, (n,), 1, num_free)) % num_free
        to_pos = lambda i: self._free_cells[i][:, ::-1].astype(jnp.float32) + 0.5  # (row, col) -> (x, y)
        return to_pos(start), to_pos(goal)

    def _draw(self, keys: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """From per-env keys ``key[n]``: the keys to carry on, and a new start and goal ``f32[n, 2]`` each."""
        split = jax.vmap(jax.random.split)(keys)  # key[n, 2]
        start, goal = self._draw_cells(split[:, 1])
        return split[:, 0], start, goal

    def _draw_cells(self, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        """A start and a goal ``f32[n, 2]`` each from the draw keys ``key[n]`` (the second half of a split)."""
        start, goal = jax.vmap(lambda k: self._random_cells(k, 1))(keys)  # f32[n, 1, 2] each
        return start[:, 0], goal[:, 0]

    def _episodes(self, keys, start, goal, obs, goal_obs) -> GridWorldState:
        """The first state of new episodes."""
        n = start.shape[0]
        return GridWorldState(
            obs=obs,
            goal=goal_obs,
            goal_pos=goal,
            pos=start,
            reward=jnp.zeros(n, jnp.float32),
            terminated=jnp.zeros(n, bool),
            truncated=jnp.zeros(n, bool),
            t=jnp.zeros(n, jnp.int32),
            key=keys,
            final_obs=obs,
            final_pos=start,
        )

    def _new_episodes(self, keys: jax.Array) -> GridWorldState:
        keys, start, goal = self._draw(keys)
        n = start.shape[0]
        obs = self.observe(jnp.concatenate([start, goal]))  # one launch for both
        return self._episodes(keys, start, goal, obs[:n], obs[n:])

    # ------------------------------------------------------------------------------------------------- API
    def reset(self, key: jax.Array) -> GridWorldState:
        """``num_envs`` new episodes: start and goal cells drawn uniformly (and distinct) over free cells."""
        return self._new_episodes(jax.random.split(key, self.num_envs))

    def step(self, state: GridWorldState, action: jax.Array) -> GridWorldState:
        """One move per env (``action: int32[B]``), then auto-reset of finished episodes.

        The returned ``reward``, ``terminated`` and ``truncated`` are those of this transition; where it
        ended the episode, ``obs`` is already the next episode's first observation and ``final_obs`` the
        observation the move reached.
        """
        n = self.num_envs
        if action.shape != (n,):
            raise ValueError(f"action must be int32[{n}], got shape {action.shape}")
        pos = self.move(state.pos, action)  # f32[B, 2]
        terminated = self.cell_index(pos) == self.cell_index(state.goal_pos)
        if not self.config.terminate_at_goal:
            terminated = jnp.zeros_like(terminated)
        t = state.t + 1
        truncated = (t >= self.config.episode_length) & ~terminated
        done = terminated | truncated

        split = jax.vmap(jax.random.split)(state.key)  # key[B, 2]: every env's key moves on each step
        keys = split[:, 0]
        start, goal = draw_where_done(self._draw_cells, split[:, 1], done, 2)  # the next episodes' cells, where done
        # One call: the observations come selected already (the next episode's where done).
        obs, final_obs, goal_obs = self._observe_step(
            self._walls, pos, start, goal, done, state.goal, self.config.num_rays, self.config.max_range
        )
        new_pos, goal_pos, new_t = where_done(done, (start, goal, jnp.zeros_like(t)), (pos, state.goal_pos, t))
        return GridWorldState(
            obs=obs,
            goal=goal_obs,
            goal_pos=goal_pos,
            pos=new_pos,
            reward=terminated.astype(jnp.float32),
            terminated=terminated,
            truncated=truncated,
            t=new_t,
            key=keys,
            final_obs=final_obs,
            final_pos=pos,
        )

    def move(self, pos: jax.Array, action: jax.Array) -> jax.Array:
        """Positions ``f32[..., 2]`` after ``action: int32[...]``; a move into a wall stays put."""
        delta = jnp.asarray(MOVES)[jnp.clip(action, 0, len(MOVES) - 1)].astype(jnp.float32)  # f32[..., 2]
        target = pos + delta
        blocked = self._walls.reshape(-1)[self.cell_index(target)]
        return jnp.where(blocked[..., None], pos, target)

    def diverse_trajectories(self, key: jax.Array, num: int, length: int) -> tuple[jax.Array, jax.Array]:
        """Diverse data: ``num`` uniform random starts strung into random walks of ``length`` observations.

        Returns ``obs: f32[num, length, R]`` and ``ids: int32[num, length]``, the cell of each observation (its
        state id). No goals, no resets: the walk's positions are observed in one LiDAR launch.
        """
        k_start, k_walk = jax.random.split(key)
        start = self._random_cells(k_start, num)[0]  # f32[num, 2]
        actions = jax.random.randint(k_walk, (length - 1, num), 0, len(MOVES))

        def body(pos, action):
            nxt = self.move(pos, action)
            return nxt, nxt

        _, rest = jax.lax.scan(body, start, actions)  # f32[length-1, num, 2]
        pos = jnp.concatenate([start[None], rest]).swapaxes(0, 1)  # f32[num, length, 2]
        obs = self.observe(pos.reshape(-1, 2)).reshape(num, length, -1)
        return obs, self.cell_index(pos)

    def sample_states(self, key: jax.Array, n: int) -> GridWorldState:
        """``n`` states with the agent on free cells drawn uniformly, independent of any policy."""
        n = check_positive_int("n", n)
        return self._new_episodes(jax.random.split(key, n))

    # ---------------------------------------------------------------------------------------------- helpers
    @property
    def free_positions(self) -> np.ndarray:
        """``f32[F, 2]`` the centre ``(x, y)`` of every free cell, row-major."""
        return self.layout.free_cells[:, ::-1].astype(np.float32) + 0.5

    def probe_world(self) -> ProbeWorld:
        """Every free cell, observed from its centre, with its cell index and room."""
        pos = self.free_positions
        cell = np.asarray(self.cell_index(jnp.asarray(pos)))
        return ProbeWorld(obs=np.asarray(self.observe(jnp.asarray(pos))), pos=pos, state_id=cell,
                          room=self.layout.room_ids.reshape(-1)[cell])  # fmt: skip

    def top_down(self) -> TopDown:
        """One bin per cell; walls blocked."""
        return TopDown(shape=(self.height, self.width), extent=(0.0, float(self.width), 0.0, float(self.height)),
                       blocked=self.layout.walls.copy())  # fmt: skip

    def shortest_path_policy(self):
        """A scripted agent ``state -> int32[B]`` that takes a shortest path to the goal cell."""
        dist = jnp.asarray(bfs_distances(self.layout))  # int32[HW, HW]
        moves = jnp.asarray(MOVES).astype(jnp.float32)

        def act(state: GridWorldState) -> jax.Array:
            goal = self.cell_index(state.goal_pos)  # int32[B]
            nxt = self.cell_index(state.pos[:, None, :] + moves[None])  # int32[B, 4]
            d = dist[nxt, goal[:, None]]  # int32[B, 4]; -1 for walls
            d = jnp.where(d < 0, jnp.iinfo(jnp.int32).max, d)
            return jnp.argmin(d, axis=1).astype(jnp.int32)

        return act
