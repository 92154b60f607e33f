"""Train a goal space on diverse data: ``python -m learn.goals.train [--env NAME] [--goal-space KIND] [flags]``.

Diverse data (paper 3.2): random-action trajectories from uniformly drawn states (``Env.diverse_trajectories``).
Each observation gets an identity from the chosen labelling (``--labels``: ``content``, the default, from the
observations alone; ``temporal``, the paper's; ``state``, the simulator's ids, an ablation: ``labels.py``), and
training draws subset pairs labelled by exact containment of those ids (``pairs.py``). Diagnostics on held-out
trajectories are logged to TensorBoard and written to ``diagnostics.json``; the parameters are saved with orbax
(``checkpoint/``) beside ``goal_config.json``, ``history.json`` and ``summary.json``. An output folder that
already holds a goal model is refused: nothing is overwritten. Every ``--ckpt-every`` updates the whole train state
(parameters, optimiser state, history) is checkpointed in ``ckpt/``: ``--resume`` continues a killed run from
its last one (``python -m learn.goals.train ... --resume``, with the same flags), to the result the uninterrupted
run gives.

``--env`` picks the env and its default sizes (images and vectors differ: ``default_config``), ``--goal-space`` the
kind (``lattice``, ``paper``, ``paper_usage``, ``observational``); every other flag overrides a field:
``--env.max-range 3``, ``--goal-space.lattice-dim 128``, ``--updates 1000``.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path
from typing import Annotated

import jax
import jax.numpy as jnp
import numpy as np
import optax
import tyro

import envs
from envs.checks import check_bool, check_choice, check_int, check_positive_int, set_field
from learn.checkpoint import (
    has_checkpoint,
    load_params,
    open_manager,
    refuse_existing,
    restore_checkpoint,
    save_checkpoint,
    save_params,
)
from learn.cli import check_writable, run_cli
from learn.goals import GoalConfig, LatticeConfig, make_goal_config, make_goal_space
from learn.goals.config import goal_config_from_record, goal_config_record
from learn.goals.diagnostics import EMBED_CHUNK, run_diagnostics
from learn.goals.labels import LABELS, Labels, trajectory_ids
from learn.goals.pairs import KINDS
from learn.loops import loop_steps, make_chunk
from learn.records import config_record, from_record, read_record, write_record

OUTPUTS = ("goal_config.json", "checkpoint", "history.json", "summary.json", "diagnostics.json")
"""What a finished run writes; a folder holding any of them is refused as an output."""
RUN_STATE = "ckpt"
"""The folder of an unfinished run's checkpoints (``--resume`` continues from the latest)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Goal-model training on an env's diverse data."""

    env: Annotated[envs.EnvConfig, tyro.conf.AvoidSubcommands] = dataclasses.field(
        default_factory=lambda: envs.make_config(envs.DEFAULT_ENV))
    """The env (its config; ``--env NAME`` picks which)."""
    goal_space: Annotated[GoalConfig, tyro.conf.AvoidSubcommands] = LatticeConfig()
    """The goal space (its config; ``--goal-space KIND`` picks which)."""
    labels: Labels = "content"
    """Where observation identities come from: ``content`` (the observations), ``temporal`` (every step its own,
    the paper's) or ``state`` (the simulator's ids: an ablation)."""
    num_trajectories: int = 2000
    heldout_trajectories: int = 200
    trajectory_length: int = 64
    trajectories_per_update: int = 64
    """Trajectories drawn for each update; pairs are built among them (each observation is encoded once)."""
    image_shift: int = 0
    """Random-shift augmentation of image observations (0: none): every update, each training image is padded by
    this many pixels (edge values) and cropped back to its size at a uniform offset. Labels stay those of the
    unshifted images; held-out diagnostics see them unshifted."""
    updates: int = 3000
    chunk: int = 100
    """Updates per call of the update (one ``lax.scan``: ``learn/loops.py``); also the logging interval."""
    loop_updates: bool | None = None
    """Loop over updates in Python (``True``) rather than scan them (``False``, ``None``: ``learn/loops.py``)."""
    eval_every: int = 1000
    """Updates between diagnostics (at the end of the chunk that reaches a multiple, and at the end)."""
    ckpt_every: int = 500
    """Updates between checkpoints of the whole train state in ``ckpt/`` (at the end of the chunk that reaches a
    multiple; ``--resume`` continues from the latest)."""
    seed: int = 0
    out: Path = Path("runs/goal_model")
    progress: bool = True

    def __post_init__(self):
        if not isinstance(self.env, tuple(envs.CONFIGS.values())):
            raise ValueError(f"env must be an env config ({', '.join(envs.CONFIGS)}), got {self.env!r}")
        check_choice("labels", self.labels, LABELS)
        for what in ("num_trajectories", "heldout_trajectories", "trajectories_per_update", "updates", "chunk",
                     "eval_every", "ckpt_every"):  # fmt: skip
            set_field(self, what, check_positive_int(what, getattr(self, what)))
        set_field(self, "trajectory_length", check_int("trajectory_length", self.trajectory_length, 2))
        set_field(self, "image_shift", check_int("image_shift", self.image_shift, 0))
        if self.image_shift and not self.env.image_observations:
            raise ValueError(f"image_shift ({self.image_shift}) needs image observations; "
                             f"{type(self.env).name}'s are vectors")
        set_field(self, "seed", check_int("seed", self.seed, 0))
        set_field(self, "progress", check_bool("progress", self.progress))
        if self.num_trajectories < 2 or self.heldout_trajectories < 2:
            raise ValueError("num_trajectories and heldout_trajectories must be at least 2 (pairs span two)")
        if self.trajectories_per_update > self.num_trajectories:
            raise ValueError("trajectories_per_update cannot exceed num_trajectories")
        if self.updates % self.chunk:
            raise ValueError(f"updates ({self.updates}) must be a multiple of chunk ({self.chunk})")
        if self.labels == "state" and not envs.ENVS[type(self.env).name].has_observation_ids:
            raise ValueError(f'labels="state" needs the env\'s observation ids, and {type(self.env).name} has none')
        set_field(self, "out", Path(self.out))


def default_config(env_name: str = envs.DEFAULT_ENV, goal_space: str = "lattice") -> TrainConfig:
    """The default config for an env and a goal-space kind. Images: 1000 + 100 trajectories of 64 ``u8`` 64x64
    images (825 MiB; peak RSS while collecting 1.7 GiB) and 8 per update, so that each update encodes 512 images
    through the CNN; vectors: 2000 + 200 trajectories and 64 per update."""
    env = envs.make_config(env_name)
    base = TrainConfig(env=env, goal_space=make_goal_config(goal_space), out=Path("runs/goal_model") / env_name)
    if env.image_observations:
        return dataclasses.replace(base, num_trajectories=1000, heldout_trajectories=100, trajectories_per_update=8,
                                   updates=1000, eval_every=250)  # fmt: skip
    return base


def make_env(config: TrainConfig):
    """The env of ``config`` (one env; diagnostics render and observe through it)."""
    return envs.make(config.env, num_envs=1)


def labelled(config: TrainConfig, obs: jax.Array, state_ids: jax.Array | None, obs_rank: int) -> jax.Array:
    """``int32[N, L]``: the training identities of trajectories ``obs`` under ``config.labels`` (computed in chunks
    of trajectories: content keys of images are float work)."""
    if config.labels != "content":  # no work on the observations
        return trajectory_ids(config.labels, obs, obs_rank, state_ids)
    fn = jax.jit(lambda o: trajectory_ids("content", o, obs_rank, None))
    per = max(1, EMBED_CHUNK * 8 // obs.shape[1])
    return jnp.concatenate([fn(obs[i : i + per]) for i in range(0, obs.shape[0], per)])


def make_data(env, config: TrainConfig, key):
    """Training and held-out diverse trajectories: ``(obs, ids, state_ids)`` each, ``obs: [N, L, *obs_shape]``
    (GridWorld ``f32[N, L, R]``, the maze ``u8[N, L, 64, 64, 3]``), ``ids: int32[N, L]`` under the labelling and
    ``state_ids`` the env's ids (``None`` where it has none)."""
    k_train, k_held = jax.random.split(key)
    out = []
    for k, num in ((k_train, config.num_trajectories), (k_held, config.heldout_trajectories)):
        obs, state_ids = env.diverse_trajectories(k, num, config.trajectory_length)
        out.append((obs, labelled(config, obs, state_ids, len(env.spec.obs_shape)), state_ids))
    return tuple(out)


