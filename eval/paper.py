"""The paper's experiments on one env, end to end: ``python -m eval.paper --env gridworld|maze|fetchpush [--preset
cpu|paper|toy] [--out runs/paper/<env>]``.

Stages, each written under ``--out`` and never redone once finished (a run killed in the middle continues where
it stopped: finished goal models, pretraining runs and novel-reward adaptations (``novel_rewards_runs/``) are
kept, an interrupted goal model or pretraining run resumes from its last checkpoint):

1. ``goal_models``: the learned goal spaces (``lattice``, ``paper``) trained on the env's diverse data with
   ``content`` labels (``learn.goals.train``; ``goal_models/<kind>/``);
2. ``reward_encoding``: every Table-1 reward encoded from uniformly drawn states into a goal of each space (the
   lattice by its exact join and by the paper's generator, the paper's space and observational goals by the
   generator) and scored on held-out states: ``reward_encoding.{json,md}`` and ``heatmaps/reward_<name>.png``
   (paper Figures 6, 8, 9; top-down bins, the maze's the mean over headings, FetchPush's over the block's
   position for object rewards and the gripper's for gripper rewards);
3. ``pretrain``: CRL agents on observational goals and on each space's latent goals (the space fixed), one run
   per pretraining seed (``crl/<agent>_s<seed>/``);
4. ``novel_rewards``: every agent adapted to every reward and scored by the paper's criteria
   (``novel_rewards.{json,md}``, ``novel_rewards_star.png``; paper Figure 7).

``paper_run.json`` records the run's config; a folder holding another config is refused. ``--preset cpu`` fits
this project's 2-core CPU (its budgets are in ``PRESETS`` and ``docs/results/README.md``), ``--preset paper``
uses the paper's (A.3-A.4: for a GPU), ``--preset toy`` checks the pipeline in minutes; ``--until STAGE`` stops
after that stage (a later call goes on from there); ``--seeds``, ``--goal-updates`` (one number
for every learned space) and ``--pretrain-env-steps`` change the preset's budgets (recorded in ``paper_run.json``);
FetchPush runs on the ``workspace`` camera unless ``--camera crl`` (``PAPER_ENV_FIELDS``); ``--layer-norm`` /
``--no-layer-norm`` and ``--explore-epsilon`` set every agent's LayerNorm and collection exploration (the ``cpu``
preset's GridWorld agents have the LayerNorm and explore with 0.7: ``learn.crl.config.CPU_SMALL_TUNED``).
The JSON of reward encoding is
``{"<reward>": {"category": ..., "lattice": auc, "paper": auc, "observational": auc, "labels": ...}}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import time
from pathlib import Path

import jax

import envs
from envs.checks import check_choice, check_positive_int
from eval.goal_eval import auc_markdown, category_means, reward_encoding
from eval.novel_rewards import NovelRewardConfig
from eval.novel_table import novel_reward_table
from learn.checkpoint import has_checkpoint
from learn.cli import check_writable, run_cli
from learn.crl import CRLConfig, preset
from learn.crl.run import TrainArgs, load_run, train
from learn.goals import LatticeConfig, ObservationalConfig, PaperConfig, RewardEncodingConfig, make_goal_space
from learn.goals.train import RUN_STATE, TrainConfig, default_config, load_goal_model
from learn.goals.train import train as train_goal_model
from learn.records import config_differences, config_record, read_record, write_record

STAGES = ("goal_models", "reward_encoding", "pretrain", "novel_rewards")


@dataclasses.dataclass(frozen=True)
class PaperRunConfig:
    """Everything one env's run of the paper's experiments does, with its budgets."""

    env: envs.EnvConfig
    labels: str = "content"
    """The goal models' labelling (``learn/goals/labels.py``)."""
    goal_model: TrainConfig | None = None
    """The goal-model training (data sizes); env, goal space, labels, updates and output are set per kind.
    ``None``: the env's default (``learn.goals.train.default_config``)."""
    lattice: LatticeConfig = LatticeConfig()
    paper: PaperConfig = PaperConfig()
    """The paper's space (its ``warmup_env_steps`` is set from ``paper_warmup_fraction``)."""
    lattice_updates: int = 1000
    paper_updates: int = 1000
    paper_warmup_fraction: float = 0.05
    """The paper space's warm-up as a fraction of its run (the paper: 50k of 1M env steps)."""
    reward_train: int = 20000
    reward_test: int = 10000
    reward_generator: RewardEncodingConfig = RewardEncodingConfig()
    observational_negative_feedback: bool = True
    """The observational goals' generator keeps its negative-feedback term (the paper drops it for FetchPush)."""
    crl: CRLConfig | None = None
    """The agents' config (``goals`` is set per agent); ``None``: the env's ``cpu-small`` preset."""
    pretrain_env_steps: int = 1_000_000
    pretrain_wall_s: float = 0.0
    """Wall-clock limit of each pretraining run (0: none; the env-step budget then decides)."""
    agents: tuple[str, ...] = ("observational", "lattice", "paper")
    """The agents pretrained and adapted: observational goals, and the latent goals of each named goal space."""
    seeds: int = 3
    """Pretraining seeds per agent."""
    novel: NovelRewardConfig = NovelRewardConfig()
    seed: int = 0


