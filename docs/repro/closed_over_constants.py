"""jaxlib 0.10.2 on the CPU: a jitted function that closes over arrays sometimes compiles to an executable that
computes NaN from them. ``python docs/repro/closed_over_constants.py [--compiles 200] [--as-args] [--numpy]``.

Each round builds the same jitted function afresh: the actor loss of ``tests/test_crl.py``'s free-bits test (a
small CRL critic and actor; the critic's state-action encoder zeroed, so every action has the same Q), with the
critic's parameters and the batch closed over, on the same inputs. A bad executable stays bad (calling it again
gives NaN again), eager evaluation on the same arrays is finite, and the optimised HLO of bad and good
executables is the same text. On a 2-core CPU with nothing else running:

- closed over: 14 of 200 compiles gave NaN; closed over as numpy arrays (``--numpy``): 14 of 200;
- passed as arguments (``--as-args``): 0 of 200;
- the same loss with the dot-product energy, or without zeroing the state-action encoder: 0 of 150 each (a
  script, not kept), so the trigger needs the L2 energy of a ``phi`` that is constant zero;
- for the gradient of this loss: 2-4 of 100 closed over, 9 of 100 with ``JAX_EMBEDDED_CONSTANTS_MAX_BYTES=100000000``
  (every closed-over array embedded in the program), 1 of 100 with
  ``XLA_FLAGS=--xla_disable_hlo_passes=constant_folding``, 0 of 300 with ``JAX_USE_SIMPLIFIED_JAXPR_CONSTANTS=1``
  (which hoists closed-over constants into arguments, but then rejects them inside ``shard_map``:
  ``tests/test_fetchpush.py``'s sharded step fails with it).

The project passes parameters to jitted functions as arguments (docs/architecture.md, "Closed-over arrays").
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import DiscreteActions
from learn.crl.config import LossConfig, NetworkConfig
from learn.crl.losses import actor_loss
from learn.crl.networks import init_params, make_nets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compiles", type=int, default=100)
    parser.add_argument("--as-args", action="store_true", help="pass the arrays as arguments instead")
    parser.add_argument("--numpy", action="store_true", help="close over numpy copies of the arrays")
    args = parser.parse_args()
    loss = LossConfig(free_bits=1.0, kl_coef=1.0)
    nets = make_nets(NetworkConfig(critic_hidden=(32,), actor_hidden=(32,)), DiscreteActions(4))
    obs, goal = jax.random.normal(jax.random.key(0), (64, 6)), jax.random.normal(jax.random.key(1), (64, 6))
    params = init_params(nets, jax.random.key(2), obs, goal, loss)
    params = params.replace(sa=jax.tree.map(jnp.zeros_like, params.sa))  # every action the same Q
    actor = jax.tree_util.tree_map_with_path(
        lambda p, x: x * 30.0 if "Dense_1" in jax.tree_util.keystr(p) else x, params.actor)  # a peaked policy
    if args.numpy:
        params, obs, goal = jax.tree.map(np.asarray, (params, obs, goal))
    bad = []
    for i in range(args.compiles):
        if args.as_args:
            fn = jax.jit(lambda a, p, s, g: actor_loss(nets, a, p, s, g, None, loss)[0])
            value = fn(actor, params, obs, goal)
        else:
            fn = jax.jit(lambda a: actor_loss(nets, a, params, obs, goal, None, loss)[0])
            value = fn(actor)
        if not bool(jnp.isfinite(value)):
            bad.append(i)
    how = "as arguments" if args.as_args else "closed over" + (" (numpy)" if args.numpy else "")
    print(f"jax {jax.__version__}, {how}: "
          f"{len(bad)} of {args.compiles} compiles gave NaN (rounds {bad})")  # fmt: skip


if __name__ == "__main__":
    main()
