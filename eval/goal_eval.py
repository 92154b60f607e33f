"""Goal-space evaluation: reward encoding with ROC-AUC and heatmaps (any env), the traversal figure (GridWorld).

Paper section 2 ("Goal Visualization"), 3.2 ("Encoding reward functions", Figures 1, 6, 8 and 9). Uniformly drawn
observations (independent of any policy) are encoded as single-observation goals; a target goal is shown by the
space's ``score`` of each observation's goal (``E(g_obs, g_target)``; cosine similarity for observational goals)
over the env's top-down grid (``Env.top_down``), each bin the mean over the states that fall in it (for the maze:
over headings; for FetchPush: the block's position for object rewards, the gripper's for the others). AUCs rank
the held-out states by the space's ``rank_score`` (``log E``), which float32 does not round to ties. Beside each
space's AUC, a linear probe of its single-observation goals says whether a reward is held in them at all, where the
space's own goal fails to express it.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eval.plots import draw_top_down, plt, save
from learn.goals import RewardEncodingConfig, encode_reward
from learn.goals.diagnostics import jitted_method, single_goals
from learn.metrics import linear_probe_auc, roc_auc

PROBE_MAX_DIM = 1024
"""Widest goals the linear probe is fitted to (image observations, 12,288 values, are left out)."""


@functools.cache
def jitted_encoder(space, config: RewardEncodingConfig):
    """``encode(params, goals, rewards, key) -> f32[G]``: :func:`learn.goals.encode_reward` jitted once per space
    and config."""
    return jax.jit(lambda params, goals, rewards, key: encode_reward(space, params, goals, rewards, key, config)[0])


def reward_encoding(env, spaces: dict, key, num_train: int = 20000, num_test: int = 10000,
                    config: RewardEncodingConfig = RewardEncodingConfig(), out: Path | None = None,
                    probe_max_dim: int = PROBE_MAX_DIM) -> dict:
    """Encode every reward of ``env`` into a goal of each space in ``spaces`` (``name -> (space, params,
    config)``, the config optional), score held-out observations, and return
    ``{reward: {"category": ..., name: auc, ..., "probe": {name: auc}}}``. ``probe``: the AUC of a linear probe
    (:func:`learn.metrics.linear_probe_auc`) of each distinct space's single-observation goals, fitted to the
    reward on the training states (``None`` where the goals have more than ``probe_max_dim`` coordinates): what
    the goals hold, beside what the space's own goal expresses. With ``out``, a PNG per reward (ground truth and
    each space's heatmap over ``env.top_down()``) goes to ``out/reward_<name>.png``."""
    k_train, k_test, k_enc = jax.random.split(key, 3)
    train_states = env.sample_states(k_train, num_train)
    test_states = env.sample_states(k_test, num_test)
    goals, probed = {}, {}  # probed: the first name of each distinct (space, params), whose goals are probed
    for name, (space, params, _) in spaces.items():
        same = next((n for n in goals if spaces[n][0] is space and spaces[n][1] is params), None)
        if same is not None:  # another encoder of the same space and params: its goals, once
            goals[name] = goals[same]
            continue
        goals[name] = (single_goals(space, params, train_states.obs), single_goals(space, params, test_states.obs))
        probed[name] = space.goal_dim <= probe_max_dim
    top = env.top_down()
    table = {}
    for r_name, reward in env.rewards.items():
        r_train = reward(train_states)
        r_test = np.asarray(reward(test_states))
        # A reward constant over the held-out states (e.g. the only room of a one-room map) has no AUC.
        has_auc = _two_classes(r_test)
        row = {"category": reward.category}
        heat = {}
        xy = np.asarray(env.reward_xy(test_states, reward))
        for name, (space, params, cfg) in spaces.items():
            g_train, g_test = goals[name]
            target = jitted_encoder(space, cfg or config)(params, g_train, r_train, jax.random.fold_in(k_enc, 0))
            rank = np.asarray(jitted_method(space, "rank_score")(params, g_test, target))  # f32[num_test]
            row[name] = roc_auc(rank, r_test) if has_auc else None
            if top is not None:
                heat[name] = top.mean(xy, np.asarray(jitted_method(space, "score")(params, g_test, target)))
        both = has_auc and _two_classes(np.asarray(r_train))  # the probe is fitted on the training states too
        row["probe"] = {name: linear_probe_auc(goals[name][0], r_train, goals[name][1], r_test) if fit and both
                        else None for name, fit in probed.items()}  # fmt: skip
        table[r_name] = row
        if out is not None and top is not None:
            panels = [("ground truth", top.mean(xy, r_test))]
            panels += [(f"{n} (AUC {_fmt(row[n], 2)})", h) for n, h in heat.items()]
            fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2))
            for ax, (title, values) in zip(axes, panels):
                draw_top_down(ax, top, values)
                ax.set_title(title, fontsize=9)
            fig.suptitle(f"{r_name} ({reward.category})")
            save(fig, out / f"reward_{r_name}.png")
    return table


