"""Maps over rows (seeds, envs of a seed, evaluation episodes) that XLA:CPU compiles well, and a
0-or-1-trip branch that does not copy the train state. Used by the update (agent), the chunk and
the evaluator (program) and the BC pretrainer (bc).
"""
from __future__ import annotations

import jax
import jax.extend.core as jax_core
import jax.numpy as jnp


def run_if(predicate, step, state):
    """`step(state) -> (state, metrics)` when `predicate`, else `(state, zeros like its metrics)`.

    A while loop of 0 or 1 trips rather than `lax.cond`, whose operand would be the whole state
    (networks, optimiser moments, replay buffer) and which XLA:CPU may copy; the loop updates its
    carry in place (benchmarks/HISTORY.md, row 8). With an unbatched predicate it stays a real
    branch under vmap, so skipped steps cost nothing.

    `step` is traced once: its jaxpr gives the metrics' shapes and is the loop's body. Tracing it
    for the shapes (eval_shape) and again for the body doubled the Python tracing of the update,
    and the policy-delayed actor step, a run_if inside the update's, was traced four times.
    """
    traced, shapes = jax.make_jaxpr(step, return_shape=True)(state)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes[1])
    body = jax_core.jaxpr_as_fun(traced)
    outputs = jax.tree.structure(shapes)
    return jax.lax.fori_loop(0, jnp.asarray(predicate, jnp.int32),
                             lambda _, carry: jax.tree.unflatten(outputs, body(*jax.tree.leaves(carry[0]))),
                             (state, zeros))


def vmap_rows(fn, in_axes=0):
    """jax.vmap(fn, in_axes) over leading axes (in_axes: 0 or None per argument), except that an
    axis of size 1 is dropped and `fn` runs unbatched, its outputs given the axis back.

    XLA:CPU compiles a size-1 batch axis into slower code than none at all: under it, a SAC update
    with LayerNorm critics ran 1.56x slower, a halfcheetah MJX step 2.8x slower, and a halfcheetah
    TD3 training chunk 1.15x slower (benchmarks/HISTORY.md, row 18). One seed and
    one env per seed are the common case, so every per-seed and per-env map goes through here."""
    def mapped(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        if any(axis not in (0, None) for axis in axes):
            raise ValueError(f"vmap_rows maps leading axes only (in_axes 0 or None), not {in_axes}")
        sizes = {leaf.shape[0] for arg, axis in zip(args, axes) if axis == 0 for leaf in jax.tree.leaves(arg)}
        if sizes != {1}:
            return jax.vmap(fn, tuple(axes))(*args)
        rows = [arg if axis is None else jax.tree.map(lambda x: x[0], arg) for arg, axis in zip(args, axes)]
        return jax.tree.map(lambda y: jnp.asarray(y)[None], fn(*rows))

    return mapped


def map_in_groups(fn, rows, group: int):
    """vmap(fn)(rows), computed `group` rows at a time, the groups one after another (a scan);
    group 0 is the plain vmap. Both go through `vmap_rows`, so groups of 1 run unbatched.

    What lax.map(batch_size=group) does, but it also takes the zero-size arrays in MJX states,
    on which lax.map's reshape divides by zero."""
    if group == 0:
        return vmap_rows(fn)(rows)
    count = jax.tree.leaves(rows)[0].shape[0]
    whole = count - count % group
    outputs = []
    if whole:
        grouped = jax.tree.map(lambda x: x[:whole].reshape((whole // group, group) + x.shape[1:]), rows)
        _, ys = jax.lax.scan(lambda _, xs: (None, vmap_rows(fn)(xs)), None, grouped)
        outputs.append(jax.tree.map(lambda y: y.reshape((whole,) + y.shape[2:]), ys))
    if whole < count:
        outputs.append(vmap_rows(fn)(jax.tree.map(lambda x: x[whole:], rows)))
    return outputs[0] if len(outputs) == 1 else jax.tree.map(lambda *ys: jnp.concatenate(ys), *outputs)
