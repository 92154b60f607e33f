"""Checkpoints for both trainers (goal model and CRL), with orbax.

- :func:`save_params` / :func:`load_params`: one parameter pytree (a trained goal model), atomic.
- :func:`save_checkpoint` / :func:`restore_checkpoint`: a whole train state in an orbax ``CheckpointManager``,
  with metadata (the config record, a SHA-256 of every array, the wall time and a curve). A checkpoint that cannot
  be read, fails its checksum or was written with another config is refused with a ``ValueError`` naming its path,
  before anything is written. Orbax commits a checkpoint by an atomic rename: a run killed while saving leaves
  the previous checkpoint as the latest.
- :func:`refuse_existing`: the rule of both trainers that an output folder holding a run is never overwritten.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from learn.distributed import is_key, to_host
from learn.records import differences


def _ocp():
    import orbax.checkpoint as ocp  # imported on use: orbax takes a second to import

    return ocp


def save_params(path: Path, params) -> None:
    """Save parameters with orbax (atomic; replaces an older checkpoint at ``path``)."""
    ocp = _ocp()
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(Path(path).absolute(), params, force=True)


def load_params(path: Path, like, flag: str = ""):
    """Restore parameters saved by :func:`save_params` into the structure of ``like``; a ``ValueError`` naming the
    folder (and ``flag``, the CLI flag that gave it) when they do not fit or cannot be read."""
    ocp = _ocp()
    path = Path(path).absolute()
    where = f"{path}" + (f" (from {flag})" if flag else "")
    try:
        with ocp.StandardCheckpointer() as ckpt:
            return ckpt.restore(path, like)
    except Exception as e:  # orbax and tensorstore raise many types for a missing or mismatched checkpoint
        detail = " ".join(str(e).split())[:300]
        raise ValueError(f"the parameters in {where} do not fit this goal space or cannot be read "
                         f"({type(e).__name__}: {detail})") from e


def refuse_existing(out: Path, markers: tuple[str, ...], resume_hint: str = "") -> None:
    """Raise ``ValueError`` when the folder ``out`` already holds one of ``markers`` (the outputs of a run):
    nothing is overwritten."""
    found = [m for m in markers if (Path(out) / m).exists()]
    if found:
        raise ValueError(f"{out} already holds a run ({', '.join(found)}): {resume_hint}choose another --out; "
                         "nothing was overwritten")


# ------------------------------------------------------------------------------------------ whole train states
def state_to_tree(state) -> dict:
    """A flat ``{"00000": array}`` dict of the state's leaves (PRNG keys as their raw data) for orbax; leaves of
    size 0 (which orbax cannot save) are left out: their shape alone says what they are. Global arrays split over
    several processes are gathered first (every process calls this together and gets the whole state)."""
    leaves = jax.tree.leaves(to_host(state) if jax.process_count() > 1 else state)
    tree = {f"{i:05d}": np.asarray(jax.random.key_data(x) if is_key(x) else x) for i, x in enumerate(leaves)}
    return {k: v for k, v in tree.items() if v.size}


def _templates(like) -> dict:
    out = {}
    for i, x in enumerate(jax.tree.leaves(like)):
        raw = jax.eval_shape(jax.random.key_data, x) if is_key(x) else x
        out[f"{i:05d}"] = np.zeros(raw.shape, raw.dtype)
    return out


def tree_template(like) -> dict:
    """Zero numpy arrays of the shapes and dtypes :func:`state_to_tree` gives for ``like`` (arrays or
    ``ShapeDtypeStruct`` leaves, e.g. from ``jax.eval_shape``): the restore target of a checkpoint."""
    return {k: v for k, v in _templates(like).items() if v.size}


def tree_to_state(tree: dict, like):
    """Inverse of :func:`state_to_tree`, with the structure (and key types) of ``like``. Raises ``ValueError``
    when the leaves' number, shapes or dtypes differ."""
    leaves, treedef = jax.tree.flatten(like)
    template = _templates(like)
    if set(tree) != {k for k, v in template.items() if v.size}:
        raise ValueError(f"checkpoint has {len(tree)} leaves, the state {len(leaves)}: different config?")
    out = []
    for i, ref in enumerate(leaves):
        name = f"{i:05d}"
        value = np.asarray(tree[name]) if name in tree else template[name]
        if value.shape != template[name].shape or value.dtype != template[name].dtype:
            raise ValueError(f"checkpoint leaf {name} is {value.dtype}{list(value.shape)}, the state's "
                             f"{template[name].dtype}{list(template[name].shape)}: different config?")
        value = jnp.asarray(value)
        if is_key(ref):
            value = jax.random.wrap_key_data(value)
            if value.dtype != ref.dtype:
                raise ValueError(f"checkpoint leaf {name} holds {value.dtype} keys, the state {ref.dtype}")
        out.append(value)
    return jax.tree.unflatten(treedef, out)


