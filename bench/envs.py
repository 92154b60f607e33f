"""Env throughput benchmarks: ``python -m bench.envs NAME [--out FILE]``.

Prints a table and writes JSON ``{"env": ..., "rows": [{"impl", "B", "steps_per_s"}, ...], "ratio": ...}``,
``ratio`` being the Warp implementation over the pure-JAX reference at the largest batch, both measured in the
same run. Each env registers a function in ``BENCHES`` that returns that dict.
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax


def steps_per_second(env, num_steps: int, repeats: int = 3) -> float:
    """Env steps per second (``num_envs`` x transitions / s) of a jitted scan of random actions.

    Compiles first, then takes the best of ``repeats`` timed runs of ``num_steps`` batched steps.
    """

    def rollout(state, key):
        def body(state, key):
            action = env.spec.actions.sample(key, env.num_envs)
            return env.step(state, action), ()

        state, _ = jax.lax.scan(body, state, jax.random.split(key, num_steps))
        return state

    rollout = jax.jit(rollout)
    state = env.reset(jax.random.key(0))
    jax.block_until_ready(rollout(state, jax.random.key(1)))
    best = float("inf")
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(rollout(state, jax.random.key(2 + i)))
        best = min(best, time.perf_counter() - start)
    return env.num_envs * num_steps / best


def bench_gridworld(batches=(1, 64, 1024, 4096), num_rays: int = 32) -> dict:
    """GridWorld with the Warp LiDAR against the same env with the pure-JAX reference LiDAR."""
    import envs

    rows = []
    for batch in batches:
        num_steps = max(64, min(512, 65536 // batch))  # > one 50-step episode: auto-resets are timed
        for impl in ("warp", "reference"):
            env = envs.make("gridworld", num_envs=batch, num_rays=num_rays, lidar_impl=impl)
            rate = steps_per_second(env, num_steps)
            rows.append({"impl": impl, "B": batch, "steps_per_s": rate})
            print(f"gridworld  {impl:<10} B={batch:<5} {rate:>12,.0f} steps/s", flush=True)
    return {"env": "gridworld", "num_rays": num_rays, "rows": rows, "ratio": ratio(rows, "warp", "reference")}


def ratio(rows: list[dict], num: str, den: str) -> float:
    """``steps_per_s`` of impl ``num`` over impl ``den`` at the largest batch both were measured at."""
    by = {(r["impl"], r["B"]): r["steps_per_s"] for r in rows}
    batch = max(b for (i, b) in by if i == num and (den, b) in by)
    return by[(num, batch)] / by[(den, batch)]


BENCHES: dict[str, str] = {
    "gridworld": "bench.envs:bench_gridworld",
    "maze": "bench.maze:bench_maze",
    "fetchpush": "bench.fetchpush:bench_fetchpush",
}
"""Env name -> ``module:function`` returning the result dict (imported on use: env modules import this one)."""


def load_bench(name: str) -> Callable[[], dict]:
    module, function = BENCHES[name].split(":")
    return getattr(importlib.import_module(module), function)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", choices=sorted(BENCHES))
    parser.add_argument("--out", type=Path, default=None, help="write the JSON here")
    args = parser.parse_args(argv)
    result = load_bench(args.env)()
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
