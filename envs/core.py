"""The environment contract shared by every env of the project.

Every env is natively batched: it is built once with ``num_envs`` and static sizes, and its ``reset(key)`` and
``step(state, action)`` are pure, ``jax.jit``-able functions over a ``flax.struct.dataclass`` state whose array
leaves all have a leading batch axis ``B``. See ``DESIGN.md`` ("Environment contract").
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Mapping, Sequence
from typing import Literal, Protocol

import jax
import jax.numpy as jnp

RewardFn = Callable[..., jax.Array]
"""A novel reward: ``state -> f32[B]`` with values in {0, 1}."""

RewardCategory = Literal["spatial", "observational", "gripper", "object"]


@dataclasses.dataclass(frozen=True)
class DiscreteActions:
    """``n`` discrete actions, given to ``step`` as ``int32[B]``."""

    n: int

    def sample(self, key: jax.Array, num_envs: int) -> jax.Array:
        """Uniform random actions, ``int32[B]``."""
        return jax.random.randint(key, (num_envs,), 0, self.n, dtype=jnp.int32)


@dataclasses.dataclass(frozen=True)
class BoxActions:
    """Continuous actions in ``[low, high]^dim``, given to ``step`` as ``f32[B, dim]``."""

    dim: int
    low: float = -1.0
    high: float = 1.0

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


class Env(Protocol):
    """The protocol all envs implement (structural; the envs do not inherit from it)."""

    spec: EnvSpec
    rewards: Mapping[str, NovelReward]

    def reset(self, key: jax.Array): ...

    def step(self, state, action: jax.Array): ...

    def sample_states(self, key: jax.Array, n: int): ...


def check_choice(what: str, value, choices: Sequence) -> None:
    """Raise a ``ValueError`` naming the valid choices when ``value`` is not one of them."""
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; valid choices: {', '.join(map(repr, choices))}")


def check_positive_int(what: str, value) -> None:
    """Raise a ``ValueError`` unless ``value`` is a positive int (not a bool)."""
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{what} must be a positive int, got {value!r}")


def check_positive(what: str, value) -> None:
    """Raise a ``ValueError`` unless ``value`` is a positive number."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool) or not value > 0:
        raise ValueError(f"{what} must be a positive number, got {value!r}")


def where_done(done: jax.Array, new, old):
    """Per-env select over two pytrees of batched arrays: ``new`` where ``done[b]``, else ``old``."""

    def select(a, b):
        mask = done.reshape(done.shape + (1,) * (a.ndim - 1))
        return jnp.where(mask, a, b)

    return jax.tree.map(select, new, old)
