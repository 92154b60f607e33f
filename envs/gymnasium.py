"""Gymnasium adapters: the project's batched, jitted envs as ``gymnasium.vector.VectorEnv`` (and a single-env view).

``envs.gymnasium.make(name, num_envs, **config)`` wraps ``envs.make(name, num_envs, **config)``; importing this
module registers the ids below, so ``gymnasium.make_vec("c2a/GridWorld-v0", num_envs=8)`` builds the same
adapter (``gymnasium.make("c2a/GridWorld-v0")`` a single env of it). Keyword arguments are fields of the env's
config dataclass (``layout=``, ``max_range=``, ``obs_type=``...); ``max_episode_steps`` sets ``episode_length``.

=================  ===========================================================================================
id                 ``c2a/GridWorld-v0`` (``gridworld``), ``c2a/Maze-v0`` (``maze``), ``c2a/FetchPush-v0``
                   (``fetchpush``, images by default; ``obs_type="state"`` for the 25-dim state)
observation        ``Dict`` as in Gymnasium-Robotics' goal envs, batched with a leading ``num_envs`` axis:
                   ``observation`` (what the agent sees, the env's ``obs``), ``desired_goal`` (the
                   observational goal of the goal-reaching task, the env's ``goal``: same shape as the
                   observation) and ``achieved_goal`` (a copy of ``observation``: goals are observations).
                   GridWorld ``f32[R]`` in [0, 1]; Maze and image FetchPush ``u8[S, S, 3]``; state FetchPush
                   ``f32[25]`` (unbounded). There is no ``compute_reward``: success is decided by the env's
                   hidden state (cell, pose, block position), not by comparing two observations.
action             ``Discrete(n)`` (``MultiDiscrete`` batched) for GridWorld and Maze, ``Box(-1, 1, (4,))``
                   for FetchPush; numpy in (any integer / float dtype, cast to ``int32`` / ``float32``)
reward             the env's: 1 on success (GridWorld, Maze: reaching the goal; FetchPush: block within the
                   threshold of the target), else 0; ``float64`` as Gymnasium's vector envs
terminated         the env's ``terminated`` (goal reached; never for FetchPush)
truncated          the env's ``truncated``: exactly at ``episode_length`` steps unless terminated on that step
autoreset          ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``): where an episode ended, the
                   returned observation is already the next episode's first one and ``info["final_obs"]`` (an
                   object array over envs, ``None`` elsewhere; mask ``info["_final_obs"]``) holds the
                   finished episode's last observation, a single-env ``Dict`` observation (its
                   ``desired_goal`` is the finished episode's goal). Other infos are empty
seeding            ``reset(seed=s)`` seeds ``np_random`` and draws the JAX key from it: deterministic given
                   ``s``; ``reset()`` draws a fresh key from the same generator
render             ``render_mode="rgb_array"`` where observations are images (Maze, image FetchPush): the
                   current observation of each env. GridWorld has no image: no render mode
=================  ===========================================================================================

``step`` is ``jax.jit(env.step)``, compiled once per adapter (actions are cast to one dtype and shape).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import envs
from envs.core import BoxActions, DiscreteActions

ENV_IDS: dict[str, str] = {
    "c2a/GridWorld-v0": "gridworld",
    "c2a/Maze-v0": "maze",
    "c2a/FetchPush-v0": "fetchpush",
}
"""Gymnasium id -> name in ``envs.CONFIGS``."""

OBS_BOUNDS: dict[str, tuple[float, float]] = {"gridworld": (0.0, 1.0)}
"""Known bounds of float observations (LiDAR distances over ``max_range``); other float ones are unbounded."""

KEYS = ("observation", "achieved_goal", "desired_goal")


def observation_box(name: str, obs_shape: tuple[int, ...], obs_dtype: str) -> spaces.Box:
    """The ``Box`` of one env's observation (and goal): ``[0, 255]`` for ``uint8`` images, else per env."""
    dtype = np.dtype(obs_dtype)
    if dtype == np.uint8:
        return spaces.Box(0, 255, obs_shape, np.uint8)
    low, high = OBS_BOUNDS.get(name, (-np.inf, np.inf))
    return spaces.Box(low, high, obs_shape, dtype)


