"""Pretrain a CRL agent: ``python -m learn.crl.train --env gridworld [--preset cpu-small|tiny|paper|gpu] [flags]``.

The CLI and the loop around training (``python -m learn.crl.train`` and ``python -m learn.crl`` run :func:`main`
here). The jitted ``update`` (``learn/crl/trainer.py: Trainer``) does the work; this loop around it shows a rich
progress bar (goal success, losses), writes TensorBoard scalars, evaluates goal-reaching success on fresh episodes every
``eval_every`` chunks, saves orbax checkpoints every ``ckpt_every`` chunks and at the end, and writes
``pretrain.json``: ``[{"env_steps", "wall_s", "success"}, ...]``, with ``"abstract_success"`` (reaching random
abstract goals, ``learn.crl.evaluate.make_abstract_evaluate``) where ``--abstract-eval-episodes`` asks for it (by
default in ``latent_abstract`` runs).

``--resume`` continues from the latest checkpoint: the whole ``TrainState`` (PRNG keys included) comes back, and
the evaluation keys and the eval / checkpoint schedule follow the state's update count, so a run killed at any
moment and resumed reaches the same parameters as an uninterrupted one (bit for bit on CPU). Each checkpoint's
metadata holds the config and a SHA-256 of the state's arrays; a checkpoint that cannot be read, fails its
checksum or was written with another config is refused (``learn/checkpoint.py``) before anything in the output
dir is written; so is ``--resume`` into a folder that holds no run, and a new run into one that does.

Any field of the preset's ``CRLConfig`` is a flag of the same name (``--num-envs 64``, ``--repr-dim 64``...), and
the env's config fields go by ``--env.`` (``--env.layout one_room``, ``--env.size 11``); ``--help`` lists them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated

import jax
import tyro
from jax.sharding import NamedSharding, PartitionSpec

import envs
from envs.checks import check_bool, check_float, check_fraction, check_int, check_positive_int, set_field
from learn.checkpoint import open_manager, restore_checkpoint, save_checkpoint
from learn.cli import check_writable, run_cli
from learn.crl.config import PRESET_BUDGETS, PRESET_NAMES, CRLConfig, preset
from learn.crl.evaluate import make_evaluation, random_success
from learn.crl.sharding import make_mesh
from learn.crl.trainer import Trainer, TrainState, env_steps
from learn.distributed import barrier, initialize, is_main, place, to_host
from learn.goals import LatticeConfig, make_goal_space
from learn.goals.base import GoalSpace
from learn.goals.config import CONFIGS as GOAL_CONFIGS
from learn.goals.config import goal_config_from_record, goal_config_record
from learn.goals.train import load_goal_model
from learn.records import config_record, from_record, read_record, write_record


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """The run around the jitted update."""

    crl: Annotated[CRLConfig, tyro.conf.arg(name="")]
    """The agent (its fields are flags without a prefix)."""
    out: Path = Path("runs/crl/gridworld")
    """Output dir: ``config.json``, ``pretrain.json``, ``tb/`` (TensorBoard), ``ckpt/`` (orbax)."""
    total_env_steps: int = 20_000_000
    max_wall_s: float = 600.0
    """Stop after this many seconds of training (0: no limit)."""
    target_success: float = 0.0
    """Stop at the first evaluation reaching this success (0: never)."""
    eval_every: int = 2
    """Evaluate every this many chunks (``updates_per_chunk`` SGD steps each)."""
    eval_episodes: int = 256
    abstract_eval_episodes: int | None = None
    """Episodes of the abstract-goal evaluation at each evaluation (random regions of diverse states, the join of
    their goals; ``learn.crl.evaluate.make_abstract_evaluate``), logged as ``abstract_success``; ``None``:
    ``eval_episodes`` in ``latent_abstract`` runs, none otherwise; 0: none."""
    ckpt_every: int = 20
    """Checkpoint every this many chunks (and at the end)."""
    resume: bool = False
    """Continue from the latest checkpoint in ``out`` (and its ``pretrain.json``)."""
    goal_model: Path | None = None
    """Latent goals: the folder of a goal model trained by ``python -m learn.goals.train`` (its
    ``goal_config.json`` and ``checkpoint``), the goal space to start from; without it a fresh default (lattice)
    goal space is made. It trains on with the agent unless ``--no-train-goal-space``."""
    devices: int = 0
    """Data-parallel over this many devices (``learn.crl.sharding``; 0: all that jax sees, e.g. 2 with
    ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, or every host's with ``--coordinator``; 1: the
    single-device program)."""
    coordinator: str | None = None
    """Multi-process (multi-host) run: ``HOST:PORT`` of process 0, where every process joins the run
    (``jax.distributed.initialize``; on one machine ``localhost:PORT``). Every process runs the same command with
    its own ``--process-id``; process 0 writes the output folder (a folder every process can read)."""
    num_processes: int = 1
    process_id: int = 0

    def __post_init__(self):
        for name in ("total_env_steps", "eval_every", "eval_episodes", "ckpt_every"):
            set_field(self, name, check_positive_int(name, getattr(self, name)))
        if self.abstract_eval_episodes is not None:
            episodes = check_int("abstract_eval_episodes", self.abstract_eval_episodes, 0)
            set_field(self, "abstract_eval_episodes", episodes)
        set_field(self, "max_wall_s", check_float("max_wall_s", self.max_wall_s, 0.0))
        set_field(self, "target_success", check_fraction("target_success", self.target_success))
        set_field(self, "resume", check_bool("resume", self.resume))
        set_field(self, "devices", check_int("devices", self.devices, 0))
        set_field(self, "num_processes", check_positive_int("num_processes", self.num_processes))
        set_field(self, "process_id", check_int("process_id", self.process_id, 0, self.num_processes - 1))
        if self.num_processes > 1 and not self.coordinator:
            raise ValueError("--num-processes above 1 needs --coordinator HOST:PORT (process 0's address)")
        set_field(self, "out", Path(self.out))
        if self.goal_model is not None:
            set_field(self, "goal_model", Path(self.goal_model))


def make_goal_space_for(args: TrainArgs) -> tuple[GoalSpace | None, object]:
    """The run's goal space and its starting parameters: ``(None, None)`` for observational goals, the
    ``--goal-model`` one, or a fresh default lattice (parameters ``None``: ``init`` draws them)."""
    cfg = args.crl
    if cfg.goals == "observational":
        if args.goal_model is not None:
            raise ValueError("--goal-model needs latent goals (--goals latent_single, latent_sequence or "
                             "latent_abstract)")
        return None, None
    obs_shape = envs.make(cfg.env, num_envs=1).spec.obs_shape
    if args.goal_model is not None:
        return load_goal_model(args.goal_model, obs_shape)
    return make_goal_space(LatticeConfig(), obs_shape), None


def crl_record(record: dict) -> dict:
    """A saved CRL config record as this version writes it (fields added since at their defaults); the record
    itself where it is no CRL config."""
    try:
        return config_record(from_record(CRLConfig, record))
    except (TypeError, ValueError):
        return record


def read_run_config(out: Path) -> tuple[CRLConfig, GoalSpace | None]:
    """The config and the goal space (``None``: observational goals) of a run written by :func:`train` in ``out``."""
    out = Path(out)
    if not (out / "config.json").is_file():
        raise ValueError(f"{out} holds no CRL run (no config.json)")
    try:
        cfg = from_record(CRLConfig, read_record(out / "config.json"))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{out / 'config.json'} does not describe a CRL run of this version: {e}") from e
    goal_space = None
    if (out / "goal_config.json").is_file():
        record = read_record(out / "goal_config.json")
        goal_space = make_goal_space(goal_config_from_record(record), envs.make(cfg.env, 1).spec.obs_shape)
    return cfg, goal_space


def load_run(out: Path, step: int | None = None) -> tuple[CRLConfig, GoalSpace | None, TrainState]:
    """``(config, goal_space, state)`` of a run written by :func:`train` in ``out`` (its latest checkpoint, or
    ``step``), e.g. to evaluate a pretrained agent on novel rewards (``Trainer(config, goal_space).agent(state)``)."""
    out = Path(out).resolve()
    cfg, goal_space = read_run_config(out)
    trainer = Trainer(cfg, goal_space)
    manager = open_manager(out / "ckpt", read_only=True)
    try:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise ValueError(f"{out / 'ckpt'} holds no checkpoint")
        like = jax.eval_shape(trainer.init, jax.random.key(cfg.seed))
        state, _ = restore_checkpoint(manager, step, like, config_record(cfg), normalise=crl_record)
    finally:
        manager.close()
    return cfg, goal_space, state


def train(args: TrainArgs, goal_space: GoalSpace | None = None, verbose: bool = True,
          goal_params=None) -> tuple[list[dict], TrainState]:  # fmt: skip
    """Run pretraining as configured; returns the success curve (also written to ``out/pretrain.json``) and the
    final train state (parameters of the agent and the goal space). ``goal_space`` / ``goal_params``: for latent
    goals (see :func:`make_goal_space_for`)."""
    cfg = args.crl
    out = args.out.resolve()
    record = config_record(cfg)
    # Every check that can refuse comes before anything is written (config.json, tb/, pretrain.json, ckpt/).
    if args.resume and not (out / "ckpt").is_dir():
        raise ValueError(f"--resume: {out} holds no run to resume (no ckpt/ folder with a checkpoint); drop --resume "
                         "to start one there")
    if not args.resume and any((out / name).exists() for name in ("ckpt", "pretrain.json", "config.json")):
        raise ValueError(f"{out} already holds a run: pass --resume to continue it, or choose another --out; nothing "
                         "was overwritten")
    mesh = make_mesh(args.devices)  # refuses a device count jax does not have, before any folder is made
    check_writable(out)
    trainer = Trainer(cfg, goal_space, goal_params, mesh=mesh)
    init, update = trainer.make_init(), trainer.make_update()
    abstract_episodes = args.abstract_eval_episodes
    if abstract_episodes is None:
        abstract_episodes = args.eval_episodes if cfg.goals == "latent_abstract" else 0
    evaluate = make_evaluation(trainer, args.eval_episodes, abstract_episodes)
    key = jax.random.key(cfg.seed)
    several = jax.process_count() > 1  # each process holds its devices' part of the state
    if several:
        key = place(key, NamedSharding(mesh, PartitionSpec()))
    manager = open_manager(out / "ckpt")
    curve: list[dict] = []
    wall_offset = 0.0
    try:
        latest = manager.latest_step()
        if args.resume:
            if latest is None:
                raise ValueError(f"--resume: {out / 'ckpt'} holds no checkpoint; drop --resume to start a run there")
            state, meta = restore_checkpoint(manager, latest, jax.eval_shape(init, key), record,
                                             normalise=crl_record)  # fmt: skip
            if several:
                state = place(state, trainer.shardings())
            wall_offset = float(meta["wall_s"])
            curve = list(meta["curve"])
            if verbose and is_main():
                print(f"resumed from update {latest} ({env_steps(cfg, state.updates):,} env steps, "
                      f"{wall_offset:.0f} s)")  # fmt: skip
        else:
            state = init(key)
    except ValueError:
        manager.close()
        raise
    barrier("c2a-train-checked")  # every process has checked the folder before process 0 writes into it
    if is_main():
        write_record(out / "config.json", record)
        if goal_space is not None and isinstance(goal_space.config, tuple(GOAL_CONFIGS.values())):
            write_record(out / "goal_config.json", goal_config_record(goal_space.config))
    return _loop(args, trainer, update, evaluate, state, manager, curve, wall_offset, verbose)


def _loop(args: TrainArgs, trainer: Trainer, update, evaluate, state: TrainState, manager, curve: list[dict],
          wall_offset: float, verbose: bool):  # fmt: skip
    """The training loop of :func:`train`: update, log, evaluate, checkpoint until a budget is spent."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from tensorboardX import SummaryWriter

    cfg, out = args.crl, args.out.resolve()
    record = config_record(cfg)
    main = is_main()  # the process that writes files and prints (every process trains, saves and evaluates)
    verbose = verbose and main
    writer = SummaryWriter(str(out / "tb")) if main else None
    # The evaluation key of chunk c is fold_in(eval_root, c): a resumed run evaluates as the uninterrupted one.
    eval_root = jax.random.key(cfg.seed + 1)
    start = time.perf_counter() - wall_offset

    def save(state: TrainState) -> None:
        save_checkpoint(manager, int(state.updates), state, record, time.perf_counter() - start, curve)
        if main:
            write_record(out / "pretrain.json", curve)

    if verbose:
        print(f"training on {trainer.dp.size} device(s) of {jax.process_count()} process(es)", flush=True)
        print(f"random-policy success: {random_success(cfg):.3f}")
    columns = [TextColumn("[bold]CRL"), BarColumn(), TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
               TimeElapsedColumn(), TextColumn("{task.fields[info]}")]
    with Progress(*columns, disable=not (verbose and sys.stdout.isatty())) as progress:
        task = progress.add_task("train", total=args.total_env_steps, completed=env_steps(cfg, state.updates),
                                 info="")  # fmt: skip
        # A resumed run that had already reached its budget trains no further.
        while env_steps(cfg, state.updates) < args.total_env_steps:
            state, metrics = update(state)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            chunk = int(metrics["updates"]) // cfg.updates_per_chunk  # from the state: the same after a resume
            steps = env_steps(cfg, metrics["updates"])
            wall = time.perf_counter() - start
            train_success = metrics["successes"] / max(metrics["episodes"], 1.0)
            if writer:
                for name, value in metrics.items():
                    writer.add_scalar(f"train/{name}", value, steps)
                writer.add_scalar("train/success", train_success, steps)
            done = steps >= args.total_env_steps or (args.max_wall_s and wall >= args.max_wall_s)
            if chunk % args.eval_every == 0 or done:
                params, goal_params = to_host((state.params, state.goal_params))  # evaluated on each host alone
                scores = evaluate(params, goal_params, jax.random.fold_in(eval_root, chunk))
                scores = {name: float(value) for name, value in jax.device_get(scores).items()}
                success = scores["success"]
                wall = time.perf_counter() - start
                point = {"env_steps": steps, "wall_s": round(wall, 2), **scores}
                curve.append(point)
                if main:
                    for name, value in scores.items():
                        writer.add_scalar(f"eval/{name}", value, steps)
                    write_record(out / "pretrain.json", curve)
                if verbose and not sys.stdout.isatty():
                    extra = "".join(f" {name}={value:.3f}" for name, value in scores.items() if name != "success")
                    print(f"env_steps={steps} wall_s={wall:.1f} success={success:.3f}{extra} "
                          f"critic={metrics['critic_loss']:.3f} actor={metrics['actor_loss']:.3f}", flush=True)
                if args.target_success and success >= args.target_success:
                    done = True
            last = curve[-1]["success"] if curve else float("nan")
            progress.update(task, completed=steps, info=(
                f"success {last:.2f} (train {train_success:.2f})  critic {metrics['critic_loss']:.3f}  "
                f"actor {metrics['actor_loss']:.3f}  acc {metrics['critic_accuracy']:.2f}"))
            if chunk % args.ckpt_every == 0 or done:
                save(state)
            if done:
                break
    if writer:
        writer.close()
    manager.close()
    return curve, state


def parse(argv: list[str] | None = None) -> TrainArgs:
    """``--env`` and ``--preset`` pick the default config; every other flag overrides a field of it."""
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--env", choices=sorted(envs.CONFIGS), default=envs.DEFAULT_ENV)
    pre.add_argument("--preset", default="cpu-small")
    known, rest = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    if known.preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset {known.preset!r}; valid: {', '.join(PRESET_NAMES)}")
    default = TrainArgs(crl=preset(known.env, known.preset), out=Path("runs/crl") / known.env,
                        **PRESET_BUDGETS[known.preset])  # fmt: skip
    return tyro.cli(TrainArgs, default=default, args=rest, description=__doc__)


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI entry point."""

    def run():
        args = parse(argv)
        if args.coordinator:  # before anything touches jax's devices
            initialize(args.coordinator, args.num_processes, args.process_id)
        goal_space, goal_params = make_goal_space_for(args)
        return train(args, goal_space, goal_params=goal_params)[0]

    return run_cli(run)


if __name__ == "__main__":
    main()
