"""Pretrain a CRL agent: ``python -m learn.crl.train --env gridworld [--preset cpu-small|tiny|paper|gpu] [flags]``.

The jitted ``update`` (``agent.make_train``) does the work; this loop around it shows a rich progress bar
(goal success, losses), writes TensorBoard scalars, evaluates goal-reaching success on fresh episodes every
``eval_every`` chunks, saves orbax checkpoints every ``ckpt_every`` chunks and at the end, and writes
``pretrain.json``: ``[{"env_steps", "wall_s", "success"}, ...]``.

``--resume`` continues from the latest checkpoint: the whole ``TrainState`` (PRNG keys included) comes back, and
the evaluation keys and the eval / checkpoint schedule follow the state's update count, so a run killed at any
moment and resumed reaches the same parameters as an uninterrupted one (bit for bit on CPU). Each checkpoint's
metadata holds the config and a SHA-256 of the state's arrays; a checkpoint that cannot be read, fails its
checksum or was written with another config is refused (``ValueError`` naming its path) before anything in the
output dir is written. Orbax commits a checkpoint by an atomic rename: a run killed while saving leaves the
previous checkpoint as the latest.

Any field of the preset's ``CRLConfig`` can be overridden by a flag of the same name (``--num-envs 64``,
``--repr-dim 64``...), and fields of the env's config by the env's prefix (``--gridworld.layout one_room``,
``--maze.size 11``); ``--help`` lists them.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time
import typing
from pathlib import Path
from typing import Annotated

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import tyro
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from tensorboardX import SummaryWriter

from learn.crl.agent import TrainState, make_evaluate, make_train, random_success
from learn.crl.config import PRESET_BUDGETS, PRESETS, CRLConfig
from learn.crl.sharding import make_mesh
from learn.goal_space import GoalSpace


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """The run around the jitted update."""

    crl: Annotated[CRLConfig, tyro.conf.arg(name="")]
    """The agent (its fields are flags without a prefix)."""
    out: Path = Path("runs/crl/gridworld")
    """Output dir: ``pretrain.json``, ``tb/`` (TensorBoard), ``ckpt/`` (orbax)."""
    total_env_steps: int = 20_000_000
    max_wall_s: float = 600.0
    """Stop after this many seconds of training (0: no limit)."""
    target_success: float = 0.0
    """Stop at the first evaluation reaching this success (0: never)."""
    eval_every: int = 2
    """Evaluate every this many chunks (``updates_per_chunk`` SGD steps each)."""
    eval_episodes: int = 256
    ckpt_every: int = 20
    """Checkpoint every this many chunks (and at the end)."""
    resume: bool = False
    """Continue from the latest checkpoint in ``out`` (and its ``pretrain.json``)."""
    goal_model: Path | None = None
    """Latent goals: the folder of a goal model trained by ``python -m learn.energy.train`` (its
    ``goal_config.json`` and ``checkpoint``), the goal space to start from; without it a fresh default
    (lattice) goal space is made. It trains on with the agent unless ``--no-train-goal-space``."""
    devices: int = 0
    """Data-parallel over this many devices (``learn.crl.sharding``; 0: all that jax sees, e.g. 2 with
    ``XLA_FLAGS=--xla_force_host_platform_device_count=2``; 1: the single-device program)."""

    def __post_init__(self):
        for name in ("total_env_steps", "eval_every", "eval_episodes", "ckpt_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.max_wall_s < 0 or not 0.0 <= self.target_success <= 1.0:
            raise ValueError("max_wall_s must be >= 0 and target_success in [0, 1]")


def _is_key(x) -> bool:
    """Whether the leaf ``x`` (an array or a ``ShapeDtypeStruct``) holds typed PRNG keys."""
    return jax.dtypes.issubdtype(getattr(x, "dtype", None), jax.dtypes.prng_key)


def state_to_tree(state: TrainState) -> dict:
    """A flat ``{"00000": array}`` dict of the state's leaves (PRNG keys as their raw data) for orbax."""
    leaves = jax.tree.leaves(state)
    return {f"{i:05d}": np.asarray(jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves)}


def tree_template(like: TrainState) -> dict:
    """Zero numpy arrays of the shapes and dtypes :func:`state_to_tree` gives for ``like`` (arrays or
    ``ShapeDtypeStruct`` leaves, e.g. from ``jax.eval_shape``): the restore target of a checkpoint."""
    out = {}
    for i, x in enumerate(jax.tree.leaves(like)):
        raw = jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x
        out[f"{i:05d}"] = np.zeros(raw.shape, raw.dtype)
    return out


