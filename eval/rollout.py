"""Batched rollouts of a policy in any env, as one jitted scan."""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np


def make_rollout(env, policy: Callable, num_steps: int):
    """A jitted ``(state, key) -> (state, trace)`` running ``policy(state, key) -> action`` for ``num_steps``.

    ``trace`` holds, per step, the position before the step ``pos`` (``f32[T, B, 2]``), ``final_pos``,
    ``reward`` and ``done`` (terminated or truncated).
    """

    def run(state, key):
        def body(state, key):
            action = policy(state, key)
            nxt = env.step(state, action)
            out = {
                "pos": state.pos,
                "final_pos": nxt.final_pos,
                "reward": nxt.reward,
                "done": nxt.terminated | nxt.truncated,
                "terminated": nxt.terminated,
            }
            return nxt, out

        return jax.lax.scan(body, state, jax.random.split(key, num_steps))

    return jax.jit(run)


def episode_stats(trace: dict) -> dict:
    """Success rate and mean length of the episodes that finished in a trace from :func:`make_rollout`."""
    done = np.asarray(trace["done"])  # bool[T, B]
    terminated = np.asarray(trace["terminated"])
    lengths = []
    for b in range(done.shape[1]):
        ends = np.flatnonzero(done[:, b])
        lengths.extend(np.diff(np.concatenate([[-1], ends])).tolist())
    finished = int(done.sum())
    return {
        "episodes": finished,
        "success_rate": float(terminated.sum() / max(finished, 1)),
        "mean_length": float(np.mean(lengths)) if lengths else float("nan"),
    }


def random_policy(env):
    """Uniform random actions."""
    return lambda state, key: env.spec.actions.sample(key, state.pos.shape[0])


def scripted_policy(env):
    """The env's shortest-path agent (GridWorld)."""
    act = env.shortest_path_policy()
    return lambda state, key: act(state)
