"""Which dtype the backward matmuls of `matmul_dtype=bfloat16` should run in (NOTES.md, attempt 16).

`python benchmarks/bf16_backward.py [repeats=5] [updates=100]` times one TD3fG update at 256-512-256,
batch 256, alternately in rounds, in four versions of the Dense matmul:
- f32: the default;
- bf16, the package's (`networks.bf16_matmul`): bf16 forward, f32 gradients from the rounded operands;
- bf16, JAX's own derivative of a bf16 dot (the package's rule before session 7), which rounds every
  gradient to bf16;
- bf16 backward: the two backward dots also on bf16 operands (the cotangent rounded to bf16), with
  the weight-gradient operand transposed behind an optimization barrier, so that XLA:CPU hands that
  dot to XNNPACK instead of converting it to f32.
"""
from __future__ import annotations

import os
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as bench  # noqa: E402
from td3fg_jax import networks  # noqa: E402


def jax_rule_dot(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kwargs):
    return jax.lax.dot_general(lhs.astype(jnp.bfloat16), rhs.astype(jnp.bfloat16), dimension_numbers,
                               preferred_element_type=jnp.float32)


@jax.custom_vjp
def all_bf16_matmul(x, kernel):
    return networks.bf16_matmul(x, kernel)


def _all_bf16_backward(residuals, g):
    x16, kernel16 = residuals
    g16 = g.astype(jnp.bfloat16)
    dx = jax.lax.dot_general(g16, kernel16, (((g.ndim - 1,), (1,)), ((), ())), preferred_element_type=jnp.float32)
    x_t = jax.lax.optimization_barrier(x16.reshape(-1, x16.shape[-1]).T)
    dkernel = jax.lax.dot_general(x_t, g16.reshape(-1, g.shape[-1]), (((1,), (0,)), ((), ())),
                                  preferred_element_type=jnp.float32)
    return dx, dkernel


all_bf16_matmul.defvjp(networks._bf16_matmul_forward, _all_bf16_backward)


def with_dot(dot_general):
    """networks.dense, with every Dense layer on `dot_general`."""
    return lambda features, matmul_dtype="float32", **kwargs: nn.Dense(features, dot_general=dot_general, **kwargs)


if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    repeats, updates = int(options.get("repeats", 5)), int(options.get("updates", 100))
    bench.train.enable_compilation_cache()
    loops = {"f32": bench.make_update_loop((256, 512, 256), 256, updates),
             "bf16, the package's (f32 gradients)": bench.make_update_loop(
                 (256, 512, 256), 256, updates, overrides=("matmul_dtype=bfloat16",))}
    package_dense = networks.dense
    for name, dot in (("bf16, JAX's own rule (gradients rounded to bf16)", jax_rule_dot),
                      ("bf16 backward dots too", lambda lhs, rhs, *a, **k: all_bf16_matmul(lhs, rhs))):
        networks.dense = with_dot(dot)
        loops[name] = bench.make_update_loop((256, 512, 256), 256, updates)
    networks.dense = package_dense
    calls = {name: (lambda m=m, s=s: m(s), updates) for name, (m, s, _) in loops.items()}
    rates = bench.alternating_rates(calls, repeats)
    info = bench.machine()
    print("Command: `python benchmarks/bf16_backward.py > benchmarks/BF16_BACKWARD.md`. Discussion: NOTES.md, "
          "attempt 16.\n")
    print(f"# one TD3fG update, 256-512-256, batch 256, {repeats} alternating rounds of {updates} updates; "
          f"{info['cpu']}, {info['cores']} cores, jax {info['jax']}, {info['date']}")
    print("| matmul | updates/s |\n|---|---|")
    for name, r in rates.items():
        print(f"| {name} | {np.median(r):.1f} [{min(r):.1f}-{max(r):.1f}] |", flush=True)
