"""Train a goal space on diverse data: ``python -m learn.energy.train --env gridworld|maze [options]``.

Diverse data (paper 3.2): uniformly drawn starts strung into trajectories by a random policy (GridWorld's
``random_walks``; for the maze, random actions in the batched env itself: ``learn/energy/data.py``), each
observation with its identity (``env.observation_ids``) for exact subset labels. Training draws subset pairs
from those trajectories (``learn/energy/pairs.py``); diagnostics on held-out trajectories are logged to
TensorBoard and written to ``diagnostics.json``; the parameters are saved with orbax. ``--env`` picks the
env's defaults (``DEFAULTS``); every other flag overrides them.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

import envs
from envs.gridworld_warp import GridWorldConfig
from envs.maze_raster import MazeConfig
from learn.energy import make_goal_space
from learn.energy.config import GoalModelConfig
from learn.energy.data import diverse_data
from learn.energy.diagnostics import CellWorld, run_diagnostics
from learn.energy.pairs import KINDS

ENVS = ("gridworld", "maze")
GRIDWORLD_SHORTCUTS = ("max_range", "num_rays", "layout")
"""Top-level flags that set the field of the same name of ``gridworld`` (kept for ``--max-range`` etc.)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Goal-model training on an env's diverse data."""

    env: Literal["gridworld", "maze"] = "gridworld"
    gridworld: GridWorldConfig = GridWorldConfig()
    """Config of the GridWorld env (used when ``env == "gridworld"``)."""
    maze: MazeConfig = MazeConfig()
    """Config of the maze (used when ``env == "maze"``); data collection turns goal termination off and lengthens
    episodes to the trajectory length (``learn/energy/data.py``)."""
    max_range: float | None = None
    """GridWorld shortcut for ``gridworld.max_range``: LiDAR range in cells (20: long range; 3: short range)."""
    num_rays: int | None = None
    """GridWorld shortcut for ``gridworld.num_rays``."""
    layout: str | None = None
    """GridWorld shortcut for ``gridworld.layout``."""
    goal: GoalModelConfig = GoalModelConfig()
    num_trajectories: int = 2000
    heldout_trajectories: int = 200
    trajectory_length: int = 64
    trajectories_per_update: int = 64
    """Trajectories drawn for each update; pairs are built among them (each observation is encoded once)."""
    updates: int = 3000
    chunk: int = 100
    """Updates per call of the update (one ``lax.scan`` for vectors, a loop of jitted updates for images: see
    ``make_update``); also the logging interval."""
    eval_every: int = 1000
    seed: int = 0
    out: Path = Path("runs/goal_model")
    progress: bool = True

    def __post_init__(self):
        envs.core.check_choice("env", self.env, ENVS)
        for what in ("num_trajectories", "heldout_trajectories", "trajectory_length", "trajectories_per_update",
                     "updates", "chunk", "eval_every"):  # fmt: skip
            value = getattr(self, what)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{what} must be a positive int, got {value!r}")
        if self.trajectories_per_update > self.num_trajectories:
            raise ValueError("trajectories_per_update cannot exceed num_trajectories")
        if self.updates % self.chunk:
            raise ValueError(f"updates ({self.updates}) must be a multiple of chunk ({self.chunk})")
        shortcuts = self._gridworld_shortcuts()
        if shortcuts and self.env != "gridworld":
            raise ValueError(f"GridWorld-only options set with env={self.env!r}: {', '.join(shortcuts)}")
        default = GridWorldConfig()
        for name, value in shortcuts.items():
            nested = getattr(self.gridworld, name)
            if nested != getattr(default, name) and nested != value:
                raise ValueError(f"{name}={value!r} contradicts gridworld.{name}={nested!r}; set one of them")
        _ = self.env_config  # the shortcuts pass GridWorldConfig's checks

    def _gridworld_shortcuts(self) -> dict:
        return {k: getattr(self, k) for k in GRIDWORLD_SHORTCUTS if getattr(self, k) is not None}

    @property
    def env_config(self) -> GridWorldConfig | MazeConfig:
        """The config dataclass of ``env`` (GridWorld: with the shortcuts applied)."""
        if self.env == "gridworld":
            return dataclasses.replace(self.gridworld, **self._gridworld_shortcuts())
        return getattr(self, self.env)

    @property
    def env_kwargs(self) -> dict:
        """Keyword arguments of ``envs.make`` for ``env`` (static Python, never passed into jitted code)."""
        return dataclasses.asdict(self.env_config)


DEFAULTS: dict[str, TrainConfig] = {
    "gridworld": TrainConfig(),
    "maze": TrainConfig(
        env="maze",
        num_trajectories=1000,
        heldout_trajectories=100,
        trajectories_per_update=8,
        updates=1000,
        eval_every=250,
        out=Path("runs/goal_model_maze"),
    ),
}
"""The default config per env (``--env`` picks one). The maze's data are ``u8`` images of 12 KiB: 1000 + 100
trajectories of 64 are 825 MiB (peak RSS while collecting: 1.7 GiB), and 8 trajectories per update encode 512
images through the CNN per update: 1.4 updates/s on the shared 2-core CPU, where 200 updates reached held-out
pair accuracy 0.89 (the default 1000 take about 12 minutes there)."""


