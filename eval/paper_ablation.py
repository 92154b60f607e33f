"""The paper space's recipes, one row each, on GridWorld: ``python -m eval.paper_ablation [--recipes a,b,...]
[--warmup-updates 3125] [--updates 6250] [--every 25] [--out runs/paper_ablation] [--resume]``.

Every recipe (:data:`RECIPES`: the fields of ``PaperConfig`` and its pairs it sets, and whether it departs from
the paper) trains the paper's goal space on ``eval.paper``'s GridWorld data (content labels, the same data, seed
and budget for every row) and records, every ``--every`` updates, the mechanism around the end of the warm-up
(``<recipe>/mechanism.json``, all recipes drawn in ``mechanism.png``):

- the codes: distinct argmax codes, confident codes (counted only from categoricals whose top probability exceeds
  0.5, so uniform ties do not count) of the 252 probe observations, the categoricals' mean entropy and top
  probability;
- each loss term (BCE, the weighted reconstruction, the weighted KL) and the norm of its gradient at the
  encoder's categorical head, with the cosine between the BCE's and the reconstruction's gradients there;
- held-out pair accuracy per kind and the same with each ``x`` shuffled among the pairs of its kind and length
  (``learn.goals.diagnostics``): the content margin.

At the end each row's reward encoding (every GridWorld reward encoded from 20,000 uniformly drawn states by the
paper's generator and from 5,000 by the gradient join, whose cost grows with the states; both scored on the same
10,000 held-out states; spatial and observational category means) goes into ``<recipe>/row.json``, and the rows
of every recipe finished in ``--out`` into ``ablation.{json,md}``. Recipes may run in several processes into one
``--out`` (``--resume``); a killed run keeps its finished rows and resumes the unfinished one from its last
checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import envs
from eval.goal_eval import category_means, reward_encoding, write_json
from eval.paper import PAPER_ENV_FIELDS
from eval.plots import plt, save
from learn.checkpoint import has_checkpoint
from learn.cli import check_writable, run_cli
from learn.goals import PaperConfig, RewardEncodingConfig, make_goal_space
from learn.goals.train import RUN_STATE, default_config, load_goal_model, make_data, train
from learn.records import read_record

UNBALANCED_PAIRS = {"balanced": False}
EARLIER = {"recon_reduction": "mean", "kl_schedule": "fade", "unimix": 0.0}
"""The recipe this project first implemented: a mean squared reconstruction, the KL to uniform at a weight fading
to 0, no uniform mix."""

RECIPES = {
    "earlier": dict(fields=EARLIER, pairs=UNBALANCED_PAIRS, departs=""),
    "earlier_balanced": dict(fields=EARLIER, pairs={}, departs=""),
    "faithful_unbalanced": dict(fields={}, pairs=UNBALANCED_PAIRS, departs=""),
    "faithful": dict(fields={"kl_free_nats": 1.0}, pairs={}, departs=""),
    "faithful_free2": dict(fields={"kl_free_nats": 2.0}, pairs={}, departs=""),
    "faithful_loosened": dict(fields={}, pairs={}, departs=""),
    "recon_kept": dict(fields={"recon_after_warmup": 0.1, "kl_free_nats": 1.0}, pairs={},
                       departs="reconstruction kept at 0.1 after the warm-up (on the 1-nat bound)"),
    "usage": dict(fields={"usage_weight": 0.1}, pairs={}, departs="a code-usage term for the whole run"),
}
"""Each recipe: ``fields`` of ``PaperConfig`` (beyond its defaults, the faithful recipe), ``pairs`` fields of its
``PairConfig``, and ``departs``: how it departs from the paper's text ("" where it does not)."""


