"""Goal-model training throughput: ``python -m bench.goal_model [--env gridworld|maze] [--out FILE]``.

Updates/s at batch 256 pairs (paper A.3) on the env's diverse data for each learned goal space, measured in
the same run: the paper space twice, in its warm-up (reconstruction and KL, A.4) and after it, where most of its
updates run (the cpu presets warm up for 5% of them); ``ratio`` is the lattice's updates/s over the paper's
after the warm-up. ``--env maze`` takes the maze's training
defaults (``learn.goals.train.default_config("maze")``: 8 trajectories of 64 images per update) on small data
(16 trajectories), and shorter chunks (``--chunk``, ``--repeats``): its updates encode 512 images each.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from learn.cli import check_writable_file, start_command
from learn.goals import make_goal_config, make_goal_space
from learn.goals.train import default_config, make_data, make_env, make_update
from learn.host import allocator

DATA = {"gridworld": 256, "maze": 16}
"""Training trajectories per env (of ``default_config(env).trajectory_length``)."""


def updates_per_second(kind: str, chunk: int = 20, repeats: int = 3, env_name: str = "gridworld",
                       warmup: bool = False) -> float:  # fmt: skip
    """Best of ``repeats`` timed chunks of ``chunk`` updates, after compiling; the paper space's from update 0
    (``warmup``) or from the first update after its warm-up."""
    config = dataclasses.replace(default_config(env_name, kind), num_trajectories=DATA[env_name],
                                 heldout_trajectories=2, updates=chunk, chunk=chunk)  # fmt: skip
    config = dataclasses.replace(config, goal_space=make_goal_config(kind, batch_size=256))
    env = make_env(config)
    space = make_goal_space(config.goal_space, env.spec.obs_shape)
    (obs, ids, _), _ = make_data(env, config, jax.random.key(0))
    params = space.init(jax.random.key(1))
    tx, update = make_update(space, config)
    opt_state = tx.init(params)
    per_update = getattr(space.config, "env_steps_per_update", 1)
    warmup_updates = -(-getattr(space.config, "warmup_env_steps", 0) // per_update)  # the first update past it
    first = 0 if warmup else warmup_updates
    params, opt_state, metrics = update(params, opt_state, jnp.int32(first), jax.random.key(2), obs, ids)
    jax.block_until_ready(metrics)
    best = float("inf")
    for i in range(repeats):
        start = time.perf_counter()
        params, opt_state, metrics = update(params, opt_state, jnp.int32(first), jax.random.key(3 + i), obs, ids)
        jax.block_until_ready(metrics)
        best = min(best, time.perf_counter() - start)
    return chunk / best


def main(argv=None) -> dict:
    start_command()  # a command starts here (learn/cli.py)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="gridworld", choices=sorted(DATA))
    parser.add_argument("--chunk", type=int, default=None, help="updates per timed call (default: 20; maze 4)")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls, best taken (default: 3; maze 2)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.out:
        check_writable_file(args.out)  # before the benchmark, not after it
    maze = args.env == "maze"
    chunk, repeats = args.chunk or (4 if maze else 20), args.repeats or (2 if maze else 3)
    rows = []
    for kind, warmup in (("lattice", False), ("paper", True), ("paper", False)):
        rate = updates_per_second(kind, chunk, repeats, args.env, warmup)
        name = f"{kind} (warm-up)" if warmup else kind
        rows.append({"impl": name, "batch": 256, "updates_per_s": rate})
        print(f"goal model {args.env} {name:<15} batch 256: {rate:8.2f} updates/s", flush=True)
    result = {"bench": "goal_model", "env": args.env, "allocator": allocator(), "chunk": chunk, "rows": rows,
              "ratio": rows[0]["updates_per_s"] / rows[2]["updates_per_s"], "load_avg": os.getloadavg()}  # fmt: skip
    print(json.dumps({"ratio": result["ratio"]}))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
