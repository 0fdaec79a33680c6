"""Differential evolution variation: DE/rand/1/bin (docs/method.md §5; paper Alg. 2 line 12).

For every target ``i`` three distinct parents ``r1, r2, r3 != i`` are drawn uniformly, the
mutant is ``v = x_r1 + F (x_r2 - x_r3)`` and binomial crossover takes each gene from ``v`` with
probability ``CR`` (one uniform draw per gene) plus one forced gene ``j_rand``.
"""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp
from flax import struct

from mppn_jax import fields
from mppn_jax.variation.base import Variation


@struct.dataclass
class DEKnobs:
    F: jax.Array  # mutation factor
    CR: jax.Array  # crossover rate


def sample_donor_indices(key: jax.Array, population_size: int) -> jax.Array:
    """Draw ``(r1, r2, r3)`` for every target: distinct, all different from the target.

    Args:
        key: PRNG key.
        population_size: N (>= 4), static.

    Returns:
        ``(N, 3)`` int32 indices.
    """
    n = population_size
    keys = jax.random.split(key, n)

    def one(k, i):
        # Draw 3 distinct slots among the N-1 others, then skip over i.
        r = jax.random.choice(k, n - 1, shape=(3,), replace=False)
        return jnp.where(r >= i, r + 1, r)

    return jax.vmap(one)(keys, jnp.arange(n)).astype(jnp.int32)


def binomial_crossover_mask(key: jax.Array, shape: Tuple[int, int], cr: jax.Array) -> jax.Array:
    """Binomial crossover mask: uniform per gene below ``cr``, plus one forced gene per row.

    Args:
        key: PRNG key.
        shape: ``(N, D)``.
        cr: crossover rate in [0, 1].

    Returns:
        ``(N, D)`` bool; True where the trial takes the mutant's gene.
    """
    key_u, key_j = jax.random.split(key)
    n, d = shape
    take = jax.random.uniform(key_u, shape) < cr  # (N, D)
    j_rand = jax.random.randint(key_j, (n,), 0, d)  # (N,)
    forced = jnp.arange(d)[None, :] == j_rand[:, None]  # (N, D)
    return take | forced


def de_rand_1_bin(
    key: jax.Array,
    population: jax.Array,
    f: jax.Array,
    cr: jax.Array,
    bounds: Optional[Tuple[jax.Array, jax.Array]] = None,
) -> jax.Array:
    """Make one trial vector per target with DE/rand/1/bin.

    Args:
        key: PRNG key.
        population: ``(N, D)`` parents.
        f: mutation factor F (pytree leaf, so sweeping it does not recompile).
        cr: crossover rate CR.
        bounds: optional ``(low, high)`` broadcastable to ``(D,)``; trials are clipped to it.

    Returns:
        ``(N, D)`` trial vectors.
    """
    key_idx, key_cx = jax.random.split(key)
    n, d = population.shape
    idx = sample_donor_indices(key_idx, n)  # (N, 3)
    x1, x2, x3 = population[idx[:, 0]], population[idx[:, 1]], population[idx[:, 2]]
    mutant = x1 + f * (x2 - x3)  # (N, D)
    mask = binomial_crossover_mask(key_cx, (n, d), cr)
    trial = jnp.where(mask, mutant, population)
    if bounds is not None:
        trial = jnp.clip(trial, bounds[0], bounds[1])
    return trial


VARIATION = Variation(
    name="de",
    apply=lambda key, population, fitness, knobs, bounds: de_rand_1_bin(key, population, knobs.F, knobs.CR, bounds),
    knobs=lambda config, num_params: DEKnobs(fields.leaf(config, "F"), fields.leaf(config, "CR")),
    fields=("F", "CR"),
)