def shift_images(key: jax.Array, obs: jax.Array, pad: int) -> jax.Array:
    """``obs: [B, L, H, W, C]`` with every image padded by ``pad`` pixels (edge values) and cropped back to ``H x W``
    at its own uniform offset in ``[0, 2 pad]`` along each axis."""
    h, w, c = obs.shape[-3:]
    flat = obs.reshape(-1, h, w, c)
    padded = jnp.pad(flat, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (flat.shape[0], 2), 0, 2 * pad + 1)  # int32[B * L, 2]
    crop = jax.vmap(lambda image, o: jax.lax.dynamic_slice(image, (o[0], o[1], 0), (h, w, c)))(padded, offsets)
    return crop.reshape(obs.shape)


def make_update(space, config: TrainConfig):
    """``(tx, update)``: ``update(params, opt_state, step, key, obs, ids) -> (params, opt_state, metrics)`` runs
    ``config.chunk`` updates (metrics averaged over them). ``step`` counts updates; the warm-up schedule sees
    ``step * env_steps_per_update`` env steps. ``params`` and ``opt_state`` are donated."""
    cfg = config.goal_space
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))
    env_steps_per_update = getattr(cfg, "env_steps_per_update", 1)

    def one(carry, key, obs, ids):
        params, opt_state, step = carry
        k_pick, k_loss = jax.random.split(key)
        pick = jax.random.choice(k_pick, obs.shape[0], (config.trajectories_per_update,), replace=False)
        batch = obs[pick]
        if config.image_shift:
            batch = shift_images(jax.random.fold_in(key, 1), batch, config.image_shift)  # the draws above unchanged
        (loss, metrics), grads = jax.value_and_grad(space.loss, has_aux=True)(
            params, batch, ids[pick], k_loss, step * env_steps_per_update
        )
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state, step + 1), dict(metrics, loss=loss)

    loop = loop_steps(config.loop_updates)
    chunk = make_chunk(one, config.chunk, loop, dict(donate_argnums=0))  # params and optimiser state donated
    mean = jax.jit(lambda m: jax.tree.map(jnp.mean, m))

    def update(params, opt_state, step, key, obs, ids):
        (params, opt_state, _), metrics = chunk((params, opt_state, step), jax.random.split(key, config.chunk), obs,
                                                ids)  # fmt: skip
        return params, opt_state, mean(metrics)

    return tx, update