PAPER_ENV_FIELDS = {"fetchpush": {"camera": "workspace"}}
"""Env fields of every preset's run: FetchPush's images come from the ``workspace`` camera (over the table and
the floor around it), since contrastive RL's camera, the paper's stated one, shows no block off the table
(``envs/fetchpush_brax/camera.py``); ``--camera crl`` runs that one."""


def _with_env(config: PaperRunConfig, env) -> PaperRunConfig:
    """``config`` on env config ``env`` everywhere: the run's, the goal models' and the agents' (the run trains and
    evaluates on ``config.env``; the others are recorded alike)."""
    parts = {name: dataclasses.replace(getattr(config, name), env=env)
             for name in ("goal_model", "crl") if getattr(config, name) is not None}  # fmt: skip
    return dataclasses.replace(config, env=env, **parts)


def _cfg(env_name: str, **fields) -> PaperRunConfig:
    env = envs.make_config(env_name, **PAPER_ENV_FIELDS.get(env_name, {}))
    crl = fields.pop("crl", None) or preset(env_name)
    return _with_env(PaperRunConfig(env=env, goal_model=default_config(env_name), crl=crl, **fields), env)


def make_preset(env_name: str, name: str) -> PaperRunConfig:
    """The run config ``name`` (``cpu``, ``paper``, ``toy``) of env ``env_name``."""
    envs.check_name(env_name)
    if name == "paper":  # A.3-A.4: 1M env steps of pretraining (500k on the maze), goal models over as many
        steps = 500_000 if env_name == "maze" else 1_000_000
        return _cfg(env_name, lattice_updates=steps // 16, paper_updates=steps // 16, pretrain_env_steps=steps,
                    crl=preset(env_name, "paper"),
                    observational_negative_feedback=env_name != "fetchpush")  # fmt: skip
    if name == "cpu":
        return CPU_PRESETS[env_name]()
    if name == "toy":
        tiny = preset(env_name, "tiny")
        tiny = dataclasses.replace(tiny, env=dataclasses.replace(tiny.env, **PAPER_ENV_FIELDS.get(env_name, {})))
        goal = dataclasses.replace(default_config(env_name), env=tiny.env, num_trajectories=16,
                                   heldout_trajectories=4, trajectory_length=16, trajectories_per_update=4, chunk=5,
                                   eval_every=10, progress=False)  # fmt: skip
        small = dict(obs_features=16, hidden=16, batch_size=16)
        return PaperRunConfig(env=tiny.env, goal_model=goal, lattice=LatticeConfig(lattice_dim=8, **small),
                              paper=PaperConfig(gru_size=16, num_categoricals=4, num_classes=4, **small),
                              lattice_updates=10, paper_updates=10, reward_train=256,
                              reward_test=256, reward_generator=RewardEncodingConfig(steps=5),
                              crl=dataclasses.replace(tiny, updates_per_chunk=2), pretrain_env_steps=1,
                              seeds=2 if env_name == "gridworld" else 1,
                              agents=TOY_AGENTS[env_name],
                              observational_negative_feedback=env_name != "fetchpush",
                              novel=NovelRewardConfig(budget=40, episode_length=5, num_envs=8, eval_episodes=8,
                                                      generator_steps=5))  # fmt: skip
    raise ValueError(f"unknown preset {name!r}; valid choices: 'cpu', 'paper', 'toy'")


def with_agents(config: PaperRunConfig, layer_norm: bool | None = None,
                explore_epsilon: float | None = None) -> PaperRunConfig:
    """``config`` whose agents have ``NetworkConfig.layer_norm`` (a LayerNorm before every hidden ReLU of ``phi``,
    ``psi`` and the actor) and ``CRLConfig.explore_epsilon`` (collection's random-action probability) as given
    (``None``: the preset's, kept). Every agent of the run gets the same."""
    if layer_norm is None and explore_epsilon is None:
        return config
    crl = config.crl or preset(type(config.env).name)
    if layer_norm is not None:
        crl = dataclasses.replace(crl, network=dataclasses.replace(crl.network, layer_norm=bool(layer_norm)))
    if explore_epsilon is not None:
        if not 0.0 <= explore_epsilon <= 1.0:
            raise ValueError(f"--explore-epsilon must be in [0, 1], got {explore_epsilon!r}")
        crl = dataclasses.replace(crl, explore_epsilon=float(explore_epsilon))
    return dataclasses.replace(config, crl=crl)