def action_space(actions: DiscreteActions | BoxActions) -> spaces.Space:
    """The single-env Gymnasium action space of the env's action spec."""
    if actions.discrete:
        return spaces.Discrete(actions.n)
    return spaces.Box(actions.low, actions.high, (actions.dim,), np.float32)


class VectorGoalEnv(gymnasium.vector.VectorEnv):
    """A ``gymnasium.vector.VectorEnv`` over one batched env of ``envs.make`` (see the module docstring).

    ``self.env`` is the wrapped env, ``self.state`` its current (JAX) state; ``self.spec`` is Gymnasium's.
    """

    # What any instance may offer, read by ``gymnasium.make`` before it builds one (an instance narrows it to its
    # env's: GridWorld has no render mode).
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, name: str, num_envs: int = 1, render_mode: str | None = None,
                 max_episode_steps: int | None = None, **config):
        if max_episode_steps is not None:
            config["episode_length"] = max_episode_steps
        self.name = name
        self.env = envs.make(name, num_envs, **config)
        spec = self.env.spec
        self.num_envs = num_envs
        box = observation_box(name, spec.obs_shape, spec.obs_dtype)
        self.single_observation_space = spaces.Dict({key: box for key in KEYS})
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.single_action_space = action_space(spec.actions)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._images = box.dtype == np.uint8 and len(spec.obs_shape) == 3
        self.metadata = {"autoreset_mode": AutoresetMode.SAME_STEP,
                         "render_modes": ["rgb_array"] if self._images else [], "render_fps": 10}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported by {name!r}; supported: "
                             f"{self.metadata['render_modes'] or 'none (its observations are not images)'}")
        self.render_mode = render_mode
        key_data = jax.random.key_data(jax.random.key(0))
        self._key_shape, self._key_dtype = key_data.shape, key_data.dtype
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self.state = None
        self._obs: np.ndarray | None = None  # like obs[B, ...]: the current observations
        self._goal: np.ndarray | None = None  # like obs[B, ...]: the current episodes' goals

    # ------------------------------------------------------------------------------------------- helpers
    def _observation(self, obs: np.ndarray, goal: np.ndarray) -> dict[str, np.ndarray]:
        """The batched ``Dict`` observation (fresh arrays: users may keep and modify them)."""
        return {"observation": obs.copy(), "achieved_goal": obs.copy(), "desired_goal": goal.copy()}

    def _actions(self, actions) -> jax.Array:
        """Numpy actions of ``action_space`` as the env's ``int32[B]`` / ``f32[B, dim]``."""
        a = np.asarray(actions)
        actions_spec = self.env.spec.actions
        if actions_spec.discrete:
            if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"actions must be integers of shape ({self.num_envs},), got {a.dtype}{a.shape}")
            if np.any((a < 0) | (a >= actions_spec.n)):
                raise ValueError(f"actions must be in [0, {actions_spec.n}), got {a}")
            return jnp.asarray(a, jnp.int32)
        if a.shape != (self.num_envs, actions_spec.dim):
            raise ValueError(f"actions must have shape ({self.num_envs}, {actions_spec.dim}), got {a.shape}")
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise ValueError(f"actions must be real numbers, got {a.dtype}")
        if not np.isfinite(a).all() or np.any((a < actions_spec.low) | (a > actions_spec.high)):
            raise ValueError(f"actions must be finite and in [{actions_spec.low}, {actions_spec.high}], got {a}")
        return jnp.asarray(a, jnp.float32)

    # ----------------------------------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """New episodes in every env: ``(observation, {})``. ``seed`` makes them (and what follows)
        deterministic; no ``options`` are supported (a non-empty dict raises ``ValueError``)."""
        if options:
            raise ValueError(f"unsupported reset options {sorted(options)}: this adapter takes none")
        super().reset(seed=seed)
        words = self.np_random.integers(0, 2**32, self._key_shape, dtype=np.uint64).astype(self._key_dtype)
        self.state = self._reset(jax.random.wrap_key_data(words))
        self._obs, self._goal = (np.asarray(x) for x in jax.device_get((self.state.obs, self.state.goal)))
        return self._observation(self._obs, self._goal), {}

    def step(self, actions):
        """One step of every env: ``(observation, reward f64[B], terminated bool[B], truncated bool[B], info)``,
        auto-resetting finished episodes in the same step (their last observation in ``info["final_obs"]``)."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        self.state = self._step(self.state, self._actions(actions))
        s = self.state
        obs, goal, reward, terminated, truncated, final_obs = (
            np.asarray(x) for x in jax.device_get((s.obs, s.goal, s.reward, s.terminated, s.truncated, s.final_obs))
        )
        done = terminated | truncated  # bool[B]
        info: dict[str, Any] = {}
        if done.any():
            final = np.full(self.num_envs, None, dtype=object)
            for j in np.flatnonzero(done):
                last = final_obs[j]
                final[j] = {"observation": last.copy(), "achieved_goal": last.copy(),
                            "desired_goal": self._goal[j].copy()}
            info = {"final_obs": final, "_final_obs": done.copy()}
        self._obs, self._goal = obs, goal
        return (self._observation(obs, goal), reward.astype(np.float64), terminated.astype(bool),
                truncated.astype(bool), info)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """``render_mode="rgb_array"``: each env's current image observation ``u8[S, S, 3]``; else ``None``."""
        if self.render_mode is None or self._obs is None:
            return None
        return tuple(image.copy() for image in self._obs)

    def close_extras(self, **kwargs) -> None:
        """Drop the env state."""
        self.state = self._obs = self._goal = None


