"""One goal space's learning curve, with reward encoding at every point: ``python -m eval.goal_curve
[--env gridworld] [--goal-space paper] [--updates 6400] [--every 800] [--out runs/goal_curve/<env>_<space>]
[--resume] [-- TRAIN FLAGS]``.

Trains the space on an env's diverse data (``learn.goals.train``'s default data for the env, content labels, the
env config of ``eval.paper``'s runs: GridWorld's long-range LiDAR, FetchPush's workspace camera) and at every
``--every`` updates records its diagnostics (distinct codes, held-out pair accuracy per pair kind) and its
reward-encoding AUC (every reward encoded from diverse states by the paper's generator, or by the lattice's exact
join, scored on held-out states; category means) in ``curve.json``, drawn in ``curve.png``. The defaults take
the paper's space through its whole warm-up (50,000 env steps at 16 per update: 3,125 updates) and more than as
long again (6,400 updates, a point every 800). The run checkpoints as it goes: ``--resume`` continues a killed
one (the curve keeps its points). Flags after ``--`` set any other field of the goal-model training as
``learn.goals.train`` takes them (``-- --trajectories-per-update 16 --goal-space.lattice-dim 512``); the curve's own
flags keep theirs.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax

import envs
from eval.goal_eval import category_means, reward_encoding, write_json
from eval.paper import PAPER_ENV_FIELDS
from eval.plots import plt, save
from learn.cli import check_writable, run_cli
from learn.goals import RewardEncodingConfig, make_goal_config
from learn.goals.labels import LABELS
from learn.goals.train import TrainConfig, default_config, train, with_flags
from learn.records import read_record


def curve_point(env, space, params, step: int, diagnostics: dict, key, num_train: int, num_test: int) -> dict:
    """One point of the curve: ``update``, ``codes`` (distinct single-observation codes), ``heldout`` (pair accuracy
    per kind and overall, and the same with ``x`` shuffled among pairs of its kind and length), ``confident_codes``
    and ``code_entropy`` (spaces with categorical codes), ``auc`` (mean reward-encoding AUC per reward category),
    ``probe`` (the same means of the linear probe of the space's single-observation goals: what they hold) and
    ``rewards`` (each reward's AUC)."""
    method = RewardEncodingConfig(method="join") if space.exact_join else None
    table = reward_encoding(env, {space.kind: (space, params, method)}, key, num_train, num_test)
    probes = {r: {"category": row["category"], space.kind: row["probe"][space.kind]} for r, row in table.items()}
    return {"update": step, "codes": diagnostics["distinct_single_codes"],
            "confident_codes": diagnostics.get("confident_codes"), "code_entropy": diagnostics.get("code_entropy"),
            "observations": diagnostics["distinct_observations"], "heldout": diagnostics["heldout_pairs"],
            "auc": {cat: means[space.kind] for cat, means in category_means(table, [space.kind]).items()},
            "probe": {cat: means[space.kind] for cat, means in category_means(probes, [space.kind]).items()},
            "rewards": {r: row[space.kind] for r, row in table.items()}}


def plot_curve(curve: list[dict], path: Path, title: str, warmup_updates: int | None) -> None:
    """Distinct codes, held-out accuracy and reward AUC per category against updates."""
    steps = [p["update"] for p in curve]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(steps, [p["codes"] for p in curve], marker="o", label="argmax")
    if all(p.get("confident_codes") is not None for p in curve):  # spaces with categorical codes
        axes[0].plot(steps, [p["confident_codes"] for p in curve], marker="o", label="confident (top prob > 0.5)")
        axes[0].legend(fontsize=7)
    axes[0].set_title(f"distinct codes (of {curve[-1]['observations']} observations)")
    accuracy = curve[0]["heldout"] or {}
    for kind in ("acc", "shuffled_acc") if "shuffled_acc" in accuracy else (k for k in accuracy if k.startswith("acc")):
        axes[1].plot(steps, [(p["heldout"] or {}).get(kind) for p in curve], marker=".", label=kind)
    axes[1].set_title("held-out pair accuracy (x shuffled: structure alone)")
    axes[1].legend(fontsize=7)
    for cat in curve[0]["auc"]:
        line = axes[2].plot(steps, [p["auc"][cat] for p in curve], marker="o", label=cat)[0]
        if all(p.get("probe", {}).get(cat) is not None for p in curve):  # points from before the probe have none
            axes[2].plot(steps, [p["probe"][cat] for p in curve], ls="--", color=line.get_color(),
                         label=f"{cat}: linear probe")  # fmt: skip
    axes[2].axhline(0.5, color="grey", lw=0.8, ls=":")
    axes[2].set_ylim(0.4, 1.0)  # chance to perfect, so a small wiggle does not fill the panel
    axes[2].set_title("reward-encoding AUC (category means; dashed: probe)")
    axes[2].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("updates")
        if warmup_updates:
            ax.axvline(warmup_updates, color="red", lw=0.8, ls="--")
    fig.suptitle(title + ("; red: end of the warm-up" if warmup_updates else ""))
    save(fig, path)


CURVE_FLAGS = ("--env", "--goal-space", "--labels", "--updates", "--chunk", "--eval-every", "--ckpt-every", "--seed",
               "--out", "--progress", "--no-progress")
"""Training flags the curve sets itself (``--env.<field>`` and ``--goal-space.<field>`` stay free)."""


def check_train_flags(flags: list[str]) -> None:
    """``ValueError`` for a training flag after ``--`` that the curve sets itself (it would be overwritten)."""
    for flag in flags:
        name = flag.split("=", 1)[0].replace("_", "-")
        if name in CURVE_FLAGS:
            raise ValueError(f"{flag} after --: the curve sets it itself; use the curve's own flag "
                             f"(--env, --goal-space, --labels, --updates, --every, --seed, --out) before --")


def curve_config(env_name: str, goal_space: str, labels: str, updates: int, every: int, seed: int, out: Path,
                 train_flags: list[str] = ()) -> TrainConfig:  # fmt: skip
    """The training of a curve: ``learn.goals.train``'s default for the env and the space, on ``eval.paper``'s env
    config, with ``train_flags`` (``learn.goals.train``'s flags, bar :data:`CURVE_FLAGS`) and the curve's budget."""
    env_config = envs.make_config(env_name, **PAPER_ENV_FIELDS.get(env_name, {}))
    base = dataclasses.replace(default_config(env_name, goal_space), env=env_config,
                               goal_space=make_goal_config(goal_space))  # fmt: skip
    if train_flags:
        check_train_flags(train_flags)
        base = with_flags(base, train_flags, prog="python -m eval.goal_curve ... --")
    return dataclasses.replace(base, labels=labels, updates=updates, chunk=min(base.chunk, every), eval_every=every,
                               ckpt_every=every, seed=seed, out=out)  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m eval.goal_curve", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=sorted(envs.CONFIGS), default=envs.DEFAULT_ENV)
    parser.add_argument("--goal-space", default="paper", choices=("lattice", "paper", "paper_usage"))
    parser.add_argument("--updates", type=int, default=6400)
    parser.add_argument("--every", type=int, default=800, help="updates between curve points (and checkpoints)")
    parser.add_argument("--labels", default="content", choices=LABELS)
    parser.add_argument("--reward-train", type=int, default=20000)
    parser.add_argument("--reward-test", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default: runs/goal_curve/<env>_<goal space>")
    parser.add_argument("--resume", action="store_true", help="continue a killed run in --out")
    parser.add_argument("train_flags", nargs="*", metavar="-- TRAIN FLAGS",
                        help="after --: other fields of the training, as python -m learn.goals.train takes them")
    args = parser.parse_args(argv)

    def work():
        if args.every <= 0 or args.updates <= 0 or args.updates % args.every:
            raise ValueError(f"--updates ({args.updates}) must be a positive multiple of --every ({args.every})")
        out = args.out or Path("runs/goal_curve") / f"{args.env}_{args.goal_space}"
        check_writable(out)
        config = curve_config(args.env, args.goal_space, args.labels, args.updates, args.every, args.seed,
                              out / "goal_model", args.train_flags)  # fmt: skip
        env = envs.make(config.env, num_envs=1)
        path = out / "curve.json"
        points = {p["update"]: p for p in read_record(path)["points"]} if args.resume and path.exists() else {}
        warmup = getattr(config.goal_space, "warmup_env_steps", 0)
        warmup_updates = warmup // config.goal_space.env_steps_per_update if warmup else None
        title = f"{args.env}, {args.goal_space} goal space ({args.labels} labels, seed {args.seed})"

        def on_diagnostics(step, space, params, diagnostics):
            key = jax.random.fold_in(jax.random.key(args.seed + 1), step)
            points[step] = curve_point(env, space, params, step, diagnostics, key, args.reward_train,
                                       args.reward_test)  # fmt: skip
            curve = [points[s] for s in sorted(points)]
            write_json(path, {"config": {**vars(args), "out": str(out)}, "points": curve})
            plot_curve(curve, out / "curve.png", title, warmup_updates)
            print(f"update {step}: codes {points[step]['codes']}, AUC {points[step]['auc']}", flush=True)

        train(config, resume=args.resume, on_diagnostics=on_diagnostics)

    run_cli(work)


if __name__ == "__main__":
    main()
