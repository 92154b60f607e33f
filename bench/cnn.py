"""Nature CNN and image decoder throughput: ``python -m bench.cnn [--batch 384] [--decoder-batch 32]
[--scan-batch 128] [--repeats 10] [--out runs/bench/cnn.json]``.

Measures in one process, interleaved, best of ``--repeats``:

- ``matmul``: float32 ``x @ y`` GFLOP/s at 4096x4096x4096 (the machine's rate) and at the shapes of the CNN's
  four layers at ``--batch`` (``learn/nets.py``'s matmul formulation);
- ``cnn``: forward + backward (gradient of the parameters, ``u8`` 64x64x3 images) of ``NatureCNN`` with
  ``impl="conv"`` (the reference: ``nn.Conv``) and ``impl="matmul"``, images/s and GFLOP/s;
- ``decoder``: the same for ``ImageDecoder`` (``nn.ConvTranspose`` against sub-pixel matmuls) at
  ``--decoder-batch``;
- ``scan`` (``--scan-batch`` > 0): 3 CNN updates on ``--scan-batch`` images gathered from a carried data set,
  scanned by ``lax.scan`` against a Python loop over one jitted update (XLA's CPU convolutions are many times
  slower inside a scan).

FLOPs are counted as 2 x multiply-adds of the convolutions and dense layers of the reference (full VALID outputs),
forward; forward + backward counts 3 x forward (a weight and an input gradient per layer; the first layer's input
gradient is not needed for pixels, so the work done is ~2.6 x forward). Ratios: ``speedup`` (matmul over
reference images/s) and ``fraction_of_matmul`` (the fast CNN's GFLOP/s over the 4096^3 matmul's). The JSON also
has the 1-minute load average at the start and the end (this CPU is shared), the minor page faults per call, and
the allocator / XLA environment variables (large fresh buffers are page-faulted on every call).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from learn.cli import check_writable_file, start_command
from learn.host import allocator
from learn.nets import ImageDecoder, NatureCNN


def cnn_flops(h: int = 64, w: int = 64, c: int = 3, features: int = 256) -> int:
    """Forward FLOPs (2 x multiply-adds) of one image through the reference Nature CNN."""
    flops, size = 0, (h, w, c)
    for out, k, s in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
        oh, ow = (size[0] - k) // s + 1, (size[1] - k) // s + 1
        flops += 2 * oh * ow * out * k * k * size[2]
        size = (oh, ow, out)
    return flops + 2 * size[0] * size[1] * size[2] * features


def decoder_flops(g: int, features: int = 64) -> int:
    """Forward FLOPs of one image through the reference decoder: Dense, then each transposed convolution's
    multiply-adds on the non-zero inputs (``k*k/s^2`` taps per output)."""
    flops = 2 * g * 8 * 8 * features
    for h, cin, cout, k in ((16, 64, 64, 4), (32, 64, 32, 4), (64, 32, 3, 8)):
        flops += 2 * h * h * cout * cin * k * k // 4
    return flops


def timed(fns: dict, args: dict, repeats: int) -> dict:
    """Interleaved best-of-``repeats`` seconds per call (after one warm-up call each) and minor page faults."""
    for name, f in fns.items():
        jax.block_until_ready(f(*args[name]))
    best = {name: float("inf") for name in fns}
    faults = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, f in fns.items():
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            start = time.perf_counter()
            jax.block_until_ready(f(*args[name]))
            best[name] = min(best[name], time.perf_counter() - start)
            faults[name] = min(faults[name], resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    return {name: (best[name], faults[name]) for name in fns}


def matmul_rates(batch: int, repeats: int) -> list[dict]:
    """GFLOP/s of ``x @ y`` at 4096^3 and at the matmul formulation's four forward products."""
    shapes = [(4096, 4096, 4096), (batch * 196, 192, 32), (batch * 36, 512, 64), (batch * 16, 576, 64),
              (batch, 1024, 256)]  # fmt: skip
    fns, args = {}, {}
    for i, (m, k, n) in enumerate(shapes):
        kx, ky = jax.random.split(jax.random.key(i))
        fns[i] = jax.jit(jnp.matmul)
        args[i] = (jax.random.normal(kx, (m, k)), jax.random.normal(ky, (k, n)))
    times = timed(fns, args, repeats)
    return [{"m": m, "k": k, "n": n, "gflops": 2 * m * k * n / times[i][0] / 1e9} for i, (m, k, n) in enumerate(shapes)]


def grad_fns(modules: dict, params, x, loss):
    """Jitted parameter gradients of ``loss(module.apply(params, x))`` per module."""
    return {name: jax.jit(jax.grad(lambda p, x, m=m: loss(m.apply(p, x)))) for name, m in modules.items()}


def bench_cnn(batch: int, repeats: int) -> dict:
    """Forward + backward of the reference and the matmul Nature CNN on ``batch`` u8 64x64x3 images."""
    x = jnp.asarray(np.random.default_rng(0).integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8))
    modules = {"conv": NatureCNN(impl="conv"), "matmul": NatureCNN(impl="matmul")}
    params = modules["conv"].init(jax.random.key(0), x[:1])
    times = timed(grad_fns(modules, params, x, lambda y: jnp.sum(y**2)), {k: (params, x) for k in modules}, repeats)
    flops = 3 * cnn_flops() * batch
    rows = {name: {"images_per_s": batch / t, "gflops": flops / t / 1e9, "ms": 1e3 * t, "page_faults": int(pf)}
            for name, (t, pf) in times.items()}  # fmt: skip
    return {"batch": batch, "flops_per_image_forward": cnn_flops(), **rows}