def tree_to_state(tree: dict, like: TrainState) -> TrainState:
    """Inverse of :func:`state_to_tree`, with the structure (and key types) of ``like`` (arrays or
    ``ShapeDtypeStruct`` leaves). Raises ``ValueError`` when the leaves' number, shapes or dtypes differ."""
    leaves, treedef = jax.tree.flatten(like)
    if len(tree) != len(leaves):
        raise ValueError(f"checkpoint has {len(tree)} leaves, the state {len(leaves)}: different config?")
    template = tree_template(like)
    out = []
    for i, ref in enumerate(leaves):
        name = f"{i:05d}"
        value = np.asarray(tree[name])
        if value.shape != template[name].shape or value.dtype != template[name].dtype:
            raise ValueError(f"checkpoint leaf {name} is {value.dtype}{list(value.shape)}, the state's "
                             f"{template[name].dtype}{list(template[name].shape)}: different config?")
        value = jnp.asarray(value)
        if _is_key(ref):
            value = jax.random.wrap_key_data(value)
            if value.dtype != ref.dtype:
                raise ValueError(f"checkpoint leaf {name} holds {value.dtype} keys, the state {ref.dtype}")
        out.append(value)
    return jax.tree.unflatten(treedef, out)


def tree_digest(tree: dict) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of a :func:`state_to_tree` dict (saved with each
    checkpoint, checked on restore: a damaged file that still reads is caught)."""
    digest = hashlib.sha256()
    for name in sorted(tree):
        value = np.ascontiguousarray(tree[name])
        digest.update(f"{name}:{value.dtype.str}:{value.shape};".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def config_record(cfg: CRLConfig) -> dict:
    """The config as the JSON-able dict that ``config.json`` and each checkpoint's metadata hold."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def _differences(saved, current, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two :func:`config_record` dicts differ."""
    if not (isinstance(saved, dict) and isinstance(current, dict)):
        return [] if saved == current else [prefix or "config"]
    out = []
    for k in sorted(set(saved) | set(current)):
        name = f"{prefix}.{k}" if prefix else k
        if k not in saved or k not in current:
            out.append(name)
        else:
            out.extend(_differences(saved[k], current[k], name))
    return out


def save_checkpoint(manager: ocp.CheckpointManager, state: TrainState, cfg: CRLConfig, wall_s: float,
                    curve: list[dict]) -> None:
    """Save ``state`` as checkpoint ``state.updates`` with its metadata: ``wall_s``, ``curve``, the config
    (:func:`config_record`) and the SHA-256 of the state's arrays (:func:`tree_digest`). Orbax writes it into a
    temporary dir and commits it by renaming: a save interrupted at any point leaves the previous checkpoints."""
    tree = state_to_tree(state)
    meta = {"wall_s": wall_s, "curve": curve, "config": config_record(cfg), "sha256": tree_digest(tree)}
    manager.save(int(state.updates), args=ocp.args.Composite(state=ocp.args.StandardSave(tree),
                                                           meta=ocp.args.JsonSave(meta)), force=True)


def restore_checkpoint(manager: ocp.CheckpointManager, step: int, like: TrainState,
                       cfg: CRLConfig) -> tuple[TrainState, dict]:
    """The train state and metadata (``wall_s``, ``curve``, ``config``, ``sha256``) of checkpoint ``step``.

    ``like`` gives the state's structure (``jax.eval_shape`` of ``init`` is enough). Raises ``ValueError``
    naming the checkpoint's path when it cannot be read (a file truncated or missing), when its arrays do not
    match the checksum saved with them, or when it was written with another config; nothing is changed on disk.
    """
    path = Path(manager.directory) / str(step)
    earlier = sorted(s for s in manager.all_steps() if s < step)
    hint = "nothing was changed; " + (f"delete {path} to resume from update {earlier[-1]}, or " if earlier else "")
    hint += "choose another --out"
    unreadable = f"checkpoint {path} cannot be read (truncated, or a file of it is missing)"
    try:  # the metadata first: a foreign config is named as such, whatever its arrays' shapes
        meta = manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
    except Exception as e:  # orbax / tensorstore raise many types for a damaged checkpoint
        raise ValueError(f"{unreadable}: {type(e).__name__}: {str(e)[:300]}; {hint}") from e
    if not isinstance(meta, dict) or not {"config", "sha256", "wall_s", "curve"} <= set(meta):
        raise ValueError(f"checkpoint {path} has no complete metadata (its meta/ is missing or was written by an "
                         f"older version); {hint}")
    differ = _differences(meta["config"], config_record(cfg))
    if differ:
        raise ValueError(f"checkpoint {path} is from another config (fields differing: {', '.join(differ)}); "
                         f"{hint}")
    try:
        restored = manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(tree_template(like))))
    except Exception as e:
        raise ValueError(f"{unreadable}: {type(e).__name__}: {str(e)[:300]}; {hint}") from e
    tree = dict(restored.state)
    if tree_digest(tree) != meta["sha256"]:
        raise ValueError(f"checkpoint {path} is corrupt: its arrays do not match the checksum saved with them; "
                         f"{hint}")
    try:
        state = tree_to_state(tree, like)
    except ValueError as e:
        raise ValueError(f"checkpoint {path}: {e}; {hint}") from e
    if int(state.updates) != step:
        raise ValueError(f"checkpoint {path} holds update {int(state.updates)}, not {step}; {hint}")
    return state, meta


