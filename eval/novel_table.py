"""The novel-reward comparison (paper 3.2, Figure 7): pretrained agents adapted to every Table-1 reward, scored by
the paper's criteria over pretraining seeds, as JSON, a markdown table and a star plot.

``python -m eval.novel_table --run lattice=runs/crl/lattice_s0,runs/crl/lattice_s1,runs/crl/lattice_s2 --run
observational=... [--budget 20000] [--out runs/novel/gridworld]`` loads each pretrained run (``learn.crl.train``'s
output folders; one per pretraining seed) and writes ``novel_rewards.json`` (``{"<reward>": {"category",
"<agent>": {"<criterion>": [mean, lo, hi]}}}``), ``novel_rewards.md`` (per group and per reward) and
``novel_rewards_star.png``.

Seeds: each pretraining run is adapted once per ``--adaptation-seeds`` seed; the 95% Student-t intervals are over
all of them (with three pretraining runs and one adaptation seed each: over pretraining seeds, as the paper's
three runs). An agent whose goal space has an exact join (the lattice) appears twice: ``<name>`` encodes rewards by
its join, ``<name>-generator`` by the same generator every other space uses, so the join's gain shows on its own.
Groups are the env's own reward categories; the star plot and the group rows normalise as the paper does (A.4:
each criterion min-max normalised over all rewards and agents, then averaged per group).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

import envs
from eval.criteria import CRITERIA, group_intervals, group_means, star_plot, summarise
from eval.novel_rewards import NovelRewardConfig, adapt_each
from learn.cli import check_writable, run_cli
from learn.crl.trainer import Trainer
from learn.records import config_record, read_record, write_record


def table_agents(agents: dict) -> list[tuple[str, str, list]]:
    """``(table name, method, runs)`` for each agent of ``{name: [(config, goal_space, state), ...]}``: an exact
    join adds a ``<name>-generator`` entry."""
    out = []
    for name, runs in agents.items():
        space = runs[0][1]
        if space is not None and space.exact_join:
            out += [(name, "join", runs), (f"{name}-generator", "optimise", runs)]
        else:
            out.append((name, "optimise", runs))
    return out


def cached_criteria(path: Path | None, made_by: dict) -> dict:
    """The rewards finished earlier in the cache entry at ``path`` (``{reward: {criterion: f64[E]}}``), if that
    entry was made by ``made_by``; ``{}`` when there is none, it is unreadable (a write cut short) or another run
    made it."""
    if path is None or not path.exists():
        return {}
    try:
        entry = read_record(path)
    except ValueError:  # json.JSONDecodeError: a file cut short
        return {}
    if not isinstance(entry, dict) or entry.get("made_by") != made_by:
        return {}
    return {r: {c: np.asarray(v, np.float64) for c, v in crit.items()} for r, crit in entry["criteria"].items()}


def novel_reward_table(agents: dict, out: Path, config: NovelRewardConfig = NovelRewardConfig(),
                       adaptation_seeds: int = 1, log=print, title: str | None = None,
                       cache: Path | None = None) -> dict:  # fmt: skip
    """Adapt every agent of ``agents`` (``{name: [(CRLConfig, goal_space | None, TrainState), ...]}``, one entry
    per pretraining run, all on one env) to every reward of the env; write the JSON, markdown and star plot.

    ``cache``: a folder keeping each adaptation's per-episode criteria (``<agent>_run<j>_seed<s>.json``, written
    after every reward, with what made it: the agent's config and updates, the novel-reward config, the method),
    so that a table killed half way continues with the rewards it had not finished; an entry made by anything
    else, or unreadable, is redone.

    Returns ``{"table": {reward: {"category", agent: {criterion: [mean, lo, hi]}}}, "groups": {"<agent> /
    <group>": {criterion: normalised group mean}}, "raw_groups": (the same, not normalised), "raw_intervals":
    {"<agent> / <group>": {criterion: [mean, lo, hi]}} (raw, 95% interval over the runs)}``.
    """
    if not agents or any(not runs for runs in agents.values()):
        raise ValueError("novel_reward_table needs at least one agent, each with at least one run")
    env_configs = {cfg.env for runs in agents.values() for cfg, _, _ in runs}
    if len(env_configs) != 1:
        raise ValueError(f"all agents must share one env config, got {sorted(map(repr, env_configs))}")
    if not isinstance(adaptation_seeds, int) or adaptation_seeds < 1:
        raise ValueError(f"adaptation_seeds must be a positive int, got {adaptation_seeds!r}")
    check_writable(out)
    first = next(iter(agents.values()))[0][0]
    env = envs.make(first.env, num_envs=1)
    reward_names = list(env.rewards)
    categories = {r: env.rewards[r].category for r in reward_names}
    per_agent, per_run = {}, {}
    for name, method, runs in table_agents(agents):
        log(f"novel rewards ({name}, {method}): {len(reward_names)} rewards x {len(runs)} runs x {adaptation_seeds} "
            f"seeds, {config.budget:,} env steps each")  # fmt: skip
        results = []
        for j, (cfg, goal_space, state) in enumerate(runs):
            agent = Trainer(cfg, goal_space).agent(state, deterministic=False)
            for seed in range(adaptation_seeds):
                key_seed = 100 + j * adaptation_seeds + seed
                key = jax.random.key(key_seed)
                made_by = {"crl": config_record(cfg), "updates": int(state.updates), "novel": config_record(config),
                           "method": method, "key": key_seed}  # fmt: skip
                path = None if cache is None else Path(cache) / f"{name}_run{j}_seed{seed}.json"
                done = cached_criteria(path, made_by)  # {reward: {criterion: f64[E]}} finished earlier
                todo = [r for r in reward_names if r not in done]
                if len(todo) < len(reward_names):
                    log(f"  {name} run {j} seed {seed}: {len(reward_names) - len(todo)} of {len(reward_names)} "
                        f"rewards finished earlier, kept")  # fmt: skip
                for reward, criteria in adapt_each(agent, cfg.env, todo, key, config, method):
                    # float64, as a cached entry reads back: a continued table equals an uninterrupted one
                    done[reward] = {c: np.asarray(v, np.float64) for c, v in criteria.items()}
                    if path is not None:
                        path.parent.mkdir(parents=True, exist_ok=True)
                        saved = {r: {c: v.tolist() for c, v in crit.items()} for r, crit in done.items()}
                        write_record(path, {"made_by": made_by, "criteria": saved})
                results.append(done)
        per_agent[name] = {r: summarise([res[r] for res in results]) for r in reward_names}
        per_run[name] = results
    table = {r: {"category": categories[r], **{a: per_agent[a][r] for a in per_agent}} for r in reward_names}
    means = {a: {r: {c: v[0] for c, v in rows[r].items()} for r in rows} for a, rows in per_agent.items()}
    groups = group_means(means, categories)
    raw = group_means(means, categories, normalised=False)
    intervals = group_intervals(per_run, categories)
    (out / "novel_rewards.json").write_text(json.dumps(table, indent=1))
    star_plot(groups, out / "novel_rewards_star.png", title or f"{first.env_name}: novel rewards")
    (out / "novel_rewards.md").write_text(markdown(table, groups, raw, list(per_agent), intervals))
    return {"table": table, "groups": groups, "raw_groups": raw, "raw_intervals": intervals}


def markdown(table: dict, groups: dict | None, raw: dict, agents: list[str], intervals: dict | None = None) -> str:
    """Per-group means (normalised as the paper's star plot, unless ``groups`` is ``None``, then raw), then every
    reward's criteria as ``mean [lo, hi]`` per agent. ``intervals`` (:func:`eval.criteria.group_intervals`) adds
    the raw group means' 95% intervals over runs."""
    head = ["| group | " + " | ".join(CRITERIA) + " |", "|---|" + "---|" * len(CRITERIA)]
    lines = []
    if groups is not None:
        lines += ["Group means, min-max normalised over all rewards and agents (paper A.4):", ""] + head
        lines += [f"| {g} | " + " | ".join(f"{row[c]:.3f}" for c in CRITERIA) + " |" for g, row in groups.items()]
        lines += [""]
    lines += ["Group means of the raw criteria:", ""] + head
    lines += [f"| {g} | " + " | ".join(f"{row[c]:.3f}" for c in CRITERIA) + " |" for g, row in raw.items()]
    if intervals is not None:
        lines += ["", "Group means of the raw criteria, 95% Student-t interval over the runs (pretraining seeds):", ""]
        cell = "{0:.3f} [{1:.3f}, {2:.3f}]".format
        lines += head + [f"| {g} | " + " | ".join(cell(*v[c]) for c in CRITERIA) + " |" for g, v in intervals.items()]
    lines += ["", "| reward | category | agent | " + " | ".join(CRITERIA) + " |",
              "|---|---|---|" + "---|" * len(CRITERIA)]  # fmt: skip
    for reward, row in table.items():
        for agent in agents:
            cells = " | ".join(f"{row[agent][c][0]:.2f} [{row[agent][c][1]:.2f}, {row[agent][c][2]:.2f}]"
                               for c in CRITERIA)  # fmt: skip
            lines.append(f"| {reward} | {row['category']} | {agent} | {cells} |")
    return "\n".join(lines) + "\n"


def parse_runs(specs: list[str], error) -> dict[str, list[Path]]:
    """``NAME=FOLDER[,FOLDER...]`` flags as ``{name: [folders]}`` (``error(message)`` on a bad one)."""
    runs: dict[str, list[Path]] = {}
    for spec in specs:
        name, sep, folders = spec.partition("=")
        if not sep or not name or not folders:
            error(f"--run wants NAME=FOLDER[,FOLDER...], got {spec!r}")
        if name in runs:
            error(f"agent name {name!r} given twice")
        runs[name] = [Path(f) for f in folders.split(",") if f]
    return runs


def group_means_text(path: Path) -> str:
    """The group-means part of a table written by :func:`markdown` (what precedes its per-reward rows)."""
    return path.read_text().split("\n\n| reward")[0]


def main(argv=None) -> dict:
    """CLI entry point."""
    from learn.crl.run import load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="append", required=True, metavar="NAME=FOLDER[,FOLDER...]",
                        help="a pretrained agent: its name and learn.crl.train output folders, one per pretraining "
                             "seed (repeat the flag per agent)")  # fmt: skip
    parser.add_argument("--adaptation-seeds", type=int, default=1, help="adaptation seeds per pretraining run")
    parser.add_argument("--budget", type=int, default=NovelRewardConfig.budget)
    parser.add_argument("--generator-steps", type=int, default=NovelRewardConfig.generator_steps)
    parser.add_argument("--no-negative-feedback", action="store_true",
                        help="drop the generator's negative feedback (the paper does for FetchPush's observational "
                             "goals)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("runs/novel"))
    args = parser.parse_args(argv)
    runs = parse_runs(args.run, parser.error)

    def run():
        check_writable(args.out)
        agents = {name: [load_run(f) for f in folders] for name, folders in runs.items()}
        config = NovelRewardConfig(budget=args.budget, generator_steps=args.generator_steps,
                                   negative_feedback=not args.no_negative_feedback)  # fmt: skip
        result = novel_reward_table(agents, args.out, config, args.adaptation_seeds)
        print(group_means_text(args.out / "novel_rewards.md"))
        print(f"per-reward rows: {args.out / 'novel_rewards.md'}")
        return result

    return run_cli(run)


if __name__ == "__main__":
    main()
