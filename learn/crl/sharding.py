"""Data-parallel CRL training: one mesh axis ``"data"`` over devices (``make_train(..., mesh=make_mesh())``).

What is split along ``data`` and what is not:

============================  ===========================================================================
env state (every leaf)        axis 0 (the env batch ``E``): each device holds and steps ``E / N`` envs
replay buffer arrays          axis 1 (``[C, E, ...]``, the env axis); ``ptr`` / ``count`` replicated
SGD batch, goal trajectories  axis 0 (``B``): each device computes the losses of ``B / N`` rows
parameters, optimiser states  replicated: the gradient of the mean loss is all-reduced by XLA
keys, counters                replicated: every device draws the same random numbers
============================  ===========================================================================

The env step runs under ``jax.shard_map`` (:func:`shard_envs`): the Warp kernels (GridWorld's LiDAR, the maze
and FetchPush renderers) are XLA custom calls, which XLA's SPMD partitioner cannot split (it would all-gather
their inputs and run the whole batch on every device); under ``shard_map`` each device launches them over its
own envs. Everything else (policy, buffer insert, relabeling, SGD) is plain GSPMD with sharding constraints.

Random numbers are drawn from the same keys at their global shapes; with ``jax_threefry_partitionable`` (on by
default since jax 0.5) the values do not depend on the sharding, so a sharded run collects the same
experience and samples the same global SGD batch as one device, and its parameters differ only by the order
of floating-point reductions.

Multi-host: call ``jax.distributed.initialize()`` in every process before anything else touches jax (the training
CLI does with ``--coordinator``, ``--num-processes``, ``--process-id``: ``learn.distributed.initialize``); then
``jax.devices()``
lists every host's devices and :func:`make_mesh` spans them. Values that enter the program from one host (the
seed's key, a restored checkpoint) become global arrays by :func:`place`; :func:`to_host` brings a global array's
whole value to every host (checkpoints, evaluation). On one machine the processes talk through gloo, JAX's CPU
collectives (the README's "Scaling out"; ``tests/test_multihost.py``).
"""

from __future__ import annotations

import re
from collections.abc import Callable

import jax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA = "data"
"""Name of the mesh axis the env batch, the buffer's env axis and the SGD batch are split along."""


def host_device_flags(devices: int | None, flags: str = "") -> str:
    """``XLA_FLAGS`` for a child process on ``devices`` forced host (CPU) devices: ``flags`` (a user's own, e.g.
    ``os.environ.get("XLA_FLAGS", "")``) with any forced device count replaced; ``None``: the count removed (one
    device). XLA reads the flag when the backend starts, so it only takes effect in a process that has not yet
    used jax."""
    kept = " ".join(f for f in flags.split() if "xla_force_host_platform_device_count" not in f)
    if devices is None:
        return kept
    if not isinstance(devices, int) or devices < 1:
        raise ValueError(f"devices must be a positive int or None, got {devices!r}")
    return f"{kept} --xla_force_host_platform_device_count={devices}".strip()


def make_mesh(devices: int = 0) -> Mesh:
    """A 1-D mesh with axis ``"data"`` over the first ``devices`` of ``jax.devices()`` (0: all of them, i.e. the
    local devices, or every host's after ``jax.distributed.initialize``).

    Its axis type is ``Auto``: arrays need no sharding in their types, ``shard_map`` accepts unsharded inputs and
    GSPMD propagates the constraints.
    """
    available = jax.devices()
    n = len(available) if devices == 0 else devices
    if not isinstance(n, int) or not 1 <= n <= len(available):
        raise ValueError(f"devices must be 0 (all) or in 1..{len(available)}, got {devices!r}")
    return jax.make_mesh((n,), (DATA,), axis_types=(jax.sharding.AxisType.Auto,), devices=available[:n])


def split(mesh: Mesh, tree, axis: int = 0):
    """``NamedSharding`` per leaf of ``tree`` (arrays or ``ShapeDtypeStruct``), splitting ``axis`` along
    ``"data"``; leaves with no such axis (scalars) are replicated."""

    def one(x):
        if x.ndim <= axis:
            return NamedSharding(mesh, P())
        return NamedSharding(mesh, P(*(None,) * axis, DATA))

    return jax.tree.map(one, tree)


def replicated(mesh: Mesh, tree):
    """A replicated ``NamedSharding`` per leaf of ``tree``."""
    return jax.tree.map(lambda _: NamedSharding(mesh, P()), tree)


def constrain(tree, shardings):
    """``tree`` with its leaves constrained to ``shardings`` (inside ``jit``: a GSPMD sharding constraint)."""
    return jax.lax.with_sharding_constraint(tree, shardings)


