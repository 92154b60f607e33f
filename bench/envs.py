"""Env throughput benchmarks: ``python -m bench.envs NAME [--out FILE] [--devices 1 2] [--rounds 2]``.

Prints a table and writes JSON ``{"env": ..., "rows": [{"impl", "B", "steps_per_s", ...}, ...], "ratio": ...}``,
``ratio`` being the Warp implementation over the pure-JAX reference at the largest batch, both measured in the
same run. Each env registers a function in ``BENCHES`` that returns that dict.

Benches that take ``devices`` (GridWorld, the maze) are measured at every device count of ``--devices``
(default 1 and 2), each in a subprocess of its own with ``--xla_force_host_platform_device_count`` set before
jax starts; with several devices the env step runs under ``jax.shard_map``, each device stepping its share of
the envs (``learn.crl.sharding.shard_envs``, as CRL training does), so each Warp launch covers one device's
envs. ``--rounds`` repeats the subprocesses in turn (1, 2, 1, 2, ...) and keeps each row's best, so that the
device counts see the same load. Rows gain ``devices``, ``cpu_us_per_step`` (the process's CPU time per env
step: what a step costs whatever else runs on the machine) and their ``load_avg_1m``; the result gains
``ratio_vs_best_reference`` (the Warp env at its best device count over the reference env at its best, at
the largest batch), ``best`` (each impl's best device count there), ``ratio_by_devices`` (Warp over the
reference at each device count), ``cpu_ratio_by_devices`` (the reference's CPU time per step over Warp's)
and the 1-minute load average at the start and the end
(``load_avg_1m_start``, ``load_avg_1m``): other work on the machine slows every rate, the single-threaded
parts least.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import jax

from envs.rollout import random_policy, rollout
from learn.cli import check_writable_file, start_command
from learn.crl.sharding import host_device_flags
from learn.host import allocator


def steps_per_second(env, num_steps: int, repeats: int = 3, cpu: bool = False):
    """Env steps per second (``num_envs`` x transitions / s) of a jitted ``envs.rollout`` of random actions.

    Compiles first, then takes the best of ``repeats`` timed runs of ``num_steps`` batched steps. ``env``: an env,
    or one stepped per device (``learn.crl.sharding.ShardedEnv``). ``cpu``: return ``(rate, cpu_us)`` with
    ``cpu_us`` this process's CPU time (all its threads) per env step in the fastest run: what the step costs,
    whatever else runs.
    """
    run = jax.jit(lambda state, key: rollout(env, random_policy(env), key, num_steps, state)[0])
    state = env.reset(jax.random.key(0))
    jax.block_until_ready(run(state, jax.random.key(1)))
    best, best_cpu = float("inf"), float("inf")
    for i in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(run(state, jax.random.key(2 + i)))
        took = time.perf_counter() - start
        if took < best:
            best, best_cpu = took, time.process_time() - start_cpu
    rate = env.num_envs * num_steps / best
    return (rate, best_cpu / (env.num_envs * num_steps) * 1e6) if cpu else rate


def sharded_env(name: str, batch: int, devices: int, **config):
    """The env ``name`` for ``batch`` envs, stepped under ``jax.shard_map`` over the first ``devices`` devices when
    ``devices > 1`` (each device steps ``batch / devices`` envs: ``learn.crl.sharding.ShardedEnv``)."""
    import envs

    env = envs.make(name, num_envs=batch, **config)
    if devices == 1:
        return env
    from learn.crl.sharding import ShardedEnv, make_mesh

    return ShardedEnv(env, make_mesh(devices))


def measure_rows(name: str, impl_field: str, batches, devices: int, num_steps: Callable[[int], int], repeats: int,
                 **config) -> list[dict]:
    """One row ``{"impl", "B", "devices", "steps_per_s", "cpu_us_per_step", "num_steps", "load_avg_1m"}`` (the
    CPU time per env step: ``steps_per_second``) per batch and impl
    (``"warp"``, ``"reference"``: the values of the config field ``impl_field``), the two impls measured one
    after the other at each batch; batches that ``devices`` does not divide are skipped."""
    rows = []
    for batch in batches:
        if batch % devices:
            continue
        steps = num_steps(batch)
        for impl in ("warp", "reference"):
            start = time.perf_counter()
            env = sharded_env(name, batch, devices, **{impl_field: impl}, **config)
            rate, cpu_us = steps_per_second(env, steps, repeats=repeats, cpu=True)
            load = os.getloadavg()[0]
            rows.append({"impl": impl, "B": batch, "devices": devices, "steps_per_s": rate, "cpu_us_per_step": cpu_us,
                         "num_steps": steps, "load_avg_1m": load})
            took = time.perf_counter() - start
            print(f"{name}  {impl:<10} devices={devices} B={batch:<5} {rate:>12,.0f} steps/s  {cpu_us:8.2f} cpu us/step"
                  f"  ({took:.0f} s, load {load:.2f})", flush=True)
    return rows


def bench_gridworld(batches=(1, 64, 1024, 4096), num_rays: int = 32, devices: int = 1) -> dict:
    """GridWorld with the Warp LiDAR against the same env with the pure-JAX reference LiDAR, on ``devices``
    host devices."""
    rows = measure_rows(
        "gridworld", "lidar_impl", batches, devices, lambda b: max(64, min(512, 65536 // b)), 3, num_rays=num_rays
    )  # > one 50-step episode: auto-resets are timed
    return {"env": "gridworld", "num_rays": num_rays, "rows": rows, "ratio": ratio(rows, "warp", "reference", devices)}


def ratio(rows: list[dict], num: str, den: str, devices: int | None = None) -> float | None:
    """``steps_per_s`` of impl ``num`` over impl ``den`` at the largest batch both were measured at, on
    ``devices`` devices (``None``: rows without a device count, or one device); ``None`` if there is none."""
    by = {(r["impl"], r["B"]): r["steps_per_s"] for r in rows if r.get("devices", 1) == (devices or 1)}
    batches = [b for (i, b) in by if i == num and (den, b) in by]
    if not batches:
        return None
    batch = max(batches)
    return by[(num, batch)] / by[(den, batch)]


def cpu_ratio(rows: list[dict], devices: int) -> float | None:
    """The reference's CPU time per env step over Warp's, at the largest batch both were measured at on
    ``devices`` devices: how much less work a Warp step is, whatever the load."""
    by = {(r["impl"], r["B"]): r["cpu_us_per_step"] for r in rows if r["devices"] == devices}
    batches = [b for (i, b) in by if i == "warp" and ("reference", b) in by]
    return by[("reference", max(batches))] / by[("warp", max(batches))] if batches else None


def best_of(rows: list[dict]) -> dict:
    """Per impl, the row of its best device count at the largest batch measured."""
    top = max(r["B"] for r in rows)
    best = {}
    for r in rows:
        if r["B"] == top and (r["impl"] not in best or r["steps_per_s"] > best[r["impl"]]["steps_per_s"]):
            best[r["impl"]] = r
    return best


BENCHES: dict[str, str] = {
    "gridworld": "bench.envs:bench_gridworld",
    "maze": "bench.maze:bench_maze",
    "fetchpush": "bench.fetchpush:bench_fetchpush",
}
"""Env name -> ``module:function`` returning the result dict (imported on use: env modules import this one).
A module may define ``finish(result) -> result``, run once in the parent after the device counts are merged
(the maze's anchor)."""


def load_bench(name: str) -> Callable[..., dict]:
    module, function = BENCHES[name].split(":")
    return getattr(importlib.import_module(module), function)


def takes_devices(name: str) -> bool:
    """Whether the bench ``name`` measures one device count per call (``devices`` argument)."""
    return "devices" in inspect.signature(load_bench(name)).parameters


def compare_devices(name: str, counts: list[int], rounds: int, anchor: bool = True, batches=None) -> dict:
    """The bench ``name`` at each device count, each in a subprocess, ``rounds`` times in turn; rows merged
    (each ``(impl, B, devices)`` keeps its best round) and ratios computed here; ``anchor``: run the module's
    ``finish``; ``batches``: instead of the bench's own."""
    load_start = os.getloadavg()[0]
    merged: dict[tuple, dict] = {}
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for n in counts:
                out = Path(tmp) / f"devices_{n}_round_{r}.json"
                env = {**os.environ, "XLA_FLAGS": host_device_flags(n, os.environ.get("XLA_FLAGS", ""))}
                cmd = [sys.executable, "-m", "bench.envs", name, "--child-devices", str(n), "--out", str(out)]
                cmd += ["--batches", *map(str, batches)] if batches else []
                subprocess.run(cmd, check=True, env=env)
                result = json.loads(out.read_text())
                for row in result["rows"]:
                    key = (row["impl"], row["B"], row["devices"])
                    if key not in merged or row["steps_per_s"] > merged[key]["steps_per_s"]:
                        merged[key] = {**row, "round": r}
    rows = sorted(merged.values(), key=lambda row: (row["B"], row["devices"], row["impl"] != "warp"))
    best = best_of(rows)
    result.update(
        rows=rows,
        devices=counts,
        rounds=rounds,
        ratio=ratio(rows, "warp", "reference"),
        ratio_by_devices={str(n): ratio(rows, "warp", "reference", n) for n in counts},
        cpu_ratio_by_devices={str(n): cpu_ratio(rows, n) for n in counts},
        best={impl: {"devices": row["devices"], "B": row["B"], "steps_per_s": row["steps_per_s"]}
              for impl, row in best.items()},
        ratio_vs_best_reference=best["warp"]["steps_per_s"] / best["reference"]["steps_per_s"],
        load_avg_1m_start=load_start,
    )
    module = importlib.import_module(BENCHES[name].split(":")[0])
    if anchor and hasattr(module, "finish"):
        result = module.finish(result)
    result["load_avg_1m"] = os.getloadavg()[0]
    result["allocator"] = allocator()
    print(f"{'impl':<10} {'devices':>7} {'B':>6} {'steps/s':>12} {'cpu us/step':>11} {'load':>5}")
    for row in rows:
        print(f"{row['impl']:<10} {row['devices']:>7} {row['B']:>6} {row['steps_per_s']:>12,.0f} "
              f"{row['cpu_us_per_step']:>11.2f} {row['load_avg_1m']:>5.2f}")
    return result


def main(argv=None) -> dict:
    start_command()  # a command starts here (learn/cli.py)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", choices=sorted(BENCHES))
    parser.add_argument("--out", type=Path, default=None, help="write the JSON here")
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2],
                        help="host device counts (benches that take devices), each in a subprocess")
    parser.add_argument("--rounds", type=int, default=2, help="subprocess rounds over the device counts")
    parser.add_argument("--batches", type=int, nargs="+", default=None, help="batch sizes instead of the bench's")
    parser.add_argument("--no-anchor", action="store_true", help="skip the peer system (anchor) where there is one")
    parser.add_argument("--child-devices", type=int, default=0, help=argparse.SUPPRESS)  # one subprocess's count
    args = parser.parse_args(argv)
    if args.out:
        check_writable_file(args.out)  # an unwritable --out is found before the benchmark, not after it
    has_anchor = "anchor" in inspect.signature(load_bench(args.env)).parameters
    kwargs = {"batches": tuple(args.batches)} if args.batches else {}
    if args.child_devices:
        kwargs.update(devices=args.child_devices, **({"anchor": False} if has_anchor else {}))
        result = load_bench(args.env)(**kwargs)
    elif takes_devices(args.env):
        result = compare_devices(
            args.env, sorted(set(args.devices)), args.rounds, anchor=not args.no_anchor, batches=args.batches
        )
    else:
        result = load_bench(args.env)(**kwargs, **({"anchor": False} if has_anchor and args.no_anchor else {}))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
