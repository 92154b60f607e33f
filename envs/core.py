"""The environment contract shared by every env of the project.

Every env is natively batched: it is built once with ``num_envs`` and static sizes, and its ``reset(key)`` and
``step(state, action)`` are pure, ``jax.jit``-able functions over a ``flax.struct.dataclass`` state whose array
leaves all have a leading batch axis ``B``. ``docs/architecture.md`` ("The env contract") describes it whole.

:class:`Env` is the base class of the three envs: the required part (``spec``, ``rewards``, ``reset``, ``step``,
``sample_states``) and the optional capabilities a learner or an evaluation may use, each with a default, so that
no caller needs ``hasattr``:

=========================  ====================================================================================
``observation_ids``        simulator-state identity of each observation (the GridWorld cell, the maze's pose
                           bin); learners may use it only in a run named as an ablation (``labels="state"``)
``diverse_trajectories``   diverse data: random-action trajectories from uniformly drawn states (paper 3.2)
``probe_world``            one probe observation per state id, with its room: goal-space diagnostics
``top_down``               a top-down grid of bins for heatmaps, and which position a reward is drawn over
``for_devices``            the same env for a share of the batch, without sharding of its own (``shard_map``)
=========================  ====================================================================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import ClassVar, Literal

import jax
import jax.numpy as jnp
import numpy as np

RewardFn = Callable[..., jax.Array]
"""A novel reward: ``state -> f32[B]`` with values in {0, 1}."""

RewardCategory = Literal["spatial", "observational", "gripper", "object"]


@dataclasses.dataclass(frozen=True)
class DiscreteActions:
    """``n`` discrete actions, given to ``step`` as ``int32[B]``. A jitted step cannot raise: the envs clip an
    action outside ``[0, n)`` to the nearest valid one; the Gymnasium adapter refuses it."""

    n: int
    discrete: ClassVar[bool] = True
    """What kind of spec this is, for a learner to ask instead of its class (``BoxActions``: ``False``)."""
    shape: ClassVar[tuple[int, ...]] = ()
    """One env's action: a scalar."""
    dtype: ClassVar = jnp.int32

    def sample(self, key: jax.Array, num_envs: int) -> jax.Array:
        """Uniform random actions, ``int32[B]``."""
        return jax.random.randint(key, (num_envs,), 0, self.n, dtype=jnp.int32)


@dataclasses.dataclass(frozen=True)
class BoxActions:
    """Continuous actions in ``[low, high]^dim``, given to ``step`` as ``f32[B, dim]``. A jitted step cannot raise:
    the envs take NaN as 0 and clip the rest to the box; the Gymnasium adapter refuses both."""

    dim: int
    low: float = -1.0
    high: float = 1.0
    discrete: ClassVar[bool] = False
    dtype: ClassVar = jnp.float32

    @property
    def shape(self) -> tuple[int, ...]:
        """One env's action: ``(dim,)``."""
        return (self.dim,)

    def sample(self, key: jax.Array, num_envs: int) -> jax.Array:
        """Uniform random actions, ``f32[B, dim]``."""
        return jax.random.uniform(key, (num_envs, self.dim), minval=self.low, maxval=self.high)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """What a learner needs to know about an env before it sees a state."""

    name: str
    num_envs: int
    obs_shape: tuple[int, ...]
    obs_dtype: str
    actions: DiscreteActions | BoxActions
    episode_length: int


@dataclasses.dataclass(frozen=True)
class NovelReward:
    """One entry of an env's library of novel rewards (paper Table 1)."""

    name: str
    category: RewardCategory
    fn: RewardFn
    description: str = ""

    def __call__(self, state) -> jax.Array:
        return self.fn(state)


@dataclasses.dataclass(frozen=True)
class ProbeWorld:
    """One probe observation per state id of an env: what it is, where it is, which room it is in (goal-space
    diagnostics; evaluation only, never a learner's input)."""

    obs: np.ndarray  # [C, *obs_shape] (the env's dtype: f32 LiDAR, u8 images)
    pos: np.ndarray  # f32[C, 2]
    state_id: np.ndarray  # int32[C]: the env's observation id, distinct
    room: np.ndarray  # int32[C]: room index, -1 outside rooms


