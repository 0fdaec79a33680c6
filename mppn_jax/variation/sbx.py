"""SBX + polynomial mutation: NSGA-II's operators with pymoo's defaults and bounds convention.

Deb & Agrawal 1995; pymoo 0.6 ``SBX(eta=15, prob=0.9)`` with ``prob_var = 0.5``,
``prob_bin = 0.5``, then ``PM(eta=20)`` with individual probability 0.9 and per-gene
``min(0.5, 1/D)``. Parents are picked by binary tournament, as pymoo's NSGA-II does.
``sbx_from_uniforms`` and ``pm_from_uniforms`` take their uniform draws as arguments, so the
tests feed pymoo's own functions the same numbers (docs/method.md §5).
"""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp
from flax import struct

from mppn_jax import fields
from mppn_jax.variation.base import Variation, tournament

SBX_PROB_VAR = 0.5  # pymoo SBX: per-variable crossover probability
SBX_PROB_BIN = 0.5  # pymoo SBX: per-variable probability of exchanging the two children
PM_PROB_INDIVIDUAL = 0.9  # pymoo PM(prob=0.9): probability that an offspring is mutated at all
_EPS = 1.0e-14  # pymoo: closer parents are not crossed
# pymoo's convention needs a box for SBX and polynomial mutation; policies have none, so SBX
# uses |θ| <= this unless param_clip (or the problem's own bounds) says otherwise.
DEFAULT_BOX = 1.0


@struct.dataclass
class SBXKnobs:
    sbx_eta: jax.Array  # distribution index
    sbx_prob: jax.Array  # per mating
    pm_eta: jax.Array
    pm_prob: jax.Array  # per gene


def _betaq(beta, u, eta):
    alpha = 2.0 - jnp.power(beta, -(eta + 1.0))
    low = jnp.power(u * alpha, 1.0 / (eta + 1.0))
    high = jnp.power(1.0 / (2.0 - u * alpha), 1.0 / (eta + 1.0))
    return jnp.where(u <= 1.0 / alpha, low, high)


def sbx_from_uniforms(x0, x1, xl, xu, eta, u_cross, u_beta, u_exch, prob_var=SBX_PROB_VAR, prob_bin=SBX_PROB_BIN):
    """pymoo's ``cross_sbx`` for one batch of matings, given its uniform draws.

    Args:
        x0, x1: ``(n, D)`` the two parents of each mating.
        xl, xu: ``(D,)`` bounds.
        eta: distribution index.
        u_cross, u_beta, u_exch: ``(n, D)`` uniforms in [0, 1): which genes cross, the spread
            draw, and the children's exchange draw.
        prob_var, prob_bin: per-gene crossover and exchange probabilities.

    Returns:
        ``(c0, c1)``, each ``(n, D)``, clamped to the bounds.
    """
    cross = (u_cross < prob_var) & (jnp.abs(x0 - x1) > _EPS) & (xl != xu)[None, :]
    sm = x0 < x1
    y1 = jnp.where(sm, x0, x1)
    y2 = jnp.where(sm, x1, x0)
    delta = jnp.where(cross, y2 - y1, 1.0)  # genes that do not cross are discarded below
    c1 = 0.5 * ((y1 + y2) - _betaq(1.0 + 2.0 * (y1 - xl) / delta, u_beta, eta) * delta)
    c2 = 0.5 * ((y1 + y2) + _betaq(1.0 + 2.0 * (xu - y2) / delta, u_beta, eta) * delta)
    child1 = jnp.where(sm, c1, c2)
    child2 = jnp.where(sm, c2, c1)
    swap = (u_exch < prob_bin) ^ (x0 > x1)
    child1, child2 = jnp.where(swap, child2, child1), jnp.where(swap, child1, child2)
    q0 = jnp.clip(jnp.where(cross, child1, x0), xl, xu)
    q1 = jnp.clip(jnp.where(cross, child2, x1), xl, xu)
    return q0, q1