def dataclass_from_record(cls, record: dict):
    """Rebuild a (nested) config dataclass from its ``dataclasses.asdict`` JSON record (lists become tuples)."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in record:
            continue
        value, kind = record[f.name], typing.get_origin(hints[f.name]) or hints[f.name]
        if kind is typing.Annotated:
            kind = typing.get_args(hints[f.name])[0]
        if dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = dataclass_from_record(kind, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def read_goal_space(config_file: Path, obs_shape: tuple[int, ...]):
    """The goal space described by a ``goal_config.json`` (written by ``learn.energy.train`` and by :func:`train`)."""
    from learn.energy import GoalModelConfig, make_goal_space

    config = dataclass_from_record(GoalModelConfig, json.loads(Path(config_file).read_text()))
    return make_goal_space(config, obs_shape)


def load_goal_model(folder: Path, obs_shape: tuple[int, ...]):
    """``(space, params)`` of a goal model saved by ``python -m learn.energy.train`` in ``folder``."""
    from learn.energy.train import load_params

    folder = Path(folder)
    if not (folder / "goal_config.json").is_file() or not (folder / "checkpoint").exists():
        raise ValueError(f"{folder} holds no goal model (goal_config.json and checkpoint/ from learn.energy.train)")
    space = read_goal_space(folder / "goal_config.json", obs_shape)
    return space, load_params(folder / "checkpoint", space.init(jax.random.key(0)))


def make_goal_space_for(args: TrainArgs):
    """The run's goal space and its starting parameters: ``(None, None)`` for observational goals, the
    ``--goal-model`` one, or a fresh default lattice (parameters ``None``: ``init`` draws them)."""
    cfg = args.crl
    if cfg.goals == "observational":
        if args.goal_model is not None:
            raise ValueError('--goal-model needs latent goals (--goals latent_single or latent_sequence)')
        return None, None
    from learn.crl.agent import make_env
    from learn.energy import GoalModelConfig, make_goal_space

    obs_shape = make_env(cfg, 1).spec.obs_shape
    if args.goal_model is not None:
        return load_goal_model(args.goal_model, obs_shape)
    return make_goal_space(GoalModelConfig(), obs_shape), None


def load_run(out: Path, step: int | None = None):
    """``(config, goal_space, state)`` of a run written by :func:`train` in ``out`` (its latest checkpoint, or
    ``step``), e.g. to evaluate a pretrained agent on novel rewards."""
    out = Path(out).resolve()
    if not (out / "config.json").is_file():
        raise ValueError(f"{out} holds no CRL run (no config.json)")
    cfg = dataclass_from_record(CRLConfig, json.loads((out / "config.json").read_text()))
    goal_space = None
    if (out / "goal_config.json").is_file():
        from learn.crl.agent import make_env

        goal_space = read_goal_space(out / "goal_config.json", make_env(cfg, 1).spec.obs_shape)
    init, _ = make_train(cfg, goal_space)
    manager = ocp.CheckpointManager(out / "ckpt", options=ocp.CheckpointManagerOptions(read_only=True))
    try:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise ValueError(f"{out / 'ckpt'} holds no checkpoint")
        state, _ = restore_checkpoint(manager, step, jax.eval_shape(init, jax.random.key(cfg.seed)), cfg)
    finally:
        manager.close()
    return cfg, goal_space, state


def train(
    args: TrainArgs, goal_space: GoalSpace | None = None, verbose: bool = True, goal_params=None
) -> tuple[list[dict], TrainState]:
    """Run pretraining as configured; returns the success curve (also written to ``out/pretrain.json``) and the
    final train state (parameters of the agent and the goal space). ``goal_space`` / ``goal_params``: for latent
    goals (see :func:`make_goal_space_for`)."""
    cfg = args.crl
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    init, update = make_train(cfg, goal_space, goal_params, mesh=make_mesh(args.devices))
    evaluate = make_evaluate(cfg, goal_space, args.eval_episodes)
    key = jax.random.key(cfg.seed)
    manager = ocp.CheckpointManager(
        out / "ckpt", options=ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
    )
    curve: list[dict] = []
    wall_offset = 0.0
    # Every check that can refuse comes before anything is written (config.json, tb/, pretrain.json, ckpt/).
    latest = manager.latest_step()
    try:
        if not args.resume and latest is not None:
            raise ValueError(f"{out / 'ckpt'} already holds a run (update {latest}): pass --resume to continue "
                             "it, or choose another --out; nothing was overwritten")
        if args.resume and latest is not None:
            state, meta = restore_checkpoint(manager, latest, jax.eval_shape(init, key), cfg)
            wall_offset = float(meta["wall_s"])
            curve = list(meta["curve"])
            if verbose:
                print(f"resumed from update {latest} ({int(state.env_steps)} env steps, {wall_offset:.0f} s)")
        else:
            state = init(key)
    except ValueError:
        manager.close()
        raise
    (out / "config.json").write_text(json.dumps(config_record(cfg), indent=1))
    if goal_space is not None and hasattr(goal_space, "config"):
        (out / "goal_config.json").write_text(json.dumps(dataclasses.asdict(goal_space.config), indent=1))
    writer = SummaryWriter(str(out / "tb"))
    # The evaluation key of chunk c is fold_in(eval_root, c): a resumed run evaluates as the uninterrupted one.
    eval_root = jax.random.key(cfg.seed + 1)
    start = time.perf_counter() - wall_offset

    def save(state: TrainState) -> None:
        save_checkpoint(manager, state, cfg, time.perf_counter() - start, curve)
        (out / "pretrain.json").write_text(json.dumps(curve, indent=1))

    if verbose:
        print(f"random-policy success: {random_success(cfg):.3f}")
    columns = [TextColumn("[bold]CRL"), BarColumn(), TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
               TimeElapsedColumn(), TextColumn("{task.fields[info]}")]
    with Progress(*columns, disable=not (verbose and sys.stdout.isatty())) as progress:
        task = progress.add_task("train", total=args.total_env_steps, completed=int(state.env_steps), info="")
        # A resumed run that had already reached its budget trains no further.
        while int(state.env_steps) < args.total_env_steps:
            state, metrics = update(state)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            chunk = int(metrics["updates"]) // cfg.updates_per_chunk  # from the state: the same after a resume
            env_steps = int(metrics["env_steps"])
            wall = time.perf_counter() - start
            train_success = metrics["successes"] / max(metrics["episodes"], 1.0)
            for name, value in metrics.items():
                writer.add_scalar(f"train/{name}", value, env_steps)
            writer.add_scalar("train/success", train_success, env_steps)
            done = env_steps >= args.total_env_steps or (args.max_wall_s and wall >= args.max_wall_s)
            if chunk % args.eval_every == 0 or done:
                success = float(evaluate(state.params, state.goal_params, jax.random.fold_in(eval_root, chunk)))
                wall = time.perf_counter() - start
                curve.append({"env_steps": env_steps, "wall_s": round(wall, 2), "success": success})
                writer.add_scalar("eval/success", success, env_steps)
                (out / "pretrain.json").write_text(json.dumps(curve, indent=1))
                if verbose and not sys.stdout.isatty():
                    print(f"env_steps={env_steps} wall_s={wall:.1f} success={success:.3f} "
                          f"critic={metrics['critic_loss']:.3f} actor={metrics['actor_loss']:.3f}", flush=True)
                if args.target_success and success >= args.target_success:
                    done = True
            last = curve[-1]["success"] if curve else float("nan")
            progress.update(task, completed=env_steps, info=(
                f"success {last:.2f} (train {train_success:.2f})  critic {metrics['critic_loss']:.3f}  "
                f"actor {metrics['actor_loss']:.3f}  acc {metrics['critic_accuracy']:.2f}"))
            if chunk % args.ckpt_every == 0 or done:
                save(state)
            if done:
                break
    writer.close()
    manager.close()
    return curve, state


def parse(argv: list[str] | None = None) -> TrainArgs:
    """``--env`` and ``--preset`` pick the default config; every other flag overrides a field of it."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", choices=sorted(PRESETS), default="gridworld")
    pre.add_argument("--preset", default="cpu-small")
    known, rest = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    presets = PRESETS[known.env]
    if known.preset not in presets:
        raise SystemExit(f"unknown preset {known.preset!r} for {known.env}; valid: {', '.join(presets)}")
    default = TrainArgs(crl=presets[known.preset], out=Path("runs/crl") / known.env, **PRESET_BUDGETS[known.preset])
    return tyro.cli(TrainArgs, default=default, args=rest,
                    description=__doc__)


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI entry point."""
    args = parse(argv)
    goal_space, goal_params = make_goal_space_for(args)
    return train(args, goal_space, goal_params=goal_params)[0]


if __name__ == "__main__":
    main()