@dataclasses.dataclass(frozen=True, eq=False)
class TopDown:
    """A regular grid of bins over the plane seen from above, for heatmaps.

    Bin ``(row, col)`` covers ``x in [x0 + col * dx, ...)``, ``y in [y0 + row * dy, ...)`` with ``dx = (x1 - x0) /
    cols``; ``blocked`` bins (walls) are drawn grey. ``y_down``: rows grow with ``y`` downwards on the page (grid
    maps), else upwards (FetchPush's table).
    """

    shape: tuple[int, int]
    extent: tuple[float, float, float, float]  # (x0, x1, y0, y1)
    blocked: np.ndarray  # bool[rows, cols]
    y_down: bool = True

    def bins(self, xy: np.ndarray) -> np.ndarray:
        """``int64[N]`` flat bin index ``row * cols + col`` of points ``xy: f32[N, 2]`` (clipped to the grid)."""
        rows, cols = self.shape
        x0, x1, y0, y1 = self.extent
        xy = np.asarray(xy, np.float64)
        col = np.clip(np.floor((xy[:, 0] - x0) / (x1 - x0) * cols), 0, cols - 1).astype(np.int64)
        row = np.clip(np.floor((xy[:, 1] - y0) / (y1 - y0) * rows), 0, rows - 1).astype(np.int64)
        return row * cols + col

    def mean(self, xy: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``f32[rows, cols]``: the mean of ``values: f32[N]`` per bin of ``xy`` (NaN where no point fell)."""
        n = math.prod(self.shape)
        bins = self.bins(xy)
        total = np.bincount(bins, weights=np.asarray(values, np.float64), minlength=n)
        count = np.bincount(bins, minlength=n)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (total / count).reshape(self.shape).astype(np.float32)


class Env:
    """Base class of the envs: the contract (see the module docstring) and the optional capabilities' defaults.

    A subclass sets ``name``, ``config``, ``num_envs``, ``spec`` and ``rewards`` in ``__init__(num_envs,
    config)`` and implements ``reset``, ``step`` and ``sample_states``.
    """

    name: ClassVar[str]
    config: object
    num_envs: int
    spec: EnvSpec
    rewards: Mapping[str, NovelReward]

    # ---------------------------------------------------------------------------------------------- required
    def reset(self, key: jax.Array):
        """``num_envs`` new episodes."""
        raise NotImplementedError

    def step(self, state, action: jax.Array):
        """One transition per env, then auto-reset of finished episodes."""
        raise NotImplementedError

    def sample_states(self, key: jax.Array, n: int):
        """``n`` states drawn uniformly over the env's state space, independent of any policy."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------- optional capabilities
    has_observation_ids: ClassVar[bool] = False
    """Whether :meth:`observation_ids` gives ids (else it returns ``None``)."""

    def observation_ids(self, state, final: bool = False) -> jax.Array | None:
        """``int32[B]`` simulator-state identity of each env's observation (``final``: of ``final_obs``), or ``None``
        where the env has none. State, not observation: a learner may see it only in a named ablation."""
        return None

    def diverse_trajectories(self, key: jax.Array, num: int, length: int) -> tuple[jax.Array, jax.Array | None]:
        """Diverse data (paper 3.2): ``num`` trajectories of ``length`` observations under uniformly random actions,
        each from a state of :meth:`sample_states`. Returns ``obs: [num, length, *obs_shape]`` (the env's dtype) and
        their :meth:`observation_ids` ``int32[num, length]`` (``None`` where the env has none).

        Trajectories never cross an episode end: they are collected in a copy of the env without goal termination
        and with episodes of at least ``length`` steps, in batches of at most ``DIVERSE_BATCH`` envs.
        """
        from envs.diverse import collect

        return collect(self, key, num, length)

    def probe_world(self) -> ProbeWorld | None:
        """One probe observation per state id (diagnostics), or ``None``."""
        return None

    def top_down(self) -> TopDown | None:
        """The grid heatmaps are drawn on, or ``None``."""
        return None

    def reward_xy(self, state, reward: NovelReward) -> jax.Array:
        """``f32[B, 2]``: where on :meth:`top_down` a state counts for ``reward`` (the agent's position)."""
        return state.pos[:, :2]

    def replace_config(self, num_envs: int | None = None, **fields) -> Env:
        """The same kind of env with ``num_envs`` and some config fields replaced."""
        config = dataclasses.replace(self.config, **fields)
        return type(self)(self.num_envs if num_envs is None else num_envs, config)

    def for_devices(self, num_devices: int) -> Env:
        """The env for one device's share (``num_envs / num_devices``) of the batch under ``shard_map``, with no
        sharding of its own."""
        if self.num_envs % num_devices:
            raise ValueError(f"num_envs ({self.num_envs}) must be a multiple of the number of devices ({num_devices})")
        return self.replace_config(self.num_envs // num_devices)


def where_done(done: jax.Array, new, old):
    """Per-env select over two pytrees of batched arrays: ``new`` where ``done[b]``, else ``old``."""

    def select(a, b):
        mask = done.reshape(done.shape + (1,) * (a.ndim - 1))
        return jnp.where(mask, a, b)

    return jax.tree.map(select, new, old)


def draw_where_done(draw, keys: jax.Array, done: jax.Array, width: int) -> tuple[jax.Array, jax.Array]:
    """``draw(keys) -> (start, goal)`` (``f32[n, width]`` each) for the envs where ``done: bool[n]``; the other
    rows are never selected (zeros). Nothing is drawn when no env is done; while at most an eighth are, only
    theirs (gathered, drawn, scattered back); else all."""
    n = keys.shape[0]
    capacity = max(1, n // 8)
    zero = jnp.zeros((n, width), jnp.float32)

    def few(keys):
        # Unused slots gather env 0 and write env 0's own draw back to row 0: the same values.
        idx = jnp.nonzero(done, size=capacity, fill_value=0)[0]  # int32[capacity]
        start, goal = draw(keys[idx])  # f32[capacity, width] each
        return zero.at[idx].set(start), zero.at[idx].set(goal)

    count = jnp.sum(done)
    branch = jnp.where(count == 0, 0, jnp.where(count <= capacity, 1, 2))
    return jax.lax.switch(branch, [lambda _: (zero, zero), few, draw], keys)