def _two_classes(labels: np.ndarray) -> bool:
    """Whether the binary ``labels`` hold both classes (an AUC, or a probe's fit, needs both)."""
    return 0 < labels.sum() < len(labels)


def _fmt(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def auc_markdown(table: dict, columns: list[str], title: str = "") -> str:
    """The reward-encoding table as markdown, with per-category means (rewards without an AUC, ``n/a``, left
    out of the means)."""
    lines = [f"### {title}", ""] if title else []
    lines += ["| reward | category | " + " | ".join(columns) + " |", "|---|---|" + "---|" * len(columns)]
    for name, row in table.items():
        lines.append(f"| {name} | {row['category']} | " + " | ".join(_fmt(row[c]) for c in columns) + " |")
    for cat, means in category_means(table, columns).items():
        lines.append(f"| *mean {cat}* | | " + " | ".join(f"**{_fmt(means[c])}**" for c in columns) + " |")
    probes = {name: None for row in table.values() for name, auc in row.get("probe", {}).items() if auc is not None}
    if probes:  # what the goals hold linearly, beside what each space's goal expresses
        probe_table = {r: {"category": row["category"], **row["probe"]} for r, row in table.items()}
        lines += ["", "Linear probe of each space's single-observation goals (AUC; `learn.metrics.linear_probe_auc`, "
                  "fitted on the training states; not a goal):", ""]
        lines += auc_markdown(probe_table, list(probes)).splitlines()
    return "\n".join(lines) + "\n"


def category_means(table: dict, columns: list[str]) -> dict:
    """``{category: {column: mean AUC}}`` of a reward-encoding table (``None`` where no reward has an AUC)."""
    out = {}
    for cat in dict.fromkeys(row["category"] for row in table.values()):
        rows = [row for row in table.values() if row["category"] == cat]
        out[cat] = {}
        for c in columns:
            values = [r[c] for r in rows if r[c] is not None]
            out[cat][c] = float(np.mean(values)) if values else None
    return out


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


def traversal_figure(env, spaces: dict, key, path: Path, num_samples: int = 10000) -> dict[str, list[dict]]:
    """Join step by step from a single-position goal up to the most abstract goal: one row of heatmap panels per
    goal space of ``spaces`` (``{name: (space, params)}``), one panel per level, titled with the level's mean
    energy inside and outside its cells.

    Each level's goal is the space's join of the goals of up to 512 samples in its cells (exact for the lattice;
    gradient ascent with a minimality term against up to 512 samples outside for the paper's spaces). Every space
    sees the same samples. Returns ``{name: [{"level", "energy_inside", "energy_outside"}, ...]}``.
    """
    if not spaces:
        raise ValueError("traversal_figure needs at least one goal space")
    k_sample, k_join = jax.random.split(key)
    states = env.sample_states(k_sample, num_samples)
    cells = np.asarray(env.cell_index(states.pos))
    levels = traversal_levels(env)
    top = env.top_down()
    fig, axes = plt.subplots(len(spaces), len(levels), figsize=(3.2 * len(levels), 3.6 * len(spaces)),
                             squeeze=False)  # fmt: skip
    out = {}
    for row, (name, (space, params)) in zip(axes, spaces.items()):
        goals = single_goals(space, params, states.obs)
        summary = []
        for i, (ax, (title, mask)) in enumerate(zip(row, levels)):
            member = mask.reshape(-1)[cells]
            pick = np.concatenate([np.flatnonzero(member)[:512], np.flatnonzero(~member)[:512]])
            joined, _ = space.join(params, goals[pick], jax.random.fold_in(k_join, i),
                                   mask=jnp.asarray(member[pick]))  # fmt: skip
            e = np.asarray(space.energy(params, goals, joined[None]))
            draw_top_down(ax, top, top.mean(np.asarray(states.pos), e), vmin=0, vmax=1)
            ax.contour(np.arange(env.width) + 0.5, np.arange(env.height) + 0.5, mask.astype(float), levels=[0.5],
                       colors="red", linewidths=1)  # fmt: skip
            inside = float(e[member].mean())
            outside = float(e[~member].mean()) if (~member).any() else None
            ax.set_title(f"{name}: {title}\nE inside {inside:.2f}"
                         + (f", outside {outside:.2f}" if outside is not None else ""), fontsize=9)  # fmt: skip
            summary.append({"level": title, "energy_inside": inside, "energy_outside": outside})
        out[name] = summary
    fig.suptitle("Traversing the hierarchy: E(g_obs, join of the level's cells) per goal space; red: the level's "
                 "cells")  # fmt: skip
    save(fig, path)
    return out


def write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