def recipe_config(name: str, warmup_updates: int) -> PaperConfig:
    """``PaperConfig`` of recipe ``name`` with a warm-up of ``warmup_updates`` updates."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    recipe = RECIPES[name]
    base = PaperConfig()
    pairs = dataclasses.replace(base.pairs, **recipe["pairs"])
    return dataclasses.replace(base, pairs=pairs, warmup_env_steps=warmup_updates * base.env_steps_per_update,
                               **recipe["fields"])  # fmt: skip


def make_term_gradients(space, trajectories_per_update: int):
    """``terms(params, obs, ids, key, env_steps) -> {term: (value, head gradient)}`` of the loss's three terms."""

    names = ("bce", "recon", "kl")

    def values(params, obs, ids, key, steps):  # f32[3]: the terms, from one forward pass
        m = space.loss(params, obs, ids, key, steps)[1]
        stacked = jnp.stack([m["loss_bce"], m["w_recon"] * m["loss_recon"], m["w_kl"] * m["loss_kl"]])
        return stacked, stacked

    jacobian = jax.jit(jax.jacrev(values, has_aux=True))  # each leaf's gradient of every term: [3, ...]

    def terms(params, obs, ids, key, steps):
        pick = jax.random.choice(key, obs.shape[0], (trajectories_per_update,), replace=False)
        grads, value = jacobian(params, obs[pick], ids[pick], jax.random.fold_in(key, 1), steps)
        return {name: (value[i], jax.tree.map(lambda g, i=i: g[i], grads)) for i, name in enumerate(names)}

    return terms


def mechanism_point(step, diagnostics, terms) -> dict:
    """One point of the mechanism curve (module docstring)."""
    held = diagnostics["heldout_pairs"]
    head = {name: grads["params"]["head"] for name, (_, grads) in terms.items()}
    flat = {name: jnp.concatenate([g.ravel() for g in jax.tree.leaves(h)]) for name, h in head.items()}
    norms = {name: float(jnp.linalg.norm(v)) for name, v in flat.items()}
    denom = norms["bce"] * norms["recon"]
    cosine = float(flat["bce"] @ flat["recon"]) / denom if denom > 0 else None
    return {"update": step, "codes": diagnostics["distinct_single_codes"],
            "confident_codes": diagnostics["confident_codes"], "entropy": diagnostics["code_entropy"],
            "max_prob": diagnostics["code_max_prob"],
            "loss": {name: float(v) for name, (v, _) in terms.items()}, "grad_norm": norms,
            "cosine_bce_recon": cosine, "heldout": held}  # fmt: skip


def plot_mechanism(curves: dict, path: Path, warmup_updates: int) -> None:
    """Codes, entropy, gradient norms and held-out/shuffled accuracy against updates, one line style per recipe."""
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    for (name, curve), style in zip(curves.items(), ("-", "--", ":", "-.", (0, (3, 1, 1, 1)), (0, (5, 2)))):
        steps = [p["update"] for p in curve]
        axes[0].plot(steps, [p["confident_codes"] for p in curve], ls=style, color="C0", label=f"{name}: confident")
        axes[0].plot(steps, [p["codes"] for p in curve], ls=style, color="C1", label=f"{name}: argmax")
        axes[1].plot(steps, [p["entropy"] for p in curve], ls=style, color="C0", label=f"{name}: entropy")
        axes[1].plot(steps, [p["max_prob"] for p in curve], ls=style, color="C1", label=f"{name}: top prob")
        for term, color in (("bce", "C0"), ("recon", "C1"), ("kl", "C2")):
            axes[2].plot(steps, [max(p["grad_norm"][term], 1e-8) for p in curve], ls=style, color=color,
                         label=f"{name}: {term}")  # fmt: skip
        axes[3].plot(steps, [p["heldout"]["acc"] for p in curve], ls=style, color="C0", label=f"{name}: held-out")
        axes[3].plot(steps, [p["heldout"]["shuffled_acc"] for p in curve], ls=style, color="C1",
                     label=f"{name}: x shuffled")  # fmt: skip
    axes[2].set_yscale("log")
    titles = ("codes of the 252 probes", "categoricals (nats, probability)", "gradient norm at the head",
              "held-out pair accuracy")  # fmt: skip
    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.set_xlabel("updates")
        ax.axvline(warmup_updates, color="red", lw=0.8, ls="--")
        ax.legend(fontsize=6)
    fig.suptitle("GridWorld, paper goal space around the end of the warm-up (red)")
    save(fig, path)


