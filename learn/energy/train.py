"""Train a goal space on diverse data: ``python -m learn.energy.train --env gridworld [options]``.

Diverse data (paper 3.2): uniformly drawn starts strung into trajectories by a random-walk policy. Training
draws subset pairs from those trajectories (``learn/energy/pairs.py``); diagnostics on held-out trajectories
are logged to TensorBoard and written to ``diagnostics.json``; the parameters are saved with orbax.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import optax

import envs
from learn.energy import make_goal_space
from learn.energy.config import GoalModelConfig
from learn.energy.diagnostics import CellWorld, run_diagnostics


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Goal-model training on an env's diverse data."""

    env: Literal["gridworld"] = "gridworld"
    max_range: float = 20.0
    """GridWorld LiDAR range in cells (20: long range; 3: short range)."""
    num_rays: int = 32
    layout: str = "four_rooms"
    goal: GoalModelConfig = GoalModelConfig()
    num_trajectories: int = 2000
    heldout_trajectories: int = 200
    trajectory_length: int = 64
    trajectories_per_update: int = 64
    """Trajectories drawn for each update; pairs are built among them."""
    updates: int = 3000
    chunk: int = 100
    """Updates per jitted call (one ``lax.scan``)."""
    eval_every: int = 1000
    seed: int = 0
    out: Path = Path("runs/goal_model")
    progress: bool = True

    def __post_init__(self):
        envs.core.check_choice("env", self.env, ("gridworld",))
        for what in ("num_trajectories", "heldout_trajectories", "trajectory_length", "trajectories_per_update",
                     "updates", "chunk", "eval_every"):  # fmt: skip
            value = getattr(self, what)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{what} must be a positive int, got {value!r}")
        if self.trajectories_per_update > self.num_trajectories:
            raise ValueError("trajectories_per_update cannot exceed num_trajectories")
        if self.updates % self.chunk:
            raise ValueError(f"updates ({self.updates}) must be a multiple of chunk ({self.chunk})")


def make_env(config: TrainConfig):
    return envs.make(config.env, num_envs=1, max_range=config.max_range, num_rays=config.num_rays,
                     layout=config.layout)  # fmt: skip


def make_data(env, config: TrainConfig, key):
    """Training and held-out random walks: ``(obs, ids)`` pairs ``f32[N, L, R]``, ``int32[N, L]``."""
    k_train, k_held = jax.random.split(key)
    train_obs, _, train_ids = env.random_walks(k_train, config.num_trajectories, config.trajectory_length)
    held_obs, _, held_ids = env.random_walks(k_held, config.heldout_trajectories, config.trajectory_length)
    return (train_obs, train_ids), (held_obs, held_ids)


def make_update(space, config: TrainConfig):
    """``(params, opt_state, step, key, data) -> (params, opt_state, metrics)``: ``config.chunk`` updates in one
    jit. ``step`` counts updates; the warm-up schedule sees ``step * env_steps_per_update`` env steps."""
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

    def chunk(params, opt_state, step, key, obs, ids):
        (params, opt_state, step, _, _), metrics = jax.lax.scan(
            one, (params, opt_state, step, obs, ids), jax.random.split(key, config.chunk)
        )
        return params, opt_state, jax.tree.map(jnp.mean, metrics)

    return tx, jax.jit(chunk, donate_argnums=(0, 1))


def train(config: TrainConfig, log=print):
    """Train and return ``(space, params, history)``; writes TensorBoard scalars, ``diagnostics.json`` and an
    orbax checkpoint under ``config.out``."""
    from tensorboardX import SummaryWriter

    config.out.mkdir(parents=True, exist_ok=True)
    env = make_env(config)
    space = make_goal_space(config.goal, env.spec.obs_shape)
    key = jax.random.key(config.seed)
    k_data, k_init, k_train, k_diag = jax.random.split(key, 4)
    (obs, ids), (held_obs, held_ids) = make_data(env, config, k_data)
    world = CellWorld.from_gridworld(env)
    params = space.init(k_init)
    tx, update = make_update(space, config)
    opt_state = tx.init(params)
    writer = SummaryWriter(str(config.out / "tb"))
    history = []
    start = time.perf_counter()
    progress = _Progress(config)
    step = 0
    for i in range(config.updates // config.chunk):
        params, opt_state, metrics = update(params, opt_state, jnp.int32(step), jax.random.fold_in(k_train, i),
                                            obs, ids)  # fmt: skip
        step += config.chunk
        metrics = {k: float(v) for k, v in metrics.items()}
        for k, v in metrics.items():
            writer.add_scalar(f"train/{k}", v, step)
        row = {"update": step, "wall_s": time.perf_counter() - start, **metrics}
        if step % config.eval_every == 0 or step == config.updates:
            diag = run_diagnostics(space, params, space_sampler(space), world, held_obs, held_ids,
                                   jax.random.fold_in(k_diag, step))  # fmt: skip
            row["diagnostics"] = diag
            for k, v in _flatten(diag).items():
                writer.add_scalar(f"diag/{k}", v, step)
            log(f"update {step}: acc {metrics.get('acc', float('nan')):.3f}"
                f"  held-out {diag['heldout_pairs']['acc']:.3f}"
                f"  codes {diag['distinct_single_codes']}/{diag['num_cells']}  bag {diag['bag_auc']['mean']:.3f}"
                f"  membership {diag['membership_auc']:.3f}")  # fmt: skip
        history.append(row)
        progress.update(step, metrics)
    progress.close()
    writer.close()
    (config.out / "diagnostics.json").write_text(json.dumps(history[-1]["diagnostics"], indent=1))
    (config.out / "history.json").write_text(json.dumps(history, indent=1))
    (config.out / "goal_config.json").write_text(json.dumps(dataclasses.asdict(config.goal), indent=1))
    save_params(config.out / "checkpoint", params)
    return space, params, history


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


def main():
    import tyro

    config = tyro.cli(TrainConfig)
    train(config)


if __name__ == "__main__":
    main()
