"""Zero-shot novel rewards: a pretrained agent handed a reward's goal, encoded from diverse data, with no adaptation.

``python -m eval.zero_shot --run lattice-abstract=runs/crl/abs_s0,runs/crl/abs_s1 --run runs/crl/seq_s0 --out
runs/zero_shot/gridworld [--adapted runs/novel/gridworld/novel_rewards.json]``

For every reward of the env's Table-1 library (and, in a section of their own, a few shapes outside it: discs,
bands and unions of discs over the env's top-down grid, category ``beyond_table1``), the reward is encoded from
``--diverse`` uniformly drawn states (``Env.sample_states``, independent of any policy) into a goal of the agent's
space, as the novel-reward table does (``eval.novel_table.table_agents``: an exact join (the lattice) by its join,
and again by the generator as ``<name>-generator``; every other space by the generator; observational agents in
observation space). The goal goes to the pretrained agent as it is: no experience of the reward, no refinement.
Then ``--episodes`` episodes of ``--episode-length`` steps from random starts (``eval.novel_rewards``' episodes),
scored by the paper's criteria (``eval/criteria.py``); intervals are over the runs given for an agent (one per
pretraining seed).

Writes ``zero_shot.json`` (``{"<reward>": {"category": ..., "<agent>": {"<criterion>": [mean, lo, hi]}}}``),
``zero_shot.md`` and ``zero_shot_star.png`` (Table-1 groups, min-max normalised as the paper's star plot; with
``--adapted``, a novel-reward table's agents beside them as ``<agent> (adapted)``). A folder that already holds a
``zero_shot.json`` is refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.checks import check_bool, check_positive_int, set_field
from envs.core import NovelReward
from eval.criteria import CRITERIA, episode_criteria, group_intervals, group_means, star_plot, summarise
from eval.goal_eval import jitted_encoder
from eval.novel_rewards import episode_runner
from eval.novel_table import group_means_text, markdown, parse_runs, table_agents
from learn.cli import check_writable, run_cli
from learn.crl.agent import Agent
from learn.crl.trainer import Trainer
from learn.goals import RewardEncodingConfig
from learn.goals.diagnostics import single_goals

BEYOND = "beyond_table1"
"""The category of the rewards outside Table 1."""


@dataclasses.dataclass(frozen=True)
class ZeroShotConfig:
    """Budgets of the zero-shot evaluation."""

    episodes: int = 100
    episode_length: int = 50
    diverse: int = 20_000
    """Uniformly drawn states a reward is encoded from (the paper's reward encoding: 20,000)."""
    generator_steps: int = RewardEncodingConfig.steps
    """Steps of the reward-encoding generator (spaces without an exact join, and ``-generator`` entries)."""
    beyond: bool = True
    """Also the rewards outside Table 1 (:func:`beyond_rewards`)."""

    def __post_init__(self):
        for name in ("episodes", "episode_length", "diverse", "generator_steps"):
            set_field(self, name, check_positive_int(name, getattr(self, name)))
        set_field(self, "beyond", check_bool("beyond", self.beyond))


# ------------------------------------------------------------------------------------- rewards beyond Table 1
SHAPES = {
    # name: list of (kind, parameters) in fractions of the top-down extent; a reward is their union
    "disc_upper_left": [("disc", (0.3, 0.3, 0.2))],
    "disc_lower_right": [("disc", (0.7, 0.65, 0.15))],
    "band_horizontal": [("band_y", (0.42, 0.58))],
    "band_vertical": [("band_x", (0.42, 0.58))],
    "band_diagonal": [("band_diag", (0.08,))],
    "union_two_discs": [("disc", (0.25, 0.75, 0.13)), ("disc", (0.75, 0.25, 0.13))],
}
"""Shapes outside Table 1 (none is a room, a half or a Table-1 feature): discs ``(cx, cy, r)`` with ``r`` a fraction
of the shorter side, horizontal / vertical bands ``(lo, hi)``, a diagonal band ``|x - y| <= w``, unions."""


def shape_masks(top) -> dict[str, np.ndarray]:
    """``name -> bool[rows, cols]`` of every shape of :data:`SHAPES` over ``top`` (an ``envs.core.TopDown``),
    restricted to unblocked bins; shapes empty or covering every free bin are left out."""
    rows, cols = top.shape
    fy, fx = np.mgrid[0:rows, 0:cols]
    fx, fy = (fx + 0.5) / cols, (fy + 0.5) / rows  # bin centres as fractions of the extent
    x0, x1, y0, y1 = top.extent
    aspect_x, aspect_y = (x1 - x0) / min(x1 - x0, y1 - y0), (y1 - y0) / min(x1 - x0, y1 - y0)
    free = ~np.asarray(top.blocked, bool)
    out = {}
    for name, parts in SHAPES.items():
        mask = np.zeros((rows, cols), bool)
        for kind, p in parts:
            if kind == "disc":
                mask |= np.hypot((fx - p[0]) * aspect_x, (fy - p[1]) * aspect_y) <= p[2]
            elif kind == "band_y":
                mask |= (fy >= p[0]) & (fy <= p[1])
            elif kind == "band_x":
                mask |= (fx >= p[0]) & (fx <= p[1])
            else:
                mask |= np.abs(fx - fy) <= p[0]
        mask &= free
        if 0 < mask.sum() < free.sum():
            out[name] = mask
    return out


@functools.cache
def beyond_rewards(env_config) -> dict[str, NovelReward]:
    """The rewards outside Table 1 of an env (``{}`` without a top-down grid): 1 where the state's position
    (``pos[:, :2]``: the agent's, FetchPush's gripper) falls in a shape of :func:`shape_masks`. One object per env
    config, so that compiled episodes are shared."""
    top = envs.make(env_config, num_envs=1).top_down()
    if top is None:
        return {}
    rows, cols = top.shape
    x0, x1, y0, y1 = top.extent

    def lookup(mask: np.ndarray):
        table = jnp.asarray(mask.reshape(-1), jnp.float32)  # f32[rows * cols]

        def reward(state):
            xy = state.pos[:, :2]
            col = jnp.clip(jnp.floor((xy[:, 0] - x0) / (x1 - x0) * cols), 0, cols - 1).astype(jnp.int32)
            row = jnp.clip(jnp.floor((xy[:, 1] - y0) / (y1 - y0) * rows), 0, rows - 1).astype(jnp.int32)
            return table[row * cols + col]  # f32[B]

        return reward

    return {name: NovelReward(name, BEYOND, lookup(mask), f"outside Table 1: {name.replace('_', ' ')}")
            for name, mask in shape_masks(top).items()}  # fmt: skip


def zero_shot_rewards(env_config, beyond: bool = True) -> dict[str, NovelReward]:
    """The env's Table-1 library, then (``beyond``) :func:`beyond_rewards`."""
    table1 = dict(envs.make(env_config, num_envs=1).rewards)
    return {**table1, **(beyond_rewards(env_config) if beyond else {})}


# ---------------------------------------------------------------------------------------------- evaluation
def zero_shot_evaluate(agent: Agent, env_config, rewards: dict[str, NovelReward], key: jax.Array,
                       config: ZeroShotConfig = ZeroShotConfig(), method: str = "join") -> dict:  # fmt: skip
    """``{reward: criteria per episode}`` of ``agent`` conditioned on each reward's goal, encoded (``method``:
    ``join`` or ``optimise``) from ``config.diverse`` uniformly drawn states, with no adaptation.

    A reward no drawn state earns cannot be encoded: the agent then gets the goal of a random drawn state (and
    scores what that goal earns), as the adaptation does before any reward is seen.
    """
    env = envs.make(env_config, num_envs=1)
    space, space_params = agent.goals.reward_space(env.spec.obs_shape, agent.goal_params)
    k_data, k_enc, k_eval = jax.random.split(key, 3)
    states = env.sample_states(k_data, config.diverse)
    goals = single_goals(space, space_params, states.obs)  # f32[N, G]
    _, run = episode_runner(env_config, config.episodes, config.episode_length, space, tuple(rewards.values()))
    encode = jitted_encoder(space, RewardEncodingConfig(method=method, steps=config.generator_steps))
    results = {}
    for i, (name, reward) in enumerate(rewards.items()):
        earned = reward(states)  # f32[N]
        if float(jnp.sum(earned)) > 0:
            goal = encode(space_params, goals, earned, jax.random.fold_in(k_enc, i))  # f32[G]
        else:
            goal = goals[int(jax.random.randint(jax.random.fold_in(k_enc, i), (), 0, goals.shape[0]))]
        _, traces = run(agent, space_params, goal, jax.random.fold_in(k_eval, i))  # f32[T, E, K]
        results[name] = episode_criteria(np.asarray(traces[..., i]).T)  # [E, T]
    return results


def zero_shot_table(agents: dict, out: Path, config: ZeroShotConfig = ZeroShotConfig(), adapted: dict | None = None,
                    log=print, title: str | None = None) -> dict:  # fmt: skip
    """Evaluate every agent of ``agents`` (``{name: [(CRLConfig, goal_space | None, TrainState), ...]}``, one entry
    per pretraining run, all on one env) zero-shot on every reward; write ``zero_shot.json``, ``zero_shot.md`` and
    ``zero_shot_star.png`` into ``out`` (refused where ``zero_shot.json`` exists).

    ``adapted``: a novel-reward table (``novel_rewards.json``) whose agents join the markdown comparison and the
    star plot as ``<agent> (adapted)``. Returns ``{"table": ..., "groups": ..., "raw_groups": ...}`` (the groups
    over the Table-1 rewards).
    """
    if not agents or any(not runs for runs in agents.values()):
        raise ValueError("zero_shot_table needs at least one agent, each with at least one run")
    env_configs = {cfg.env for runs in agents.values() for cfg, _, _ in runs}
    if len(env_configs) != 1:
        raise ValueError(f"all runs must share one env config, got {sorted(map(repr, env_configs))}")
    out = Path(out)
    if (out / "zero_shot.json").exists():
        raise ValueError(f"{out} already holds a zero-shot table (zero_shot.json); choose another --out, nothing was "
                         "overwritten")
    check_writable(out)
    env_config = next(iter(env_configs))
    rewards = zero_shot_rewards(env_config, config.beyond)
    categories = {r: rewards[r].category for r in rewards}
    per_agent, per_run = {}, {}
    for name, method, runs in table_agents(agents):
        log(f"zero-shot ({name}, {method}): {len(rewards)} rewards x {len(runs)} runs, {config.episodes} episodes "
            f"of {config.episode_length} steps")  # fmt: skip
        results = []
        for j, (cfg, goal_space, state) in enumerate(runs):
            agent = Trainer(cfg, goal_space).agent(state, deterministic=False)
            results.append(zero_shot_evaluate(agent, env_config, rewards, jax.random.key(200 + j), config, method))
        per_agent[name] = {r: summarise([res[r] for res in results]) for r in rewards}
        per_run[name] = results
    table = {r: {"category": categories[r], **{a: per_agent[a][r] for a in per_agent}} for r in rewards}
    (out / "zero_shot.json").write_text(json.dumps(table, indent=1))

    table1 = {r: row for r, row in table.items() if row["category"] != BEYOND}
    beyond = {r: row for r, row in table.items() if row["category"] == BEYOND}
    compared = {r: dict(row) for r, row in table1.items()}
    names = list(per_agent)
    if adapted:
        extra = sorted({a for row in adapted.values() for a in row if a != "category"})
        for r, row in compared.items():
            for a in extra:
                if a in adapted.get(r, {}):
                    row[f"{a} (adapted)"] = adapted[r][a]
        names += [f"{a} (adapted)" for a in extra if all(f"{a} (adapted)" in row for row in compared.values())]
    means = {a: {r: {c: compared[r][a][c][0] for c in CRITERIA} for r in compared} for a in names}
    cats = {r: categories[r] for r in compared}
    groups, raw = group_means(means, cats), group_means(means, cats, normalised=False)
    star_plot(groups, out / "zero_shot_star.png", title or f"{type(env_config).name}: zero-shot novel rewards")
    text = "## Table-1 rewards, zero-shot" + (" (beside the adapted agents)" if adapted else "") + "\n\n"
    intervals = group_intervals({a: [{r: run[r] for r in table1} for run in runs] for a, runs in per_run.items()},
                                categories)  # fmt: skip
    text += markdown(compared, groups, raw, names, intervals)
    if beyond:
        raw_beyond = group_means({a: {r: {c: beyond[r][a][c][0] for c in CRITERIA} for r in beyond}
                                  for a in per_agent}, categories, normalised=False)  # fmt: skip
        beyond_intervals = group_intervals({a: [{r: run[r] for r in beyond} for run in runs]
                                            for a, runs in per_run.items()}, categories)  # fmt: skip
        intervals |= beyond_intervals
        text += "\n## Rewards outside Table 1, zero-shot\n\n" + markdown(beyond, None, raw_beyond, list(per_agent),
                                                                          beyond_intervals)  # fmt: skip
    (out / "zero_shot.md").write_text(text)
    return {"table": table, "groups": groups, "raw_groups": raw, "raw_intervals": intervals}


def main(argv=None) -> dict:
    """CLI entry point."""
    from learn.crl.run import load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="append", required=True, metavar="[NAME=]FOLDER[,FOLDER...]",
                        help="a pretrained agent: learn.crl.train output folders, one per pretraining seed, under a "
                             "name (default: the folder's name); repeat the flag per agent")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("runs/zero_shot"))
    parser.add_argument("--episodes", type=int, default=ZeroShotConfig.episodes)
    parser.add_argument("--episode-length", type=int, default=ZeroShotConfig.episode_length)
    parser.add_argument("--diverse", type=int, default=ZeroShotConfig.diverse,
                        help="uniformly drawn states each reward is encoded from")  # fmt: skip
    parser.add_argument("--generator-steps", type=int, default=ZeroShotConfig.generator_steps)
    parser.add_argument("--no-beyond", action="store_true", help="only the Table-1 rewards")
    parser.add_argument("--adapted", type=Path, default=None,
                        help="a novel_rewards.json (eval.novel_table) to compare with")  # fmt: skip
    args = parser.parse_args(argv)
    specs = [s if "=" in s else f"{Path(s.split(',')[0]).name}={s}" for s in args.run]
    runs = parse_runs(specs, parser.error)

    def run():
        if (args.out / "zero_shot.json").exists():
            raise ValueError(f"{args.out} already holds a zero-shot table (zero_shot.json); choose another --out, "
                             "nothing was overwritten")
        check_writable(args.out)
        config = ZeroShotConfig(episodes=args.episodes, episode_length=args.episode_length, diverse=args.diverse,
                                generator_steps=args.generator_steps, beyond=not args.no_beyond)  # fmt: skip
        adapted = None
        if args.adapted is not None:
            from learn.records import read_record

            adapted = read_record(args.adapted, "--adapted")
        agents = {name: [load_run(f) for f in folders] for name, folders in runs.items()}
        result = zero_shot_table(agents, args.out, config, adapted)
        print(group_means_text(args.out / "zero_shot.md"))
        print(f"per-reward rows: {args.out / 'zero_shot.md'}")
        return result

    return run_cli(run)


if __name__ == "__main__":
    main()
