"""Pretrain a CRL agent: ``python -m learn.crl.train --env gridworld [--preset default|tiny|paper] [flags]``.

The jitted ``update`` (``agent.make_train``) does the work; this loop around it shows a rich progress bar
(goal success, losses), writes TensorBoard scalars, evaluates goal-reaching success on fresh episodes every
``eval_every`` chunks, saves orbax checkpoints every ``ckpt_every`` chunks and at the end (``--resume``
continues from the latest), and writes ``pretrain.json``: ``[{"env_steps", "wall_s", "success"}, ...]``.

Any field of the preset's ``CRLConfig`` can be overridden by a flag of the same name (``--num-envs 64``,
``--layout one_room``, ``--repr-dim 64``...; ``--help`` lists them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import tyro
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from tensorboardX import SummaryWriter

from learn.crl.agent import TrainState, make_evaluate, make_train, random_success
from learn.crl.config import PRESETS, CRLConfig
from learn.goal_space import GoalSpace


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """The run around the jitted update."""

    crl: CRLConfig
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

    def __post_init__(self):
        for name in ("total_env_steps", "eval_every", "eval_episodes", "ckpt_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.max_wall_s < 0 or not 0.0 <= self.target_success <= 1.0:
            raise ValueError("max_wall_s must be >= 0 and target_success in [0, 1]")


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def state_to_tree(state: TrainState) -> dict:
    """A flat ``{"00000": array}`` dict of the state's leaves (PRNG keys as their raw data) for orbax."""
    leaves = jax.tree.leaves(state)
    return {f"{i:05d}": np.asarray(jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves)}


def tree_to_state(tree: dict, like: TrainState) -> TrainState:
    """Inverse of :func:`state_to_tree`, with the structure (and key types) of ``like``."""
    leaves, treedef = jax.tree.flatten(like)
    if len(tree) != len(leaves):
        raise ValueError(f"checkpoint has {len(tree)} leaves, the state {len(leaves)}: different config?")
    out = []
    for i, ref in enumerate(leaves):
        value = jnp.asarray(tree[f"{i:05d}"])
        out.append(jax.random.wrap_key_data(value) if _is_key(ref) else value.astype(ref.dtype))
    return jax.tree.unflatten(treedef, out)


def train(
    args: TrainArgs, goal_space: GoalSpace | None = None, verbose: bool = True, goal_params=None
) -> tuple[list[dict], TrainState]:
    """Run pretraining as configured; returns the success curve (also written to ``out/pretrain.json``) and the
    final train state (parameters of the agent and the goal space)."""
    cfg = args.crl
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1, default=str))
    init, update = make_train(cfg, goal_space, goal_params)
    evaluate = make_evaluate(cfg, goal_space, args.eval_episodes)
    state = init(jax.random.key(cfg.seed))
    manager = ocp.CheckpointManager(
        out / "ckpt", options=ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
    )
    curve: list[dict] = []
    wall_offset = 0.0
    if not args.resume and manager.latest_step() is not None:
        manager.close()
        raise ValueError(f"{out / 'ckpt'} already holds a run (update {manager.latest_step()}): pass --resume to "
                         "continue it, or choose another --out; nothing was overwritten")
    if args.resume and manager.latest_step() is not None:
        step = manager.latest_step()
        restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(state_to_tree(state)),
                                                                 meta=ocp.args.JsonRestore()))
        state = tree_to_state(restored.state, state)
        wall_offset = float(restored.meta["wall_s"])
        curve = list(restored.meta["curve"])
        if verbose:
            print(f"resumed from update {step} ({int(state.env_steps)} env steps, {wall_offset:.0f} s)")
    writer = SummaryWriter(str(out / "tb"))
    eval_key = jax.random.key(cfg.seed + 1)
    start = time.perf_counter() - wall_offset

    def save(state: TrainState) -> None:
        meta = {"wall_s": time.perf_counter() - start, "curve": curve}
        manager.save(int(state.updates), args=ocp.args.Composite(state=ocp.args.StandardSave(state_to_tree(state)),
                                                               meta=ocp.args.JsonSave(meta)), force=True)
        (out / "pretrain.json").write_text(json.dumps(curve, indent=1))

    if verbose:
        print(f"random-policy success: {random_success(cfg):.3f}")
    columns = [TextColumn("[bold]CRL"), BarColumn(), TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
               TimeElapsedColumn(), TextColumn("{task.fields[info]}")]
    chunk = 0
    with Progress(*columns, disable=not (verbose and sys.stdout.isatty())) as progress:
        task = progress.add_task("train", total=args.total_env_steps, completed=int(state.env_steps), info="")
        while True:
            state, metrics = update(state)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            chunk += 1
            env_steps = int(metrics["env_steps"])
            wall = time.perf_counter() - start
            train_success = metrics["successes"] / max(metrics["episodes"], 1.0)
            for name, value in metrics.items():
                writer.add_scalar(f"train/{name}", value, env_steps)
            writer.add_scalar("train/success", train_success, env_steps)
            done = env_steps >= args.total_env_steps or (args.max_wall_s and wall >= args.max_wall_s)
            if chunk % args.eval_every == 0 or done:
                eval_key, key = jax.random.split(eval_key)
                success = float(evaluate(state.params, state.goal_params, key))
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
    pre.add_argument("--preset", default="default")
    known, rest = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    presets = PRESETS[known.env]
    if known.preset not in presets:
        raise SystemExit(f"unknown preset {known.preset!r} for {known.env}; valid: {', '.join(presets)}")
    default = TrainArgs(crl=presets[known.preset], out=Path("runs/crl") / known.env)
    return tyro.cli(TrainArgs, default=default, args=rest, config=(tyro.conf.OmitArgPrefixes,),
                    description=__doc__)


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI entry point."""
    return train(parse(argv))[0]


if __name__ == "__main__":
    main()
