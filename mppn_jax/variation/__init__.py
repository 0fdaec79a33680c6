"""Variation operators besides DE: SBX + polynomial mutation, and Gaussian parameter noise.

docs/method.md §5 fixes DE/rand/1/bin (``mppn_jax.variation.de``) as the paper's variation; in policy space, with
thousands of weights, CR = 0.9 moves nearly every weight at once, so the engine offers two
operators that move parameters more locally, behind the ``variation`` config field:

- ``"sbx"``: NSGA-II's operators with pymoo's defaults and bounds convention (Deb & Agrawal
  1995; pymoo 0.6 ``SBX(eta=15, prob=0.9)`` with ``prob_var = 0.5``, ``prob_bin = 0.5``, then
  ``PM(eta=20)`` with individual probability 0.9 and per-gene ``min(0.5, 1/D)``). Parents are
  picked by binary tournament, as pymoo's NSGA-II does.
- ``"gaussian"``: the ES / ARS step, ``θ' = θ_parent + σ·N(0, I)``, parent by binary tournament.
- ``"de"``: DE/rand/1/bin (``mppn_jax.variation.de``), per target.

Binary tournament: the population handed to variation is in selection order (best first:
environmental selection sorts by ``(invalid, duplicate, rank, −crowding)``), so the winner of a
tournament is the candidate with the smaller index; pairs come from random permutations, as in
pymoo's ``TournamentSelection``. (The initial population is in draw order, so the first
generation's tournaments are uniform.)

The operators take their uniform draws from keys; ``sbx_from_uniforms`` and ``pm_from_uniforms``
take the draws as arguments, so tests can feed pymoo's own functions the same numbers.
"""

from __future__ import annotations

import math
from typing import Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp

from mppn_jax.variation import de

VARIATIONS = ("de", "sbx", "gaussian")
SBX_PROB_VAR = 0.5  # pymoo SBX: per-variable crossover probability
SBX_PROB_BIN = 0.5  # pymoo SBX: per-variable probability of exchanging the two children
PM_PROB_INDIVIDUAL = 0.9  # pymoo PM(prob=0.9): probability that an offspring is mutated at all
_EPS = 1.0e-14  # pymoo: closer parents are not crossed

Bounds = Optional[Tuple[jax.Array, jax.Array]]


def tournament(key: jax.Array, population_size: int, num_winners: int) -> jax.Array:
    """Binary tournament on a best-first population: the smaller index wins.

    Args:
        key: PRNG key.
        population_size: N (static).
        num_winners: how many parents to pick (static).

    Returns:
        ``(num_winners,)`` int32 indices.
    """
    n_perm = math.ceil(2 * num_winners / population_size)
    perms = jax.vmap(lambda k: jax.random.permutation(k, population_size))(jax.random.split(key, n_perm))
    pairs = perms.reshape(-1)[: 2 * num_winners].reshape(num_winners, 2)
    return jnp.min(pairs, axis=1).astype(jnp.int32)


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


def sbx_pm(key: jax.Array, population: jax.Array, knobs, bounds: Tuple[jax.Array, jax.Array]) -> jax.Array:
    """N offspring by tournament, SBX and polynomial mutation (pymoo's NSGA-II mating).

    Args:
        key: PRNG key.
        population: ``(N, D)`` parents, best first.
        params: ``sbx_eta``, ``sbx_prob`` (per mating), ``pm_eta``, ``pm_prob`` (per gene).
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


def gaussian(key: jax.Array, population: jax.Array, knobs, bounds: Bounds) -> jax.Array:
    """N offspring ``θ_parent + σ·N(0, I)`` with parents by binary tournament."""
    n, d = population.shape
    k_sel, k_noise = jax.random.split(key)
    parents = population[tournament(k_sel, n, n)]
    child = parents + knobs.sigma * jax.random.normal(k_noise, (n, d), population.dtype)
    return child if bounds is None else jnp.clip(child, bounds[0], bounds[1])


def de_variation(key: jax.Array, population: jax.Array, knobs, bounds: Bounds) -> jax.Array:
    """DE/rand/1/bin with the knobs' F and CR (docs/method.md §5)."""
    return de.de_rand_1_bin(key, population, knobs.F, knobs.CR, bounds)


OPERATORS: Dict[str, Callable] = {"de": de_variation, "sbx": sbx_pm, "gaussian": gaussian}


def make_variation(name: str) -> Callable:
    """``(key, population (N, D), knobs, bounds) -> offspring (N, D)`` for a variation name."""
    if name not in OPERATORS:
        raise ValueError(f"variation: got {name!r}; allowed: {' | '.join(VARIATIONS)}")
    return OPERATORS[name]