def pm_from_uniforms(x, xl, xu, eta, prob_var, u_mut, u):
    """pymoo's ``mut_pm`` (``at_least_once=False``) given its uniform draws.

    Args:
        x: ``(n, D)``.
        xl, xu: ``(D,)`` bounds.
        eta: distribution index.
        prob_var: per-gene mutation probability.
        u_mut, u: ``(n, D)`` uniforms: which genes mutate, and the perturbation draw.

    Returns:
        ``(n, D)`` mutated and clamped.
    """
    mut = (u_mut < prob_var) & (xl != xu)[None, :]
    span = jnp.where(xu > xl, xu - xl, 1.0)
    delta1 = (x - xl) / span
    delta2 = (xu - x) / span
    mut_pow = 1.0 / (eta + 1.0)
    val_lo = 2.0 * u + (1.0 - 2.0 * u) * jnp.power(jnp.maximum(1.0 - delta1, 0.0), eta + 1.0)
    val_hi = 2.0 * (1.0 - u) + 2.0 * (u - 0.5) * jnp.power(jnp.maximum(1.0 - delta2, 0.0), eta + 1.0)
    deltaq = jnp.where(u <= 0.5, jnp.power(val_lo, mut_pow) - 1.0, 1.0 - jnp.power(val_hi, mut_pow))
    y = jnp.clip(x + deltaq * (xu - xl), xl, xu)
    return jnp.where(mut, y, x)


def sbx_pm(key: jax.Array, population: jax.Array, knobs: SBXKnobs, bounds: Tuple[jax.Array, jax.Array]) -> jax.Array:
    """N offspring by tournament, SBX and polynomial mutation (pymoo's NSGA-II mating).

    Args:
        key: PRNG key.
        population: ``(N, D)`` parents, best first.
        knobs: ``SBXKnobs``.
        bounds: ``(xl, xu)`` broadcastable to ``(D,)``.

    Returns:
        ``(N, D)`` offspring.
    """
    n, d = population.shape
    xl = jnp.broadcast_to(bounds[0], (d,))
    xu = jnp.broadcast_to(bounds[1], (d,))
    matings = (n + 1) // 2
    k_sel, k_mate, k_c, k_b, k_x, k_ind, k_m, k_u = jax.random.split(key, 8)
    parents = tournament(k_sel, n, 2 * matings).reshape(matings, 2)
    x0, x1 = population[parents[:, 0]], population[parents[:, 1]]
    u = lambda k: jax.random.uniform(k, (matings, d))  # noqa: E731
    c0, c1 = sbx_from_uniforms(x0, x1, xl, xu, knobs.sbx_eta, u(k_c), u(k_b), u(k_x))
    crossed = jax.random.uniform(k_mate, (matings, 1)) < knobs.sbx_prob
    c0, c1 = jnp.where(crossed, c0, x0), jnp.where(crossed, c1, x1)
    children = jnp.concatenate([c0, c1])[:n]  # (N, D): pymoo's order, first children first
    mutated = pm_from_uniforms(children, xl, xu, knobs.pm_eta, knobs.pm_prob,
                               jax.random.uniform(k_m, (n, d)), jax.random.uniform(k_u, (n, d)))
    mutate = jax.random.uniform(k_ind, (n, 1)) <= PM_PROB_INDIVIDUAL
    return jnp.where(mutate, mutated, children)


def _knobs(config, num_params: int) -> SBXKnobs:
    pm_prob = config.pm_prob if config.pm_prob is not None else min(0.5, 1.0 / num_params)
    leaf = lambda name: fields.leaf(config, name)  # noqa: E731
    return SBXKnobs(leaf("sbx_eta"), leaf("sbx_prob"), leaf("pm_eta"), fields.leaf(config, "pm_prob", pm_prob))


VARIATION = Variation(
    name="sbx",
    apply=lambda key, population, fitness, knobs, bounds: sbx_pm(key, population, knobs, bounds),
    knobs=_knobs,
    default_box=DEFAULT_BOX,
    fields=("sbx_eta", "sbx_prob", "pm_eta", "pm_prob"),
)