class GoalEnv(gymnasium.Env):
    """A single-env ``gymnasium.Env`` view of :class:`VectorGoalEnv` with ``num_envs=1``.

    When an episode ends, ``step`` returns its last observation (no auto-reset is visible): call ``reset``
    before the next ``step``. Spaces, seeding and rendering are those of the vector adapter, unbatched.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # as VectorGoalEnv's: narrowed per instance

    def __init__(self, name: str, render_mode: str | None = None, max_episode_steps: int | None = None, **config):
        self.vector = VectorGoalEnv(name, 1, render_mode, max_episode_steps, **config)
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self.metadata = {k: v for k, v in self.vector.metadata.items() if k != "autoreset_mode"}
        self.render_mode = render_mode
        self._ended = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A new episode: ``(observation, {})``, deterministic given ``seed``."""
        super().reset(seed=seed)
        obs, _ = self.vector.reset(seed=int(self.np_random.integers(2**63)), options=options)
        self._ended = False
        return {k: v[0] for k, v in obs.items()}, {}

    def step(self, action):
        """One step: ``(observation, reward, terminated, truncated, {})``."""
        if self._ended:
            raise RuntimeError("the episode has ended: call reset() before step()")
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action)[None])
        self._ended = bool(terminated[0] or truncated[0])
        obs = info["final_obs"][0] if self._ended else {k: v[0] for k, v in obs.items()}
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), {}

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: the current image observation ``u8[S, S, 3]``; else ``None``."""
        frames = self.vector.render()
        return None if frames is None else frames[0]

    def close(self) -> None:
        """Close the underlying vector adapter."""
        self.vector.close()


def make(name: str, num_envs: int = 1, render_mode: str | None = None, **config) -> VectorGoalEnv:
    """The Gymnasium vector adapter of ``envs.make(name, num_envs, **config)`` (see the module docstring)."""
    return VectorGoalEnv(name, num_envs, render_mode, **config)


def register() -> None:
    """Register the ids of ``ENV_IDS`` with Gymnasium (done on import; a second call does nothing)."""
    for env_id, name in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:GoalEnv",
                               vector_entry_point=f"{__name__}:VectorGoalEnv", kwargs={"name": name})


register()

__all__ = ["ENV_IDS", "GoalEnv", "VectorGoalEnv", "make", "register"]