def score(env, space, params, key, num_train: int, num_test: int, join_train: int) -> dict:
    """Spatial and observational mean AUC of the paper's generator (encoding from ``num_train`` states) and of the
    gradient join (of ``join_train`` states), both scored on the same ``num_test`` held-out states."""
    means = {}
    for name, config, n in (("generator", None, num_train), ("join", RewardEncodingConfig(method="join"), join_train)):
        table = reward_encoding(env, {name: (space, params, config)}, key, n, num_test, probe_max_dim=0)
        for cat, row in category_means(table, [name]).items():
            means.setdefault(cat, {})[name] = round(row[name], 3)
    return means


def table_markdown(rows: dict, warmup_updates: int, updates: int) -> str:
    header = ("recipe", "departs from the paper", "confident codes of 252", "argmax codes", "entropy (nats)",
              "held-out acc", "x-shuffled acc", "margin", "spatial AUC (generator / join)",
              "observational AUC (generator / join)", "updates")  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, r in rows.items():
        held, auc = r["heldout"], r["auc"]
        cells = (f"`{name}`", r["departs"] or "no", r["confident_codes"], r["codes"], f"{r['entropy']:.2f}",
                 f"{held['acc']:.3f}", f"{held['shuffled_acc']:.3f}", f"{held['content_margin']:.3f}",
                 f"{auc['spatial']['generator']:.3f} / {auc['spatial']['join']:.3f}",
                 f"{auc['observational']['generator']:.3f} / {auc['observational']['join']:.3f}", r["updates"])
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return (f"GridWorld, paper goal space: warm-up {warmup_updates} updates, {updates} updates in all, content "
            "labels, seed 0.\n\n" + "\n".join(lines) + "\n")