def tree_digest(tree: dict) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of a :func:`state_to_tree` dict (saved with each
    checkpoint, checked on restore: a damaged file that still reads is caught)."""
    digest = hashlib.sha256()
    for name in sorted(tree):
        value = np.ascontiguousarray(tree[name])
        digest.update(f"{name}:{value.dtype.str}:{value.shape};".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def has_checkpoint(folder: Path) -> bool:
    """Whether ``folder`` (a run's ``ckpt/``) holds a finished checkpoint: a step folder orbax has committed (a
    run killed before its first save leaves the folder empty, or only orbax's temporary step folders)."""
    folder = Path(folder)
    return folder.is_dir() and any(p.is_dir() and p.name.isdigit() for p in folder.iterdir())


def open_manager(folder: Path, read_only: bool = False, max_to_keep: int = 2):
    """An orbax ``CheckpointManager`` over ``folder`` (synchronous saves). A relative ``folder`` is taken from the
    working directory (orbax's array writer refuses relative paths, and failed at the first save)."""
    ocp = _ocp()
    options = ocp.CheckpointManagerOptions(read_only=True) if read_only else ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(folder).absolute(), options=options)


def save_checkpoint(manager, step: int, state, record: dict, wall_s: float, curve: list[dict]) -> None:
    """Save ``state`` as checkpoint ``step`` with its metadata: ``wall_s``, ``curve``, the config ``record`` and the
    SHA-256 of the state's arrays. Orbax writes it into a temporary dir and commits it by renaming: a save
    interrupted at any point leaves the previous checkpoints."""
    ocp = _ocp()
    tree = state_to_tree(state)
    meta = {"wall_s": wall_s, "curve": curve, "config": record, "sha256": tree_digest(tree)}
    manager.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta)),
                 force=True)  # fmt: skip


def restore_checkpoint(manager, step: int, like, record: dict, normalise=None):
    """The state and metadata (``wall_s``, ``curve``, ``config``, ``sha256``) of checkpoint ``step``.

    ``like`` gives the state's structure (``jax.eval_shape`` of an ``init`` is enough); ``record`` is the current
    config's record, which the checkpoint's must equal (after ``normalise(saved record)`` where given: e.g. the
    record rebuilt through its config class, so that a field added since, at its default, is no difference).
    Raises ``ValueError`` naming the checkpoint's path when it cannot be read (a file truncated or missing), when
    its arrays do not match the checksum saved with them, or when it was written with another config; nothing is
    changed on disk.
    """
    ocp = _ocp()
    path = Path(manager.directory) / str(step)
    earlier = sorted(s for s in manager.all_steps() if s < step)
    hint = "nothing was changed; " + (f"delete {path} to resume from step {earlier[-1]}, or " if earlier else "")
    hint += "choose another --out"
    unreadable = f"checkpoint {path} cannot be read (truncated, or a file of it is missing)"
    try:  # the metadata first: a foreign config is named as such, whatever its arrays' shapes
        meta = manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
    except Exception as e:  # orbax / tensorstore raise many types for a damaged checkpoint
        raise ValueError(f"{unreadable}: {type(e).__name__}: {str(e)[:300]}; {hint}") from e
    if not isinstance(meta, dict) or not {"config", "sha256", "wall_s", "curve"} <= set(meta):
        raise ValueError(f"checkpoint {path} has no complete metadata (its meta/ is missing or was written by an "
                         f"older version); {hint}")
    differ = differences(meta["config"] if normalise is None else normalise(meta["config"]), record)
    if differ:
        raise ValueError(f"checkpoint {path} is from another config (fields differing: {', '.join(differ)}); "
                         f"{hint}")
    try:
        restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(tree_template(like))))
    except Exception as e:
        raise ValueError(f"{unreadable}: {type(e).__name__}: {str(e)[:300]}; {hint}") from e
    tree = dict(restored.state)
    if tree_digest(tree) != meta["sha256"]:
        raise ValueError(f"checkpoint {path} is corrupt: its arrays do not match the checksum saved with them; "
                         f"{hint}")
    try:
        state = tree_to_state(tree, like)
    except ValueError as e:
        raise ValueError(f"checkpoint {path}: {e}; {hint}") from e
    return state, meta