def bench_decoder(batch: int, repeats: int, g_dim: int = 256) -> dict:
    """Forward + backward of the reference and the matmul ImageDecoder (squared error to a target image)."""
    g = jax.random.normal(jax.random.key(0), (batch, g_dim))
    target = jax.random.uniform(jax.random.key(1), (batch, 64, 64, 3))
    modules = {"conv": ImageDecoder(impl="conv"), "matmul": ImageDecoder(impl="matmul")}
    params = modules["conv"].init(jax.random.key(2), g[:1])
    fns = grad_fns(modules, params, g, lambda y: jnp.mean((y - target) ** 2))
    times = timed(fns, {k: (params, g) for k in modules}, repeats)
    flops = 3 * decoder_flops(g_dim) * batch
    rows = {name: {"images_per_s": batch / t, "gflops": flops / t / 1e9, "ms": 1e3 * t, "page_faults": int(pf)}
            for name, (t, pf) in times.items()}  # fmt: skip
    return {"batch": batch, "flops_per_image_forward": decoder_flops(g_dim), **rows}


def bench_scan(batch: int, steps: int = 3) -> dict:
    """ms per CNN update (SGD on the parameter gradient, ``batch`` images gathered from a carried data set, as the
    goal model's update does), scanned against looped, per formulation."""
    data = jnp.asarray(np.random.default_rng(1).integers(0, 256, (4 * batch, 64, 64, 3), dtype=np.uint8))
    out = {}
    for name in ("conv", "matmul"):
        module = NatureCNN(impl=name)
        params = module.init(jax.random.key(0), data[:1])

        def one(carry, key, module=module):
            p, data = carry
            pick = jax.random.choice(key, data.shape[0], (batch,), replace=False)
            g = jax.grad(lambda p: jnp.sum(module.apply(p, data[pick]) ** 2))(p)
            return (jax.tree.map(lambda a, b: a - 1e-6 * b, p, g), data), None

        scanned = jax.jit(lambda p, data, key, one=one: jax.lax.scan(one, (p, data), jax.random.split(key, steps))[0])
        single = jax.jit(lambda p, data, key, one=one: one((p, data), key)[0])

        def looped(p, data, key, single=single):
            carry = (p, data)
            for k in jax.random.split(key, steps):
                carry = single(*carry, k)
            return carry

        same = (params, data, jax.random.key(2))
        times = timed({"scan": scanned, "loop": looped}, {"scan": same, "loop": same}, repeats=2)
        out[name] = {k: 1e3 * t / steps for k, (t, _) in times.items()}
        out[name]["scan_over_loop"] = out[name]["scan"] / out[name]["loop"]
    return {"batch": batch, "steps": steps, "ms_per_update": out}


def main(argv=None) -> dict:
    """CLI entry point."""
    start_command()  # a command starts here (learn/cli.py)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=384)
    parser.add_argument("--decoder-batch", type=int, default=32, help="0: skip the decoder")
    parser.add_argument("--scan-batch", type=int, default=128, help="0: skip the lax.scan check")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/cnn.json"))
    args = parser.parse_args(argv)
    if args.out:
        check_writable_file(args.out)  # before the benchmark, not after it
    load = os.getloadavg()[0]
    env = {k: v for k, v in os.environ.items() if k.startswith(("MALLOC_", "GLIBC_TUNABLES", "XLA_FLAGS"))}
    rates = matmul_rates(args.batch, args.repeats)
    for r in rates:
        print(f"matmul {r['m']:>6}x{r['k']:<5}x{r['n']:<5} {r['gflops']:7.1f} GFLOP/s", flush=True)
    matmul_gflops = rates[0]["gflops"]
    cnn = bench_cnn(args.batch, args.repeats)
    cnn["speedup"] = cnn["matmul"]["images_per_s"] / cnn["conv"]["images_per_s"]
    cnn["fraction_of_matmul"] = cnn["matmul"]["gflops"] / matmul_gflops
    for name in ("conv", "matmul"):
        row = cnn[name]
        print(f"cnn {name:<6} batch {args.batch}: {row['images_per_s']:8.0f} images/s {row['gflops']:7.1f} GFLOP/s "
              f"({row['page_faults']} page faults per call)", flush=True)  # fmt: skip
    print(f"cnn speedup {cnn['speedup']:.2f}x, {100 * cnn['fraction_of_matmul']:.0f}% of the matmul rate", flush=True)
    result = {"bench": "cnn", "allocator": allocator(), "load_avg_1m": load, "env": env,
              "device": str(jax.devices()[0]), "matmul_gflops": matmul_gflops, "matmul": rates, "cnn": cnn}  # fmt: skip
    if args.decoder_batch:
        dec = bench_decoder(args.decoder_batch, max(2, args.repeats // 3))
        dec["speedup"] = dec["matmul"]["images_per_s"] / dec["conv"]["images_per_s"]
        for name in ("conv", "matmul"):
            print(f"decoder {name:<6} batch {args.decoder_batch}: {dec[name]['images_per_s']:8.1f} images/s "
                  f"{dec[name]['gflops']:7.1f} GFLOP/s", flush=True)  # fmt: skip
        print(f"decoder speedup {dec['speedup']:.2f}x", flush=True)
        result["decoder"] = dec
    if args.scan_batch:
        scan = bench_scan(args.scan_batch)
        for name, row in scan["ms_per_update"].items():
            print(f"scan {name:<6} batch {args.scan_batch}: loop {row['loop']:8.1f} ms/update, lax.scan "
                  f"{row['scan']:8.1f} ms/update ({row['scan_over_loop']:.2f}x)", flush=True)  # fmt: skip
        result["scan"] = scan
    result["load_avg_1m_end"] = os.getloadavg()[0]
    print(json.dumps({"speedup": cnn["speedup"], "fraction_of_matmul": cnn["fraction_of_matmul"],
                      "load_avg_1m": [load, result["load_avg_1m_end"]]}))  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
