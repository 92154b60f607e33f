"""CRL update throughput: ``python -m bench.crl [--preset cpu-small] [--batch-sizes 256 1024] [--devices 1 2]
[--out FILE]``.

Times the jitted, donated ``update`` of ``learn.crl.make_train`` (each call: ``updates_per_chunk`` x [collect
``steps_per_update`` env steps over ``num_envs`` envs -> insert -> one SGD step]). Compiles first, then takes
the best of ``--repeats`` timed calls. Prints SGD updates/s and env steps/s per batch size and writes JSON
``{"env", "preset", "rows": [{"goals", "batch_size", "num_envs", "updates_per_s", "env_steps_per_s",
"mflop_per_update", "gflops"}, ...], "load_avg_1m", "load_avg_1m_end", "allocator"}`` (the 1-minute load
averages at the start and the end: this CPU is shared). ``mflop_per_update`` is XLA's count of one update's
floating-point operations (single-device rows; ``None`` where the backend gives none), ``gflops`` the rate that
makes: rows at one rate are bound by their arithmetic, and differ by how much of it they do.

``--goals observational latent_sequence``: each goal mode in the same run (latent modes with a fresh
``--goal-space``, fixed unless ``--train-goal-space``); rows gain ``ratio_vs_observational`` and
``flop_ratio_vs_observational``. ``--without-state-latent`` times each latent mode again with ``state_latent``
off (the networks without the observation's own latent; rows say which).
``--abstract-extra`` times ``latent_abstract`` again with ``abstract_extra`` and ``abstract_head`` (every row
relabeled concretely and abstractly, two losses per update, a critic embedding each; rows say which).

``--devices 1 2``: data-parallel (``learn.crl.sharding``) over that many devices, each count in a subprocess
with ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (on a GPU host: the first N GPUs). Rows gain
``devices`` and ``speedup`` (updates/s over the 1-device row of the same batch size, measured in the same run,
in a fresh subprocess as well); the JSON gains ``load_avg_1m_end``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

import envs
from learn.cli import check_writable_file, start_command
from learn.crl import preset
from learn.crl.config import GOAL_MODES
from learn.crl.sharding import host_device_flags, make_mesh
from learn.crl.trainer import Trainer
from learn.goals import make_goal_config, make_goal_space
from learn.host import allocator


def goal_space_for(config, goal_space: str):
    """``None`` for observational goals, else a fresh goal space of kind ``goal_space`` for the env's observations
    (its parameters do not change the update's cost)."""
    if config.goals == "observational":
        return None
    return make_goal_space(make_goal_config(goal_space), envs.make(config.env).spec.obs_shape)


def bench_update(config, repeats: int = 3, devices: int = 0, goal_space: str = "lattice") -> dict:
    """Best-of-``repeats`` throughput of one ``update`` call for ``config`` (``devices > 0``: data-parallel over
    that many devices; 0: the single-device program)."""
    trainer = Trainer(config, goal_space_for(config, goal_space), mesh=make_mesh(devices) if devices else None)
    init, update = trainer.make_init(), trainer.make_update()  # what learn.crl.make_train returns
    state = init(jax.random.key(0))
    flops = None if devices else update_flops(trainer, state)
    state, metrics = update(state)  # compile, and fill the buffer a little
    jax.block_until_ready(metrics)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = update(state)
        jax.block_until_ready(metrics)
        best = min(best, time.perf_counter() - start)
    updates = config.updates_per_chunk
    return {
        "devices": max(devices, 1),
        "goals": config.goals,
        "train_goal_space": config.train_goal_space if config.goals != "observational" else None,
        "state_latent": config.network.state_latent if config.goals != "observational" else None,
        "abstract_extra": config.abstract_extra if config.goals == "latent_abstract" else None,
        "batch_size": config.batch_size,
        "num_envs": config.num_envs,
        "updates_per_s": updates / best,
        "env_steps_per_s": updates * config.env_steps_per_update / best,
        "mflop_per_update": None if flops is None else flops / 1e6,
        "gflops": None if flops is None else flops * updates / best / 1e9,
    }


def update_flops(trainer: Trainer, state) -> float | None:
    """XLA's count of the floating-point operations of one update of ``trainer`` (collect ``steps_per_update`` env
    steps, one SGD step) as a single-device program, or ``None`` where the backend gives none."""
    cost = jax.jit(trainer.one).lower(state).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return (cost or {}).get("flops")


def row_name(goals: str, state_latent: bool | None, abstract_extra: bool | None = None) -> str:
    """A row's goal mode as printed, naming latent modes timed without the state latent and ``latent_abstract``
    timed with ``abstract_extra``."""
    name = f"{goals} (extra)" if abstract_extra else goals
    return f"{name} (no state latent)" if state_latent is False else name


def main(argv=None) -> dict:
    """CLI entry point."""
    start_command()  # a command starts here (learn/cli.py)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default=envs.DEFAULT_ENV, choices=sorted(envs.CONFIGS))
    parser.add_argument("--preset", default="cpu-small")
    parser.add_argument("--batch-sizes", type=int, nargs="*", default=None, help="default: the preset's")
    parser.add_argument("--updates-per-chunk", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--goals", nargs="*", default=["observational"], choices=GOAL_MODES,
                        help="goal modes to compare (each row gains ratio_vs_observational where it was measured)")
    parser.add_argument("--goal-space", default="lattice", help="the latent modes' goal space (a fresh one)")
    parser.add_argument("--train-goal-space", action="store_true", help="latent modes: train the space jointly")
    parser.add_argument("--without-state-latent", action="store_true",
                        help="latent modes: also time them with state_latent off")
    parser.add_argument("--abstract-extra", action="store_true",
                        help="latent_abstract: also time it with abstract_extra and abstract_head (two relabelings "
                             "per row)")
    parser.add_argument("--devices", type=int, nargs="*", default=None,
                        help="device counts to compare, each in a subprocess with forced host devices (1 added)")
    parser.add_argument("--child-devices", type=int, default=0, help=argparse.SUPPRESS)  # one subprocess's count
    parser.add_argument("--out", type=Path, default=Path("runs/bench/crl.json"))
    args = parser.parse_args(argv)
    if args.out:
        check_writable_file(args.out)  # before the benchmark, not after it
    if args.devices:
        return compare_devices(args)
    base = dataclasses.replace(preset(args.env, args.preset), updates_per_chunk=args.updates_per_chunk)
    load = os.getloadavg()[0]
    rows = []
    for batch in args.batch_sizes or [base.batch_size]:
        variants = [(g, True, False) for g in args.goals]
        if args.abstract_extra:
            variants += [(g, True, True) for g in args.goals if g == "latent_abstract"]
        if args.without_state_latent:
            variants += [(g, False, False) for g in args.goals if g != "observational"]
        for goals, state_latent, extra in variants:
            network = dataclasses.replace(base.network, state_latent=state_latent, abstract_head=extra)
            config = dataclasses.replace(base, batch_size=batch, goals=goals, train_goal_space=args.train_goal_space,
                                         network=network, abstract_extra=extra)  # fmt: skip
            row = bench_update(config, args.repeats, args.child_devices, args.goal_space)
            rows.append(row)
            name = row_name(goals, row["state_latent"], row["abstract_extra"])
            work = ""
            if row["gflops"] is not None:
                work = f" {row['mflop_per_update']:>7.0f} MFLOP/update {row['gflops']:>6.1f} GFLOP/s"
            print(f"crl {args.env}/{args.preset} {name:<16} devices={row['devices']} batch={batch:<5} "
                  f"envs={row['num_envs']:<4} {row['updates_per_s']:>8.1f} updates/s "
                  f"{row['env_steps_per_s']:>12,.0f} env steps/s{work}", flush=True)
    reference = {r["batch_size"]: r["updates_per_s"] for r in rows if r["goals"] == "observational"}
    reference_flops = {r["batch_size"]: r["mflop_per_update"] for r in rows if r["goals"] == "observational"}
    for r in rows:
        if r["batch_size"] in reference:
            r["ratio_vs_observational"] = r["updates_per_s"] / reference[r["batch_size"]]
            name = row_name(r["goals"], r["state_latent"], r.get("abstract_extra"))
            work = ""
            if r["mflop_per_update"] and reference_flops.get(r["batch_size"]):
                r["flop_ratio_vs_observational"] = r["mflop_per_update"] / reference_flops[r["batch_size"]]
                work = f", {r['flop_ratio_vs_observational']:.2f}x its FLOPs per update"
            print(f"  {name:<16} batch={r['batch_size']:<5} {r['ratio_vs_observational']:.2f}x observational{work}")
    result = {"env": args.env, "preset": args.preset, "rows": rows, "load_avg_1m": load,
              "load_avg_1m_end": os.getloadavg()[0], "allocator": allocator(), "device": str(jax.devices()[0]),
              "device_count": jax.device_count()}
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


def compare_devices(args) -> dict:
    """``--devices``: one subprocess per device count (1 first, the reference), rows with ``speedup``."""
    counts = sorted(set(args.devices) | {1})
    passed = ["--env", args.env, "--preset", args.preset, "--updates-per-chunk", str(args.updates_per_chunk),
              "--repeats", str(args.repeats), "--batch-sizes", *map(str, args.batch_sizes or [])]
    cpu = jax.default_backend() == "cpu"
    flags = os.environ.get("XLA_FLAGS", "")
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            out = Path(tmp) / f"devices_{n}.json"
            forced = host_device_flags(n if cpu else None, flags)
            cmd = [sys.executable, "-m", "bench.crl", *passed, "--child-devices", str(n), "--out", str(out)]
            subprocess.run(cmd, check=True, env={**os.environ, "XLA_FLAGS": forced})
            rows += json.loads(out.read_text())["rows"]
    ref = {r["batch_size"]: r["updates_per_s"] for r in rows if r["devices"] == 1}
    for r in rows:
        r["speedup"] = r["updates_per_s"] / ref[r["batch_size"]]
    print(f"{'devices':>7} {'batch':>6} {'updates/s':>10} {'env steps/s':>12} {'vs 1 device':>12}")
    for r in rows:
        print(f"{r['devices']:>7} {r['batch_size']:>6} {r['updates_per_s']:>10.1f} {r['env_steps_per_s']:>12,.0f} "
              f"{r['speedup']:>11.2f}x")
    result = {"env": args.env, "preset": args.preset, "rows": rows, "load_avg_1m": load,
              "load_avg_1m_end": os.getloadavg()[0], "allocator": allocator(), "backend": jax.default_backend()}
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
