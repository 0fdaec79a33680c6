"""Arithmetic that rounds the same whatever the device count and the loop around the step (same
config + seed ⇒ same results on one device or several, per generation or in chunks).

Three XLA habits make one compile of the generation step round differently from another of the
same maths, and a one-device and a two-device compile differ in their fusions:

* ``jnp.sum`` leaves the summation order to the reduction emitter, which picks it per fusion;
* a division by a value XLA can see is a broadcast (``x / (high - low)``) is rewritten into a
  product with its reciprocal in some fusions and not in others (1 ulp apart);
* LLVM contracts a product and the addition reading it into an FMA where XLA fused the two,
  and XLA may fuse a copy of a sum into each of its readers: two readers, two roundings (the
  step compiled inside the host loop's while loop did so; ``ordered_sum`` returns its sum
  behind an optimisation barrier).

Measured on the demo (MP-CargoRobot, N = 64): identical populations, party HVs 6e-8 apart at
generation 3 on one and two devices, after which the negotiation, and the runs, parted. Every
float sum and broadcast division that ranking, selection, the negotiation or the reported
metrics read goes through these two functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ordered_sum(x: jax.Array, axis: int = 0) -> jax.Array:
    """Sum over ``axis`` as a fixed pairwise tree of elementwise additions, which XLA evaluates
    as written (IEEE, no reassociation), so every compile rounds alike.

    Args:
        x: array of any shape.
        axis: the axis to reduce.

    Returns:
        ``x`` summed over ``axis`` (that axis removed).
    """
    x = jnp.moveaxis(jnp.asarray(x), axis, 0)
    n = x.shape[0]
    if n == 0:
        return jnp.zeros(x.shape[1:], x.dtype)
    while n > 1:
        half = n // 2
        head = x[:half] + x[half : 2 * half]  # (half, ...)
        x = jnp.concatenate([head, x[2 * half :]]) if n % 2 else head
        n = x.shape[0]
    # Computed once, read by all: XLA may otherwise fuse a copy of the sum (and the products
    # it adds) into each reader, and LLVM contracts a product and the addition that reads it
    # into an FMA only where both sit in one fusion, so two readers could see two roundings.
    return jax.lax.optimization_barrier(x[0])


def divide(x: jax.Array, d: jax.Array) -> jax.Array:
    """``x / d`` as a true IEEE division in every compile: the divisor is materialised at
    ``x``'s shape behind an optimisation barrier, where XLA cannot see it is a broadcast and so
    never turns the division into a product with the reciprocal."""
    x, d = jnp.asarray(x), jnp.asarray(d)
    shape = jnp.broadcast_shapes(x.shape, d.shape)
    return x / jax.lax.optimization_barrier(jnp.broadcast_to(d, shape).astype(jnp.result_type(x, d)))


def normalise(f: jax.Array, low: jax.Array, high: jax.Array):
    """``g = (f - low) / (high - low)`` and the finite-row mask; invalid rows are zeroed.

    Returns:
        ``(g (n, M), valid (n,))``.
    """
    valid = jnp.all(jnp.isfinite(f), axis=1)
    g = jnp.where(valid[:, None], divide(f - low, high - low), 0.0)
    return g, valid
