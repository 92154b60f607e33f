"""Goal-space evaluation on GridWorld: energy heatmaps, the traversal figure, reward encoding with ROC-AUC.

Paper section 2 ("Goal Visualization"), 3.2 ("Encoding reward functions", Figures 1 and 6). Uniformly drawn
observations (independent of any policy) are encoded as single-observation goals; a target goal is shown by
``E(g_obs, g_target)`` over the map (cosine similarity for observational goals).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eval.metrics import roc_auc
from eval.plots import draw_cell_values, plt, save
from learn.energy import LatticeGoalSpace, RewardEncodingConfig, encode_reward, score
from learn.energy.diagnostics import single_goals


def cell_map(env, pos: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mean of ``values: f32[N]`` per cell of the positions ``f32[N, 2]``, as ``f32[H, W]`` (NaN where none)."""
    cells = np.asarray(env.cell_index(jnp.asarray(pos)))
    n = env.height * env.width
    total = np.bincount(cells, weights=values, minlength=n)
    count = np.bincount(cells, minlength=n)
    with np.errstate(invalid="ignore"):
        return (total / count).reshape(env.height, env.width)


@functools.cache
def _jitted_encoder(space, config: RewardEncodingConfig):
    return jax.jit(lambda params, goals, rewards, key: encode_reward(space, params, goals, rewards, key, config)[0])


def reward_encoding(env, spaces: dict, key, num_train: int = 20000, num_test: int = 10000,
                    config: RewardEncodingConfig = RewardEncodingConfig(), out: Path | None = None) -> dict:
    """Encode every reward of ``env`` into a goal of each space in ``spaces`` (``name -> (space, params,
    config)``, the config optional), score held-out observations, and return
    ``{reward: {"category": ..., name: auc, ...}}``. With ``out``, a PNG per reward (ground truth and each
    space's heatmap) goes to ``out/reward_<name>.png``."""
    k_train, k_test, k_enc = jax.random.split(key, 3)
    train_states = env.sample_states(k_train, num_train)
    test_states = env.sample_states(k_test, num_test)
    goals = {}
    for name, (space, params, _) in spaces.items():
        goals[name] = (single_goals(space, params, train_states.obs), single_goals(space, params, test_states.obs))
    table = {}
    for r_name, reward in env.rewards.items():
        r_train = reward(train_states)
        r_test = np.asarray(reward(test_states))
        row = {"category": reward.category}
        heat = {}
        for name, (space, params, cfg) in spaces.items():
            g_train, g_test = goals[name]
            target = _jitted_encoder(space, cfg or config)(params, g_train, r_train, jax.random.fold_in(k_enc, 0))
            s = np.asarray(score(space, params, g_test, target))
            row[name] = roc_auc(s, r_test)
            heat[name] = cell_map(env, np.asarray(test_states.pos), s)
        table[r_name] = row
        if out is not None:
            truth = env.reward_masks[r_name][1].astype(np.float32)
            panels = [("ground truth", truth)] + [(f"{n} (AUC {row[n]:.2f})", h) for n, h in heat.items()]
            fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2))
            for ax, (title, values) in zip(axes, panels):
                draw_cell_values(ax, env.layout.walls, values)
                ax.set_title(title, fontsize=9)
            fig.suptitle(f"{r_name} ({reward.category})")
            save(fig, out / f"reward_{r_name}.png")
    return table


def auc_markdown(table: dict, columns: list[str], title: str = "") -> str:
    """The reward-encoding table as markdown, with per-category means."""
    lines = [f"### {title}", ""] if title else []
    lines += ["| reward | category | " + " | ".join(columns) + " |", "|---|---|" + "---|" * len(columns)]
    for name, row in table.items():
        lines.append(f"| {name} | {row['category']} | " + " | ".join(f"{row[c]:.3f}" for c in columns) + " |")
    for cat in sorted({r["category"] for r in table.values()}):
        rows = [r for r in table.values() if r["category"] == cat]
        means = " | ".join(f"**{np.mean([r[c] for r in rows]):.3f}**" for c in columns)
        lines.append(f"| *mean {cat}* | | {means} |")
    return "\n".join(lines) + "\n"


def traversal_levels(env) -> list[tuple[str, np.ndarray]]:
    """The sets of cells of the traversal figure (paper Figure 1): a single cell, a region around it, its room,
    two disjoint rooms, everything. Each is ``bool[H, W]``."""
    layout = env.layout
    masks = env.reward_masks
    room = layout.room_ids
    r, c = layout.room_centre(0)
    single = np.zeros_like(layout.walls)
    single[r, c] = True
    rows, cols = np.mgrid[0 : env.height, 0 : env.width]
    region = (np.abs(rows - r) <= 2) & (np.abs(cols - c) <= 2) & (room == 0)
    levels = [("single position", single), ("region", region), (f"room {layout.room_names[0]}", room == 0)]
    pair = next((n for n in masks if n.startswith("rooms_") and n.split("_")[1] == layout.room_names[0]), None)
    if pair:
        levels.append((pair.replace("_", " "), masks[pair][1]))
    levels.append(("everything", ~layout.walls))
    return levels


def traversal_figure(env, space, params, key, path: Path, num_samples: int = 10000) -> list[dict]:
    """Join step by step from a single-position goal up to the most abstract goal; one heatmap panel per level.

    Each level's goal is the join of the goals of its cells (closed-form for the lattice, gradient ascent with a
    minimality term against the cells outside for the paper's space). Returns per level the mean energy inside
    and outside its cells.
    """
    k_sample, k_join = jax.random.split(key)
    states = env.sample_states(k_sample, num_samples)
    goals = single_goals(space, params, states.obs)
    cells = np.asarray(env.cell_index(states.pos))
    levels = traversal_levels(env)
    fig, axes = plt.subplots(1, len(levels), figsize=(3.2 * len(levels), 3.4))
    summary = []
    for i, (ax, (title, mask)) in enumerate(zip(axes, levels)):
        member = mask.reshape(-1)[cells]
        inside = goals[np.flatnonzero(member)[:512]]
        if isinstance(space, LatticeGoalSpace):
            joined, _ = space.join(params, inside)
        else:
            outside = goals[np.flatnonzero(~member)[:512]] if (~member).any() else None
            joined, e = space.join(params, inside, jax.random.fold_in(k_join, i), others=outside)
            joined = joined[jnp.argmax(e.mean(axis=1))][None]
        e = np.asarray(space.energy(params, goals, joined))
        draw_cell_values(ax, env.layout.walls, cell_map(env, np.asarray(states.pos), e), vmin=0, vmax=1)
        ax.contour(np.arange(env.width) + 0.5, np.arange(env.height) + 0.5, mask.astype(float), levels=[0.5],
                   colors="red", linewidths=1)  # fmt: skip
        ax.set_title(title, fontsize=9)
        summary.append({"level": title, "energy_inside": float(e[member].mean()),
                        "energy_outside": float(e[~member].mean()) if (~member).any() else None})  # fmt: skip
    fig.suptitle("Traversing the hierarchy: E(g_obs, join of the level's cells); red: the level's cells")
    save(fig, path)
    return summary


def write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