def with_camera(config: PaperRunConfig, camera: str | None) -> PaperRunConfig:
    """``config`` with FetchPush's image camera ``camera`` (``None``: kept); refused for other envs."""
    if camera is None:
        return config
    if type(config.env).name != "fetchpush":
        raise ValueError(f"--camera applies to fetchpush only, not {type(config.env).name!r}")
    return _with_env(config, dataclasses.replace(config.env, camera=camera))


def with_budgets(config: PaperRunConfig, seeds: int | None = None, goal_updates: int | None = None,
                 pretrain_env_steps: int | None = None) -> PaperRunConfig:
    """``config`` with the budgets given (``None``: kept). ``goal_updates`` sets every learned space's updates to
    one number, so that no space gets more optimisation than another."""
    fields = {}
    for name, value in (("seeds", seeds), ("goal_updates", goal_updates), ("pretrain_env_steps", pretrain_env_steps)):
        if value is not None:
            fields[name] = check_positive_int(f"--{name.replace('_', '-')}", value)
    if "goal_updates" in fields:
        updates = fields.pop("goal_updates")
        fields.update(lattice_updates=updates, paper_updates=updates)
    return dataclasses.replace(config, **fields)


TOY_AGENTS = {"gridworld": PaperRunConfig.agents, "maze": ("observational", "lattice"), "fetchpush": ("lattice",)}
"""``--preset toy``'s agents: every agent on GridWorld; fewer on the image envs, whose agents compile for long (the
toy preset checks the pipeline, not the comparison)."""

CPU_PRESETS = {
    "gridworld": lambda: _cfg("gridworld", lattice_updates=2000, paper_updates=2000, pretrain_env_steps=1_280_000,
                              seeds=3),
    "maze": lambda: _cfg("maze", lattice_updates=600, paper_updates=600, pretrain_env_steps=500_000, seeds=2),
    "fetchpush": lambda: _cfg("fetchpush", lattice_updates=600, paper_updates=600, pretrain_env_steps=250_000,
                              seeds=1, observational_negative_feedback=False),
}
"""``--preset cpu`` per env: sized for about two hours on this project's 2-core CPU. Every goal
space gets the same number of updates and every agent the same env steps (no wall-clock budgets: a loaded
machine changes how long a run takes, not what it computes). GridWorld: 20,000 CRL updates of 64 env steps per
agent and seed; the maze: the paper's 500,000 env steps (7,812 updates of 64); FetchPush: 250,000 (3,906 updates
of 64), a quarter of the paper's 1M, and one seed. With two seeds (``--seeds 2``) its run took 3.1 hours
(``docs/results/fetchpush.md``: its three agents' pretraining 34-36 minutes per seed, their novel rewards 47-48
minutes per seed, the observational agent's 12 adaptations 23-26 minutes of it); the seed-0 share of that run came
to 1.7 hours."""


PRETRAIN_POINTS = 20
"""About how many evaluations (and checkpoints) a pretraining run makes. Every 5 chunks, the maze's observational
agent (391 chunks of 20 updates) took 546 s, evaluating 256 episodes and checkpointing 79 times; with 16
evaluations and 20 checkpoints, the same agent took 394 s, partly beside another job. The last chunk is evaluated
whatever the cadence, with the same key, and evaluation never touches the training: the final success is the
same."""


