"""GridWorld figures: the map with LiDAR rays and agent trajectories, and episode statistics of two agents."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

import envs
from eval.plots import draw_walls, plt, save
from eval.rollout import episode_stats, make_rollout, random_policy, scripted_policy


def env_figures(out: Path, num_envs: int = 256, num_steps: int = 200, seed: int = 0, **env_config) -> dict:
    """Roll out a random and a shortest-path agent; write ``rollouts.png`` and ``rollouts.json`` into ``out``."""
    env = envs.make("gridworld", num_envs=num_envs, **env_config)
    stats, traces = {}, {}
    for name, policy in (("random", random_policy(env)), ("shortest_path", scripted_policy(env))):
        rollout = make_rollout(env, policy, num_steps)
        state = env.reset(jax.random.key(seed))
        _, trace = rollout(state, jax.random.key(seed + 1))
        stats[name] = episode_stats(trace)
        traces[name] = trace

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    first = env.reset(jax.random.key(seed))
    pos0 = np.asarray(first.pos[:1])
    rays = np.asarray(env.observe(first.pos[:1]))[0] * env.config.max_range  # f32[R] distances
    angles = 2 * np.pi * np.arange(env.config.num_rays) / env.config.num_rays
    for ax, (name, trace) in zip(axes, traces.items()):
        draw_walls(ax, env.layout.walls)
        ax.set_title(f"{name}: success {stats[name]['success_rate']:.0%}, mean length {stats[name]['mean_length']:.1f}")
        # The first episode of env 0, up to its end.
        done = np.asarray(trace["done"])[:, 0]
        end = int(np.argmax(done)) if done.any() else len(done) - 1
        path = np.concatenate(
            [np.asarray(trace["pos"])[: end + 1, 0], np.asarray(trace["final_pos"])[end : end + 1, 0]]
        )
        ax.plot(path[:, 0], path[:, 1], "-", color="tab:blue", lw=1.5, alpha=0.8)
        ax.plot(*np.asarray(first.goal_pos[0]), "*", color="gold", ms=16, mec="k")
    ax = axes[0]
    for a, d in zip(angles, rays):
        ax.plot(
            [pos0[0, 0], pos0[0, 0] + d * np.cos(a)],
            [pos0[0, 1], pos0[0, 1] + d * np.sin(a)],
            "-",
            color="tab:red",
            lw=0.6,
            alpha=0.7,
        )
    ax.plot(*pos0[0], "o", color="tab:red", ms=6)
    save(fig, out / "rollouts.png")
    result = {"num_envs": num_envs, "num_steps": num_steps, "env": env_config, "agents": stats}
    (out / "rollouts.json").write_text(json.dumps(result, indent=1))
    return result