def run_recipe(name: str, args, env_config) -> dict:
    """Train recipe ``name`` under ``args.out / name`` (resuming where it was killed; its mechanism curve in
    ``mechanism.json``) and score it: its row of the table."""
    out = args.out / name
    mech_path = out / "mechanism.json"
    config = dataclasses.replace(default_config("gridworld", "paper"), env=env_config,
                                 goal_space=recipe_config(name, args.warmup_updates), labels="content",
                                 updates=args.updates, chunk=args.every, eval_every=args.every,
                                 ckpt_every=max(args.every, 250), seed=args.seed, out=out / "goal_model",
                                 progress=False)  # fmt: skip
    env = envs.make(config.env, num_envs=1)
    finished = (config.out / "goal_config.json").exists()  # trained, killed before its row was scored
    resume = not finished and has_checkpoint(config.out / RUN_STATE)
    points = {p["update"]: p for p in read_record(mech_path)["points"]} if (resume or finished) else {}
    start = time.perf_counter()
    if finished:
        space, params = load_goal_model(config.out, env.spec.obs_shape)
        train_wall_s = read_record(config.out / "summary.json")["wall_s"]
    else:
        k_data = jax.random.split(jax.random.key(config.seed), 4)[0]  # the data train() draws
        (obs, ids, _), _ = make_data(env, config, k_data)
        term_gradients = make_term_gradients(make_goal_space(config.goal_space, env.spec.obs_shape),
                                             config.trajectories_per_update)  # fmt: skip

        def on_diagnostics(step, space, params, diagnostics):
            steps = jnp.int32(step * space.config.env_steps_per_update)
            terms = term_gradients(params, obs, ids, jax.random.fold_in(jax.random.key(args.seed + 7), step), steps)
            points[step] = mechanism_point(step, diagnostics, terms)
            write_json(mech_path, {"recipe": name, "warmup_updates": args.warmup_updates,
                                   "points": [points[s] for s in sorted(points)]})  # fmt: skip

        space, params, history = train(config, log=lambda m: print(f"{name}: {m}", flush=True), resume=resume,
                                       on_diagnostics=on_diagnostics)  # fmt: skip
        train_wall_s = history[-1]["wall_s"]
    curve = [points[s] for s in sorted(points)]
    last = curve[-1]
    auc = score(env, space, params, jax.random.key(args.seed + 1), args.reward_train, args.reward_test,
                args.join_train)
    recipe = RECIPES[name]
    row = {"departs": recipe["departs"], "fields": recipe["fields"], "pairs": recipe["pairs"],
           "updates": last["update"], "codes": last["codes"], "confident_codes": last["confident_codes"],
           "entropy": last["entropy"], "heldout": last["heldout"], "auc": auc, "train_wall_s": round(train_wall_s, 1),
           "score_wall_s": round(time.perf_counter() - start, 1)}  # fmt: skip
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m eval.paper_ablation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", default=",".join(RECIPES), help=f"comma-separated, of: {', '.join(RECIPES)}")
    parser.add_argument("--warmup-updates", type=int, default=3125, help="the paper's 50,000 env steps / 16")
    parser.add_argument("--updates", type=int, default=6250)
    parser.add_argument("--every", type=int, default=25, help="updates between points of the mechanism curve")
    parser.add_argument("--reward-train", type=int, default=20000)
    parser.add_argument("--reward-test", type=int, default=10000)
    parser.add_argument("--join-train", type=int, default=5000,
                        help="states the gradient join is taken over (its cost grows with them; held-out as above)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/paper_ablation"))
    parser.add_argument("--resume", action="store_true", help="continue a killed run in --out")
    args = parser.parse_args(argv)

    def work():
        names = [n.strip() for n in args.recipes.split(",") if n.strip()]
        for name in names:
            recipe_config(name, 1)  # unknown names refused before anything runs
        if args.every <= 0 or args.updates <= 0 or args.updates % args.every:
            raise ValueError(f"--updates ({args.updates}) must be a positive multiple of --every ({args.every})")
        if not 0 < args.warmup_updates < args.updates:
            raise ValueError(f"--warmup-updates ({args.warmup_updates}) must lie between 0 and --updates")
        check_writable(args.out)
        budget = {"warmup_updates": args.warmup_updates, "updates": args.updates, "every": args.every,
                  "seed": args.seed, "labels": "content", "reward_train": args.reward_train,
                  "reward_test": args.reward_test, "join_train": args.join_train}  # fmt: skip
        path = args.out / "budget.json"
        if path.exists():
            record = read_record(path)
            if not args.resume:
                raise ValueError(f"{args.out} holds an ablation; pass --resume to continue it (or run other "
                                 "--recipes into it), or choose another --out")  # fmt: skip
            if record != budget:
                raise ValueError(f"{args.out} holds an ablation of another budget ({record}); choose another --out")
        write_json(path, budget)
        env_config = envs.make_config("gridworld", **PAPER_ENV_FIELDS.get("gridworld", {}))
        for name in names:
            row_path = args.out / name / "row.json"
            if not row_path.exists():
                row = run_recipe(name, args, env_config)
                write_json(row_path, row)
                print(f"{name}: {row}", flush=True)
        # Rows of every recipe finished in --out (another process may have run some), in RECIPES' order.
        done = {n: read_record(args.out / n / "row.json") for n in RECIPES if (args.out / n / "row.json").exists()}
        curves = {n: read_record(args.out / n / "mechanism.json")["points"] for n in done}
        write_json(args.out / "ablation.json", {**budget, "rows": done})
        (args.out / "ablation.md").write_text(table_markdown(done, args.warmup_updates, args.updates))
        plot_mechanism(curves, args.out / "mechanism.png", args.warmup_updates)
        print((args.out / "ablation.md").read_text())

    run_cli(work)


if __name__ == "__main__":
    main()