def check_divisible(mesh: Mesh, **sizes: int) -> None:
    """Raise ``ValueError`` unless every size splits evenly over the mesh's devices."""
    for name, size in sizes.items():
        if size % mesh.size:
            raise ValueError(f"{name} ({size}) must be a multiple of the number of devices ({mesh.size})")


class ShardedEnv:
    """An env stepped per device: ``step`` runs under ``jax.shard_map`` on each device's share of the batch,
    through the env's ``for_devices`` copy (so its Warp kernels launch once per device over that device's envs);
    ``reset`` is the whole env's (plain GSPMD). Has what ``envs.rollout`` needs."""

    def __init__(self, env, mesh: Mesh):
        self.env, self.spec, self.num_envs = env, env.spec, env.num_envs
        self._step = shard_envs(env.for_devices(mesh.size).step, mesh)

    def reset(self, key: jax.Array):
        return self.env.reset(key)

    def step(self, state, action: jax.Array):
        return self._step(state, action)


def shard_envs(fn: Callable, mesh: Mesh) -> Callable:
    """``fn(*args)`` run under ``jax.shard_map``: every argument and output split along axis 0 over ``"data"``.

    ``fn`` sees each device's block (e.g. an env's ``step`` built for ``num_envs / N`` envs). Warp custom calls
    inside it launch once per device over that device's block.
    """

    def sharded(*args):
        specs = tuple(P(DATA) for _ in args)
        # Every output is per device by construction (no replicated outputs to check), as in FetchPush's physics.
        return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(DATA), check_vma=False)(*args)

    return sharded


class DataParallel:
    """Where training data lives on a mesh's ``"data"`` axis, as sharding constraints for jitted code.

    Without a mesh, or with a one-device mesh, every method is the identity and ``mesh`` is ``None``: the
    single-device program is exactly the one without sharding.
    """

    def __init__(self, mesh: Mesh | None):
        self.mesh = mesh if mesh is not None and mesh.size > 1 else None

    @property
    def size(self) -> int:
        """Number of devices the data is split over (1 without a mesh)."""
        return 1 if self.mesh is None else self.mesh.size

    def rows(self, tree):
        """``tree`` constrained to be split along axis 0 (env batch, SGD batch)."""
        return tree if self.mesh is None else constrain(tree, split(self.mesh, tree))

    def columns(self, tree):
        """``tree`` constrained to be split along axis 1 (the buffer's env axis; scalars replicated)."""
        return tree if self.mesh is None else constrain(tree, split(self.mesh, tree, axis=1))


COLLECTIVES = ("all-gather", "all-reduce", "reduce-scatter", "collective-permute", "all-to-all", "collective-broadcast")
"""HLO opcodes that make every device of a replica group wait for the others (and their ``-start`` forms)."""


def collectives_in_branches(hlo: str) -> list[str]:
    """The collectives a compiled program (``jitted.lower(...).compile().as_text()``) runs inside a
    ``conditional``'s branches, at any depth (fusions, loops and calls within a branch included), as
    ``"<computation>: <instruction name> = <opcode>"``; ``[]`` for a program without any.

    XLA:CPU executes independent operations of one program concurrently on a small thread pool: a branch's
    collective that does not depend on another collective may start first on one device and second on the
    other, and with the pool's threads all blocked in the two waits the devices never meet (seen as a 40 s
    "only 1 of 2 threads arrived" abort on a loaded 2-core machine). Data-parallel training keeps this list
    empty (``tests/test_sharding.py``).
    """
    bodies: dict[str, list[str]] = {}  # computation name -> its instruction lines
    name = None
    for line in hlo.splitlines():
        head = re.match(r"^(?:ENTRY )?%([\w.\-]+) ", line)
        if head:
            name = head.group(1)
            bodies[name] = []
        elif name is not None and line.startswith("  "):
            bodies[name].append(line)
    ref = r"%([\w.\-]+)"

    def branches(line: str) -> list[str]:
        groups = re.findall(r"branch_computations=\{([^}]*)\}", line)
        pairs = re.findall(r"(?:true|false)_computation=" + ref, line)
        return [c for g in groups for c in re.findall(ref, g)] + pairs

    def callees(line: str) -> list[str]:
        return re.findall(r"(?:calls|to_apply|body|condition)=" + ref, line) + branches(line)

    opcode = re.compile(r"^\s*%[\w.\-]+ = .*? ((?:" + "|".join(COLLECTIVES) + r")(?:-start)?)\(")
    todo = [c for lines in bodies.values() for line in lines if " conditional(" in line for c in branches(line)]
    seen, found = set(), []
    while todo:
        comp = todo.pop()
        if comp in seen or comp not in bodies:
            continue
        seen.add(comp)
        for line in bodies[comp]:
            op = opcode.match(line)
            if op:
                found.append(f"{comp}: {line.split(' = ')[0].strip()} = {op.group(1)}")
            todo.extend(callees(line))
    return sorted(found)
