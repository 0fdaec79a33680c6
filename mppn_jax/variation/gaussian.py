"""Gaussian parameter noise, the ES / ARS step: ``θ' = θ_parent + σ·N(0, I)``, the parent by
binary tournament (docs/method.md §5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mppn_jax import fields
from mppn_jax.variation.base import Bounds, Variation, tournament


@struct.dataclass
class GaussianKnobs:
    sigma: jax.Array  # the step σ


def gaussian(key: jax.Array, population: jax.Array, knobs: GaussianKnobs, bounds: Bounds) -> jax.Array:
    """N offspring ``θ_parent + σ·N(0, I)`` with parents by binary tournament."""
    n, d = population.shape
    k_sel, k_noise = jax.random.split(key)
    parents = population[tournament(k_sel, n, n)]
    child = parents + knobs.sigma * jax.random.normal(k_noise, (n, d), population.dtype)
    return child if bounds is None else jnp.clip(child, bounds[0], bounds[1])


VARIATION = Variation(
    name="gaussian",
    apply=lambda key, population, fitness, knobs, bounds: gaussian(key, population, knobs, bounds),
    knobs=lambda config, num_params: GaussianKnobs(fields.leaf(config, "sigma")),
    fields=("sigma",),
)
