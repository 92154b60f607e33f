"""The paper's agent performance criteria (Figure 4) over reward traces, their confidence intervals, and the
star plot (A.4: criteria min-max normalised over all rewards of an env).

A trace is ``rewards: f32[E, T]`` in {0, 1}: ``E`` evaluation episodes of ``T`` steps.
"""

from __future__ import annotations

import numpy as np

CRITERIA = ("attainment", "total_reward", "final_reward", "final_streak", "max_streak", "avg_streak", "speed")
"""Attainment: a rewarding state reached; total reward: time fraction at reward; final reward: reward in the
final state; final / max / average streak: consecutive rewards at the end / longest / mean run; speed: how soon
the first reward comes, ``1 - first / T`` (0 when never)."""

HIGHER_IS_BETTER = dict.fromkeys(CRITERIA, True)


def _runs(row: np.ndarray) -> list[int]:
    """Lengths of the runs of consecutive rewards in one episode."""
    runs, current = [], 0
    for r in row:
        if r > 0.5:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    if current:
        runs.append(current)
    return runs


def episode_criteria(rewards: np.ndarray) -> dict[str, np.ndarray]:
    """Each criterion per episode, ``f32[E]``; streaks are fractions of the episode length."""
    rewards = np.asarray(rewards, np.float32) > 0.5
    num, length = rewards.shape
    out = {name: np.zeros(num, np.float32) for name in CRITERIA}
    for e, row in enumerate(rewards):
        runs = _runs(row)
        hit = bool(row.any())
        out["attainment"][e] = hit
        out["total_reward"][e] = row.mean()
        out["final_reward"][e] = row[-1]
        out["final_streak"][e] = (length - np.flatnonzero(~row)[-1] - 1 if (~row).any() else length) / length
        out["max_streak"][e] = max(runs, default=0) / length
        out["avg_streak"][e] = (np.mean(runs) if runs else 0.0) / length
        out["speed"][e] = 1.0 - np.argmax(row) / length if hit else 0.0
    return out


def mean_interval(values: np.ndarray, level: float = 0.95) -> list[float]:
    """``[mean, low, high]``: the mean and its Student-t interval at ``level`` (with 3 seeds the t quantile is
    4.30, not the normal 1.96: a normal interval would be far too narrow)."""
    from scipy import stats

    values = np.asarray(values, np.float64)
    mean = float(values.mean())
    n = len(values)
    if n < 2:
        return [mean, mean, mean]
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * values.std(ddof=1) / np.sqrt(n))
    return [mean, mean - half, mean + half]


def summarise(per_seed: list[dict[str, np.ndarray]]) -> dict[str, list[float]]:
    """Criteria over seeds: each seed's mean over episodes, then ``[mean, low, high]`` over seeds."""
    return {name: mean_interval([float(np.mean(s[name])) for s in per_seed]) for name in CRITERIA}


def normalise(table: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """Min-max normalise each criterion over all entries of ``table`` (``entry -> criterion -> value``): 0 the
    worst observed, 1 the best (every entry 1 where all are equal)."""
    out = {k: {} for k in table}
    for name in CRITERIA:
        values = np.array([row[name] for row in table.values()])
        low, high = values.min(), values.max()
        for k, row in table.items():
            out[k][name] = float((row[name] - low) / (high - low)) if high > low else 1.0
    return out


def group_means(per_reward: dict[str, dict[str, dict[str, float]]], categories: dict[str, str],
                normalised: bool = True) -> dict[str, dict[str, float]]:  # fmt: skip
    """The paper's star-plot values (A.4): ``per_reward[agent][reward][criterion]`` (means over seeds) are, with
    ``normalised``, min-max normalised per criterion over all rewards of the env and all agents together, then
    averaged over each reward group (``categories[reward]``). Returns ``{"<agent> / <group>": {criterion: value}}``.

    The paper also scales attainment-dependent criteria by attainment so that non-attaining episodes score the
    worst; ``episode_criteria`` already gives such episodes 0 on every streak and on speed, before averaging.
    """
    flat = {(a, r): row for a, rows in per_reward.items() for r, row in rows.items()}
    if normalised:
        keys = list(flat)
        flat = dict(zip(keys, normalise({str(i): flat[k] for i, k in enumerate(keys)}).values()))
    groups = {}
    for agent, rows in per_reward.items():
        for cat in dict.fromkeys(categories[r] for r in rows):
            names = [r for r in rows if categories[r] == cat]
            groups[f"{agent} / {cat}"] = {c: float(np.mean([flat[agent, r][c] for r in names])) for c in CRITERIA}
    return groups


def group_intervals(per_run: dict[str, list[dict[str, dict[str, np.ndarray]]]], categories: dict[str, str],
                    level: float = 0.95) -> dict[str, dict[str, list[float]]]:
    """Raw group means with their spread over runs: ``per_run[agent]`` holds one ``{reward: {criterion: f64[E]}}``
    per run (pretraining seed); each run's group value is its mean over the group's rewards of the mean over
    episodes, then ``[mean, low, high]`` (Student-t at ``level``) over runs. The means equal
    ``group_means(..., normalised=False)`` of the per-reward means over runs. Returns ``{"<agent> / <group>":
    {criterion: [mean, low, high]}}``."""
    out = {}
    for agent, runs in per_run.items():
        rewards = list(runs[0])
        for cat in dict.fromkeys(categories[r] for r in rewards):
            names = [r for r in rewards if categories[r] == cat]
            out[f"{agent} / {cat}"] = {c: mean_interval([np.mean([np.mean(run[r][c]) for r in names]) for run in runs],
                                                        level) for c in CRITERIA}  # fmt: skip
    return out


def star_plot(groups: dict[str, dict[str, float]], path, title: str = "") -> None:
    """A radar chart of normalised criteria, one polygon per group (``<agent> / <category>``, e.g. ``lattice /
    spatial``): one colour per agent, one line style per category, the legend beside it (below, it hid the
    criteria's labels once there were eight groups)."""
    from eval.plots import plt, save

    agents = list(dict.fromkeys(name.split(" / ")[0] for name in groups))
    cats = list(dict.fromkeys(name.split(" / ")[-1] for name in groups))
    palette = plt.get_cmap("tab10" if len(agents) <= 10 else "tab20")
    styles = ["-", "--", ":", "-."]
    angles = np.linspace(0, 2 * np.pi, len(CRITERIA), endpoint=False)
    fig = plt.figure(figsize=(8.5, 5.5))
    ax = fig.add_subplot(111, projection="polar")
    for name, row in groups.items():
        values = np.array([row[c] for c in CRITERIA])
        colour = palette(agents.index(name.split(" / ")[0]) % palette.N)
        style = styles[cats.index(name.split(" / ")[-1]) % len(styles)]
        ax.plot(np.append(angles, angles[0]), np.append(values, values[0]), label=name, color=colour, ls=style)
        ax.fill(np.append(angles, angles[0]), np.append(values, values[0]), alpha=0.06, color=colour)
    ax.set_xticks(angles)
    ax.set_xticklabels([c.replace("_", " ") for c in CRITERIA], fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(loc="center left", bbox_to_anchor=(1.12, 0.5), fontsize=8)
    save(fig, path)
