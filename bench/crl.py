"""CRL update throughput: ``python -m bench.crl [--preset cpu-small] [--batch-sizes 256 1024] [--out FILE]``.

Times the jitted, donated ``update`` of ``learn.crl.make_train`` (each call: ``updates_per_chunk`` x [collect
``steps_per_update`` env steps over ``num_envs`` envs -> insert -> one SGD step]). Compiles first, then takes
the best of ``--repeats`` timed calls. Prints SGD updates/s and env steps/s per batch size and writes JSON
``{"env", "preset", "rows": [{"batch_size", "num_envs", "updates_per_s", "env_steps_per_s"}, ...],
"load_avg_1m"}`` (the 1-minute load average at the start: this CPU is shared).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax

from learn.crl import PRESETS, make_train


def bench_update(config, repeats: int = 3) -> dict:
    """Best-of-``repeats`` throughput of one ``update`` call for ``config``."""
    init, update = make_train(config)
    state = init(jax.random.key(0))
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
        "batch_size": config.batch_size,
        "num_envs": config.num_envs,
        "updates_per_s": updates / best,
        "env_steps_per_s": updates * config.env_steps_per_update / best,
    }


def main(argv=None) -> dict:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="gridworld", choices=sorted(PRESETS))
    parser.add_argument("--preset", default="cpu-small")
    parser.add_argument("--batch-sizes", type=int, nargs="*", default=None, help="default: the preset's")
    parser.add_argument("--updates-per-chunk", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/crl.json"))
    args = parser.parse_args(argv)
    base = dataclasses.replace(PRESETS[args.env][args.preset], updates_per_chunk=args.updates_per_chunk)
    load = os.getloadavg()[0]
    rows = []
    for batch in args.batch_sizes or [base.batch_size]:
        row = bench_update(dataclasses.replace(base, batch_size=batch), args.repeats)
        rows.append(row)
        print(f"crl {args.env}/{args.preset} batch={batch:<5} envs={row['num_envs']:<4} "
              f"{row['updates_per_s']:>8.1f} updates/s {row['env_steps_per_s']:>12,.0f} env steps/s", flush=True)
    result = {"env": args.env, "preset": args.preset, "rows": rows, "load_avg_1m": load,
              "device": str(jax.devices()[0])}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