def make_env(config: TrainConfig):
    """The env of ``config`` (one env; diagnostics render and observe through it)."""
    return envs.make(config.env, num_envs=1, **config.env_kwargs)


def make_data(env, config: TrainConfig, key):
    """Training and held-out diverse trajectories: ``(obs, ids)`` pairs, ``obs: [N, L, *obs_shape]`` (GridWorld
    ``f32[N, L, R]``, the maze ``u8[N, L, 64, 64, 3]``) and ``ids: int32[N, L]``."""
    k_train, k_held = jax.random.split(key)
    length = config.trajectory_length
    train = diverse_data(env, config.env, config.env_kwargs, k_train, config.num_trajectories, length)
    held = diverse_data(env, config.env, config.env_kwargs, k_held, config.heldout_trajectories, length)
    return train, held


def make_update(space, config: TrainConfig):
    """``(params, opt_state, step, key, obs, ids) -> (params, opt_state, metrics)``: ``config.chunk`` updates,
    metrics averaged over them. ``step`` counts updates; the warm-up schedule sees ``step * env_steps_per_update``
    env steps. ``params`` and ``opt_state`` are donated.

    Vector observations: one jit scanning the chunk. Image observations: a Python loop over one jitted update
    (same keys, same result), because XLA's CPU backend runs the CNN's convolutions ~30x slower inside a
    ``lax.scan`` body (measured with jax 0.10.2 on this 2-core CPU, Nature CNN on 512 64x64 images: gradient
    1.0 s per update in a plain jit, 30-36 s per update inside a scan, 1.2 s with the scan unrolled; no XLA
    CPU flag we tried changed it)."""
    cfg = config.goal
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))

    def one(carry, key):
        params, opt_state, step, obs, ids = carry
        k_pick, k_loss = jax.random.split(key)
        pick = jax.random.choice(k_pick, obs.shape[0], (config.trajectories_per_update,), replace=False)
        env_steps = step * cfg.env_steps_per_update
        (loss, metrics), grads = jax.value_and_grad(space.loss, has_aux=True)(
            params, obs[pick], k_loss, env_steps, ids[pick]
        )
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state, step + 1, obs, ids), dict(metrics, loss=loss)

    def scanned(params, opt_state, step, key, obs, ids):
        (params, opt_state, step, _, _), metrics = jax.lax.scan(
            one, (params, opt_state, step, obs, ids), jax.random.split(key, config.chunk)
        )
        return params, opt_state, jax.tree.map(jnp.mean, metrics)

    def single(params, opt_state, step, key, obs, ids):
        (params, opt_state, _, _, _), metrics = one((params, opt_state, step, obs, ids), key)
        return params, opt_state, metrics

    scanned, single = jax.jit(scanned, donate_argnums=(0, 1)), jax.jit(single, donate_argnums=(0, 1))

    def chunk(params, opt_state, step, key, obs, ids):
        if obs.ndim - 2 < 3:  # obs: [N, L, *obs_shape]; vectors
            return scanned(params, opt_state, step, key, obs, ids)
        history = []
        for i, k in enumerate(jax.random.split(key, config.chunk)):
            params, opt_state, metrics = single(params, opt_state, step + i, k, obs, ids)
            history.append(metrics)
        return params, opt_state, jax.tree.map(lambda *m: jnp.mean(jnp.stack(m)), *history)

    return tx, chunk