def reaches_multiple(step: int, chunk: int, every: int) -> bool:
    """Whether the chunk of ``chunk`` updates that ended at ``step`` reached a multiple of ``every``."""
    return step // every > (step - chunk) // every


def resume_record(config: TrainConfig) -> dict:
    """The part of ``config``'s record a resumed run must match: everything but where it writes, how often it
    checkpoints and whether it shows a progress bar."""
    return {k: v for k, v in config_record(config).items() if k not in ("out", "progress", "ckpt_every")}


def train(config: TrainConfig, log=print, resume: bool = False, on_diagnostics=None):
    """Train and return ``(space, params, history)``; writes TensorBoard scalars, ``diagnostics.json``,
    ``history.json``, ``summary.json`` (data size and time, updates/s), ``goal_config.json`` (the space's config;
    ``config.json`` the whole run's) and an orbax checkpoint under ``config.out``. ``resume``: continue the
    unfinished run in ``config.out`` (its ``ckpt/``, made with the same config) from its last checkpoint.
    ``on_diagnostics(step, space, params, diagnostics)``: called at every diagnostics point (e.g. to score the
    space on rewards), before that point's checkpoint: after a resume it may be called again for a step."""
    from tensorboardX import SummaryWriter

    out = config.out
    if resume:
        if (out / "goal_config.json").exists():
            raise ValueError(f"--resume: {out} holds a finished goal model; there is nothing to resume")
        if not has_checkpoint(out / RUN_STATE):
            raise ValueError(f"--resume: {out} holds no goal-model run to resume (no checkpoint in "
                             f"{out / RUN_STATE}); drop --resume to start one there")  # fmt: skip
    else:
        unfinished = (RUN_STATE,) if has_checkpoint(out / RUN_STATE) else ()  # killed before a checkpoint: no run
        refuse_existing(out, OUTPUTS + unfinished, resume_hint="pass --resume to continue an unfinished run, or ")
    check_writable(out)
    env = make_env(config)
    space = make_goal_space(config.goal_space, env.spec.obs_shape)
    key = jax.random.key(config.seed)
    k_data, k_init, k_train, k_diag = jax.random.split(key, 4)
    start = time.perf_counter()
    (obs, ids, _), (held_obs, held_ids, held_state) = make_data(env, config, k_data)
    jax.block_until_ready((obs, ids, held_obs, held_ids))
    data_s = time.perf_counter() - start
    data_bytes = obs.nbytes + held_obs.nbytes
    log(f"{env.name}: {obs.shape[0]} + {held_obs.shape[0]} trajectories of {obs.shape[1]} ({obs.dtype}, "
        f"{data_bytes / 2**20:.0f} MiB, {len(np.unique(np.asarray(ids)))} distinct {config.labels} ids) in "
        f"{data_s:.1f} s")  # fmt: skip
    world = env.probe_world()
    params = space.init(k_init)
    tx, update = make_update(space, config)
    opt_state = tx.init(params)
    record = resume_record(config)
    manager = open_manager(out / RUN_STATE)
    history = []
    step, wall_offset = 0, 0.0
    if resume:
        try:
            step = manager.latest_step()
            (params, opt_state), meta = restore_checkpoint(manager, step, jax.eval_shape(lambda: (params, opt_state)),
                                                           record)  # fmt: skip
        except ValueError:
            manager.close()
            raise
        history, wall_offset = list(meta["curve"]), float(meta["wall_s"])
        log(f"resumed from update {step} ({wall_offset:.0f} s)")
    writer = SummaryWriter(str(out / "tb"))
    train_s = []  # wall time of each chunk of updates, without diagnostics
    start = time.perf_counter() - wall_offset
    progress = _Progress(config)
    try:
        for i in range(step // config.chunk, config.updates // config.chunk):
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
            if reaches_multiple(step, config.chunk, config.eval_every) or step == config.updates:
                diag = run_diagnostics(space, params, world, held_obs, held_ids, held_state,
                                       jax.random.fold_in(k_diag, step))  # fmt: skip
                row["diagnostics"] = diag
                for k, v in _flatten(diag).items():
                    writer.add_scalar(f"diag/{k}", v, step)
                log(_diagnostics_line(step, metrics, diag))
                if on_diagnostics is not None:
                    on_diagnostics(step, space, params, diag)
            history.append(row)
            progress.update(step, metrics)
            if reaches_multiple(step, config.chunk, config.ckpt_every) and step < config.updates:
                save_checkpoint(manager, step, (params, opt_state), record, row["wall_s"], history)
    finally:  # also when an update or a diagnostics callback raises
        manager.close()
        progress.close()
        writer.close()
    steady = train_s[1:] or train_s  # the first chunk (of this process) includes compilation
    summary = {"env": env.name, "goal_space": space.kind, "labels": config.labels, "updates": step,
               "data_s": data_s, "data_mib": data_bytes / 2**20, "first_chunk_s": train_s[0],
               "wall_s": time.perf_counter() - start,
               "updates_per_s": config.chunk * len(steady) / sum(steady)}  # fmt: skip
    log(f"{step} updates in {summary['wall_s']:.0f} s ({summary['updates_per_s']:.2f} updates/s after compiling)")
    write_record(out / "diagnostics.json", history[-1]["diagnostics"])
    write_record(out / "history.json", history)
    write_record(out / "summary.json", summary)
    write_record(out / "config.json", config_record(config))
    save_params(out / "checkpoint", params)
    write_record(out / "goal_config.json", goal_config_record(config.goal_space))  # last: marks it complete
    shutil.rmtree(out / RUN_STATE, ignore_errors=True)  # finished: the run's state is the model now
    return space, params, history


def load_goal_model(folder: Path, obs_shape: tuple[int, ...], flag: str = "--goal-model"):
    """``(space, params)`` of a goal model saved by :func:`train` in ``folder``; a ``ValueError`` naming the folder
    and ``flag`` when it holds none, its ``goal_config.json`` is broken, or its parameters do not fit
    ``obs_shape``."""
    folder = Path(folder)
    if not (folder / "goal_config.json").is_file() or not (folder / "checkpoint").exists():
        raise ValueError(f"{folder} (from {flag}) holds no goal model: it needs goal_config.json and checkpoint/, "
                         "as python -m learn.goals.train writes them")
    record = read_record(folder / "goal_config.json", flag)
    try:
        space = make_goal_space(goal_config_from_record(record), obs_shape)
    except ValueError as e:
        raise ValueError(f"{folder / 'goal_config.json'} (from {flag}): {e}") from e
    if (folder / "config.json").is_file():  # the run's record says which env's observations it learned
        try:
            trained = from_record(TrainConfig, read_record(folder / "config.json", flag))
            trained_shape = envs.make(trained.env, num_envs=1).spec.obs_shape
        except (TypeError, ValueError):
            trained_shape = None  # an older or foreign record: the parameters' shapes decide below
        if trained_shape is not None and tuple(trained_shape) != tuple(obs_shape):
            raise ValueError(f"the goal model in {folder} (from {flag}) was trained on {type(trained.env).name} "
                             f"observations of shape {tuple(trained_shape)}; this env's are {tuple(obs_shape)}")
    like = space.init(jax.random.key(0))
    return space, load_params(folder / "checkpoint", like, flag)


def _diagnostics_line(step: int, metrics: dict, diag: dict) -> str:
    held = diag["heldout_pairs"]
    kinds = " ".join(f"{k[4:]} {v:.2f}" for k, v in held.items() if k[4:] in KINDS)
    line = (f"update {step}: acc {metrics.get('acc', float('nan')):.3f}  held-out {held['acc']:.3f} ({kinds})"
            f"  codes {diag['distinct_single_codes']}/{diag['num_ids']}")  # fmt: skip
    if diag.get("bag_auc", {}).get("mean") is not None:
        line += f"  bag {diag['bag_auc']['mean']:.3f}"
    if diag.get("membership_auc") is not None:
        line += f"  membership {diag['membership_auc']:.3f}"
    return line


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        elif v is not None:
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
    """The CLI: ``--env`` and ``--goal-space`` pick the defaults (:func:`default_config`), the other flags
    override them."""
    import argparse
    import sys

    from learn.goals.config import CONFIGS

    argv = sys.argv[1:] if argv is None else list(argv)
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--env", choices=sorted(envs.CONFIGS), default=envs.DEFAULT_ENV)
    pre.add_argument("--goal-space", choices=sorted(CONFIGS), default="lattice")
    known, rest = pre.parse_known_args(argv)
    return with_flags(default_config(known.env, known.goal_space), rest)


def with_flags(base: TrainConfig, flags: list[str], prog: str | None = None) -> TrainConfig:
    """``base`` with the CLI's field flags ``flags`` applied (``--updates 1000``, ``--goal-space.lattice-dim 128``);
    the flags ``--env`` and ``--goal-space``, which pick ``base``, are :func:`parse`'s."""
    return tyro.cli(TrainConfig, default=base, args=list(flags), prog=prog, description=__doc__)


def main(argv: list[str] | None = None):
    """CLI entry point (``--resume`` continues an unfinished run in ``--out``): the last line a user sees on a
    refusal is its reason."""
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    resume = "--resume" in argv
    run_cli(lambda: train(parse([a for a in argv if a != "--resume"]), resume=resume))


if __name__ == "__main__":
    main()