def pretrain_every(crl: CRLConfig, env_steps: int) -> int:
    """Chunks between a pretraining run's evaluations and checkpoints: every 5, or fewer, so as to make about
    ``PRETRAIN_POINTS`` of each (rounded, not floored: 196 chunks every 10 make 20 points, where every 9 made 22)."""
    chunks = -(-env_steps // (crl.env_steps_per_update * crl.updates_per_chunk))
    return max(5, round(chunks / PRETRAIN_POINTS))


class PaperRun:
    """One env's run of the paper's experiments under ``out`` (see the module docstring)."""

    def __init__(self, config: PaperRunConfig, out: Path, log=print):
        self.config, self.out, self.log = config, Path(out), log
        self.env = envs.make(config.env, num_envs=1)

    # ------------------------------------------------------------------------------------------------ stages
    def run(self, until: str | None = None) -> dict:
        """Every stage not yet finished, up to and including ``until`` (``None``: the last); returns the results of
        the stages up to it."""
        stages = STAGES if until is None else STAGES[: STAGES.index(check_choice("until", until, STAGES)) + 1]
        check_writable(self.out)
        record = config_record(self.config)
        path = self.out / "paper_run.json"
        if path.exists():
            differ = config_differences(read_record(path), self.config)
            if differ:
                raise ValueError(f"{self.out} holds a run of another config (fields differing: {', '.join(differ)});"
                                 " choose another --out")
        write_record(path, record)
        results = {}
        for stage in stages:
            marker = self.out / "stages" / f"{stage}.json"
            if marker.exists():
                self.log(f"[{stage}] finished earlier: kept")
                results[stage] = read_record(marker)
                continue
            start = time.perf_counter()
            self.log(f"[{stage}] ...")
            result = getattr(self, stage)()
            result = {"wall_s": round(time.perf_counter() - start, 1), **(result or {})}
            marker.parent.mkdir(parents=True, exist_ok=True)
            write_record(marker, result)
            self.log(f"[{stage}] done in {result['wall_s']:.0f} s")
            results[stage] = result
        return results

    def goal_models(self) -> dict:
        """Train (or keep, where finished, or resume, where killed after a checkpoint) each learned goal space."""
        out = {}
        for kind in ("lattice", "paper"):
            folder = self.out / "goal_models" / kind
            if (folder / "goal_config.json").exists():
                self.log(f"  {kind}: finished earlier, kept")
                continue
            resume = has_checkpoint(folder / RUN_STATE)  # killed after a checkpoint: continue from it
            if not resume:
                shutil.rmtree(folder, ignore_errors=True)  # killed before its first checkpoint: start again
            train_config = self._goal_train_config(kind, folder)
            _, _, history = train_goal_model(train_config, log=lambda m, k=kind: self.log(f"  {k}: {m}"),
                                             resume=resume)  # fmt: skip
            out[kind] = {"updates": train_config.updates, **history[-1]["diagnostics"]}
        return out

    def _goal_train_config(self, kind: str, folder: Path) -> TrainConfig:
        cfg = self.config
        base = cfg.goal_model or default_config(type(cfg.env).name)
        if kind == "lattice":
            updates, space = cfg.lattice_updates, cfg.lattice
        else:
            updates = cfg.paper_updates
            warmup = int(cfg.paper_warmup_fraction * updates * cfg.paper.env_steps_per_update)
            space = dataclasses.replace(cfg.paper, warmup_env_steps=warmup)
        chunk = min(base.chunk, updates)
        updates = max(chunk, updates // chunk * chunk)
        return dataclasses.replace(base, env=cfg.env, goal_space=space, labels=cfg.labels, updates=updates,
                                   chunk=chunk, eval_every=updates, seed=cfg.seed, out=folder)  # fmt: skip

    def spaces(self) -> dict:
        """``{kind: (space, params)}`` of the trained goal spaces."""
        shape = self.env.spec.obs_shape
        return {kind: load_goal_model(self.out / "goal_models" / kind, shape, flag="goal_models/")
                for kind in ("lattice", "paper")}  # fmt: skip

    def reward_encoding(self) -> dict:
        """The AUC table (and heatmaps) of every reward in every space."""
        cfg = self.config
        spaces = self.spaces()
        obs_space = make_goal_space(ObservationalConfig(), self.env.spec.obs_shape)
        obs_generator = dataclasses.replace(cfg.reward_generator,
                                            negative_feedback=cfg.observational_negative_feedback)  # fmt: skip
        encoders = {
            "lattice": (*spaces["lattice"], RewardEncodingConfig(method="join")),
            "lattice-generator": (*spaces["lattice"], cfg.reward_generator),
            "paper": (*spaces["paper"], cfg.reward_generator),
            "observational": (obs_space, {}, obs_generator),
        }
        table = reward_encoding(self.env, encoders, jax.random.key(cfg.seed + 1), cfg.reward_train, cfg.reward_test,
                                out=self.out / "heatmaps")  # fmt: skip
        summary = {r: {"category": row["category"], "lattice": row["lattice"], "paper": row["paper"],
                       "observational": row["observational"], "labels": cfg.labels}
                   for r, row in table.items()}  # fmt: skip
        write_record(self.out / "reward_encoding.json", summary)
        write_record(self.out / "reward_encoding_all.json", table)
        title = f"{type(cfg.env).name}: reward encoding from diverse data ({cfg.labels} labels)"
        (self.out / "reward_encoding.md").write_text(auc_markdown(table, list(encoders), title))
        self.log((self.out / "reward_encoding.md").read_text())
        return {"means": category_means(table, list(encoders))}

    def agent_specs(self) -> list[tuple[str, str, int]]:
        """``(agent, goals, seed)`` of every pretraining run."""
        names = [(a, "observational" if a == "observational" else "latent_sequence") for a in self.config.agents]
        return [(name, goals, seed) for name, goals in names for seed in range(self.config.seeds)]

    def pretrain(self) -> dict:
        """Pretrain (or keep, or resume) every agent's run."""
        cfg = self.config
        spaces = self.spaces()
        base = cfg.crl or preset(type(cfg.env).name)
        out = {}
        for name, goals, seed in self.agent_specs():
            folder = self.out / "crl" / f"{name}_s{seed}"
            if (folder / "finished.json").exists():
                self.log(f"  {name} seed {seed}: finished earlier, kept")
                continue
            resume = has_checkpoint(folder / "ckpt")
            if not resume:  # killed before its first checkpoint: nothing to resume
                shutil.rmtree(folder, ignore_errors=True)
            space, params = spaces.get(name, (None, None))
            crl = dataclasses.replace(base, env=cfg.env, goals=goals, train_goal_space=False, seed=seed)
            every = pretrain_every(crl, cfg.pretrain_env_steps)
            args = TrainArgs(crl=crl, out=folder, total_env_steps=cfg.pretrain_env_steps,
                             max_wall_s=cfg.pretrain_wall_s, eval_every=every, ckpt_every=every,
                             resume=resume)  # fmt: skip
            self.log(f"  {name} seed {seed}: pretraining ({'resumed' if args.resume else 'new'})")
            curve, _ = train(args, space, verbose=False, goal_params=params)
            write_record(folder / "finished.json", curve[-1])
            out[f"{name}_s{seed}"] = curve[-1]
            self.log(f"  {name} seed {seed}: success {curve[-1]['success']:.3f} after {curve[-1]['env_steps']:,} "
                     f"env steps")  # fmt: skip
        return out

    def novel_rewards(self) -> dict:
        """The novel-reward table of every agent over its pretraining seeds."""
        cfg = self.config
        agents = {}
        for name, _, seed in self.agent_specs():
            agents.setdefault(name, []).append(load_run(self.out / "crl" / f"{name}_s{seed}"))
        novel = dataclasses.replace(cfg.novel)
        title = f"{type(cfg.env).name}: novel rewards ({cfg.seeds} pretraining seed{'s' if cfg.seeds != 1 else ''})"
        result = novel_reward_table(agents, self.out, novel, log=self.log, title=title,
                                    cache=self.out / "novel_rewards_runs")  # a killed stage keeps finished agents
        return {key: result[key] for key in ("groups", "raw_groups", "raw_intervals")}


def main(argv=None) -> dict:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(envs.CONFIGS), default=envs.DEFAULT_ENV)
    parser.add_argument("--preset", default="cpu", choices=("cpu", "paper", "toy"))
    parser.add_argument("--out", type=Path, default=None, help="default: runs/paper/<env>")
    parser.add_argument("--seeds", type=int, default=None, help="pretraining seeds per agent (default: the preset's)")
    parser.add_argument("--goal-updates", type=int, default=None,
                        help="updates of every learned goal space, one number for all (default: the preset's)")
    parser.add_argument("--pretrain-env-steps", type=int, default=None,
                        help="env steps of every agent's pretraining (default: the preset's)")
    parser.add_argument("--camera", choices=("workspace", "crl"), default=None,
                        help="fetchpush only: the image camera (default: the preset's, workspace)")
    parser.add_argument("--layer-norm", action=argparse.BooleanOptionalAction, default=None,
                        help="every agent's networks with (or without) a LayerNorm before each hidden ReLU "
                             "(default: the preset's: with on GridWorld's cpu preset, else without)")
    parser.add_argument("--explore-epsilon", type=float, default=None,
                        help="every agent's probability of a random action in collection (default: the preset's: "
                             "0.7 on GridWorld's cpu preset)")
    parser.add_argument("--until", choices=STAGES, default=None,
                        help="stop after this stage (a later call without it goes on from there)")
    args = parser.parse_args(argv)

    def run():
        config = with_budgets(make_preset(args.env, args.preset), args.seeds, args.goal_updates,
                              args.pretrain_env_steps)
        config = with_agents(with_camera(config, args.camera), args.layer_norm, args.explore_epsilon)
        out = args.out or Path("runs/paper") / args.env
        return PaperRun(config, out).run(until=args.until)

    return run_cli(run)


if __name__ == "__main__":
    main()