def train(config: TrainConfig, log=print):
    """Train and return ``(space, params, history)``; writes TensorBoard scalars, ``diagnostics.json``,
    ``history.json``, ``summary.json`` (data size and time, updates/s) and an orbax checkpoint under
    ``config.out``."""
    from tensorboardX import SummaryWriter

    config.out.mkdir(parents=True, exist_ok=True)
    env = make_env(config)
    space = make_goal_space(config.goal, env.spec.obs_shape)
    key = jax.random.key(config.seed)
    k_data, k_init, k_train, k_diag = jax.random.split(key, 4)
    start = time.perf_counter()
    (obs, ids), (held_obs, held_ids) = make_data(env, config, k_data)
    jax.block_until_ready((obs, ids, held_obs, held_ids))
    data_s = time.perf_counter() - start
    data_bytes = obs.nbytes + held_obs.nbytes
    log(f"{config.env}: {obs.shape[0]} + {held_obs.shape[0]} trajectories of {obs.shape[1]} ({obs.dtype}, "
        f"{data_bytes / 2**20:.0f} MiB, {len(np.unique(np.asarray(ids)))} distinct ids) in {data_s:.1f} s")  # fmt: skip
    world = CellWorld.from_env(env)
    params = space.init(k_init)
    tx, update = make_update(space, config)
    opt_state = tx.init(params)
    writer = SummaryWriter(str(config.out / "tb"))
    history = []
    train_s = []  # wall time of each chunk of updates, without diagnostics
    start = time.perf_counter()
    progress = _Progress(config)
    step = 0
    for i in range(config.updates // config.chunk):
        t0 = time.perf_counter()
        params, opt_state, metrics = update(params, opt_state, jnp.int32(step), jax.random.fold_in(k_train, i),
                                            obs, ids)  # fmt: skip
        metrics = {k: float(v) for k, v in metrics.items()}
        train_s.append(time.perf_counter() - t0)
        step += config.chunk
        for k, v in metrics.items():
            writer.add_scalar(f"train/{k}", v, step)
        row = {"update": step, "wall_s": time.perf_counter() - start, "updates_per_s": config.chunk / train_s[-1],
               **metrics}  # fmt: skip
        if step % config.eval_every == 0 or step == config.updates:
            diag = run_diagnostics(space, params, space_sampler(space), world, held_obs, held_ids,
                                   jax.random.fold_in(k_diag, step))  # fmt: skip
            row["diagnostics"] = diag
            for k, v in _flatten(diag).items():
                writer.add_scalar(f"diag/{k}", v, step)
            log(_diagnostics_line(step, metrics, diag))
        history.append(row)
        progress.update(step, metrics)
    progress.close()
    writer.close()
    steady = train_s[1:] or train_s  # the first chunk includes compilation
    summary = {"env": config.env, "goal_space": config.goal.kind, "updates": step, "data_s": data_s,
               "data_mib": data_bytes / 2**20, "first_chunk_s": train_s[0], "wall_s": time.perf_counter() - start,
               "updates_per_s": config.chunk * len(steady) / sum(steady)}  # fmt: skip
    log(f"{step} updates in {summary['wall_s']:.0f} s ({summary['updates_per_s']:.2f} updates/s after compiling)")
    (config.out / "diagnostics.json").write_text(json.dumps(history[-1]["diagnostics"], indent=1))
    (config.out / "history.json").write_text(json.dumps(history, indent=1))
    (config.out / "summary.json").write_text(json.dumps(summary, indent=1))
    (config.out / "goal_config.json").write_text(json.dumps(dataclasses.asdict(config.goal), indent=1))
    save_params(config.out / "checkpoint", params)
    return space, params, history


def _diagnostics_line(step: int, metrics: dict, diag: dict) -> str:
    held = diag["heldout_pairs"]
    kinds = " ".join(f"{k[4:]} {v:.2f}" for k, v in held.items() if k[4:] in KINDS)
    line = (f"update {step}: acc {metrics.get('acc', float('nan')):.3f}  held-out {held['acc']:.3f} ({kinds})"
            f"  codes {diag['distinct_single_codes']}/{diag['num_ids']}")  # fmt: skip
    if "bag_auc" in diag:
        line += f"  bag {diag['bag_auc']['mean']:.3f}  membership {diag['membership_auc']:.3f}"
    return line


def space_sampler(space):
    """The pair sampler a learned space trains with (the observational baseline has none: use the default)."""
    from learn.energy.pairs import PairSampler

    return getattr(space, "sampler", PairSampler())


def save_params(path: Path, params) -> None:
    """Save parameters with orbax (atomic; replaces an older checkpoint at ``path``)."""
    import orbax.checkpoint as ocp

    path = path.absolute()
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path, params, force=True)


def load_params(path: Path, like):
    """Restore parameters saved by :func:`save_params` into the structure of ``like``."""
    import orbax.checkpoint as ocp

    with ocp.StandardCheckpointer() as ckpt:
        return ckpt.restore(Path(path).absolute(), like)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        else:
            out[f"{prefix}{k}"] = float(v)
    return out


class _Progress:
    """A rich progress bar over updates (silent when ``config.progress`` is off)."""

    def __init__(self, config: TrainConfig):
        self.bar = None
        if config.progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("goal model"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                                TextColumn("{task.fields[info]}"), TimeRemainingColumn())  # fmt: skip
            self.bar.start()
            self.task = self.bar.add_task("train", total=config.updates, info="")

    def update(self, step, metrics):
        if self.bar:
            info = f"loss {metrics['loss']:.3f} acc {metrics.get('acc', float('nan')):.3f}"
            self.bar.update(self.task, completed=step, info=info)

    def close(self):
        if self.bar:
            self.bar.stop()


def parse(argv: list[str] | None = None) -> TrainConfig:
    """The CLI: ``--env`` picks the defaults (``DEFAULTS[env]``), the other flags override them."""
    import argparse
    import sys

    import tyro

    argv = sys.argv[1:] if argv is None else list(argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", choices=ENVS, default="gridworld")
    known, _ = pre.parse_known_args(argv)
    return tyro.cli(TrainConfig, default=DEFAULTS[known.env], args=argv, description=__doc__)


def main(argv: list[str] | None = None):
    """CLI entry point."""
    train(parse(argv))


if __name__ == "__main__":
    main()
