"""Variation operators (``mppn_jax.variation``): SBX and polynomial mutation against pymoo's own
functions fed the same uniform draws; binary tournament and the Gaussian step by their
defining properties; the ``variation`` field end to end."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pymoo.operators.crossover.sbx import cross_sbx
from pymoo.operators.mutation.pm import mut_pm

from mppn_jax import Config, ConfigError, evolve, zdt1
from mppn_jax import variation as var
from mppn_jax.variation.gaussian import gaussian as gaussian_step
from mppn_jax.runner.knobs import resolve
from mppn_jax.runner.engine import make_engine


class _Replay:
    """A stand-in for numpy's RandomState that hands out prepared draws in call order."""

    def __init__(self, draws):
        self.draws = list(draws)

    def random(self, size=None):
        out = np.asarray(self.draws.pop(0), float)
        assert out.shape == (np.zeros(size).shape if size is not None else ()), (out.shape, size)
        return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sbx_matches_pymoo_given_the_same_draws(seed):
    rng = np.random.default_rng(seed)
    n, d, eta = 6, 9, 15.0
    xl, xu = -np.ones(d), np.ones(d)
    x = rng.uniform(-1, 1, (2, n, d))
    x[1, 0, :3] = x[0, 0, :3]  # identical genes are never crossed
    x[0, 1, 4] = 1.0  # a parent on the bound
    u_cross, u_beta, u_exch = rng.random((n, d)), rng.random((n, d)), rng.random((n, d))
    c0, c1 = var.sbx_from_uniforms(jnp.asarray(x[0]), jnp.asarray(x[1]), jnp.asarray(xl), jnp.asarray(xu), eta,
                                   jnp.asarray(u_cross), jnp.asarray(u_beta), jnp.asarray(u_exch))
    cross = (u_cross < 0.5) & (np.abs(x[0] - x[1]) > 1e-14)
    ref = cross_sbx(x, xl, xu, np.full((n, 1), eta), np.full((n, 1), 0.5), np.full((n, 1), 0.5),
                    random_state=_Replay([u_cross, u_beta[cross], u_exch[cross]]))
    np.testing.assert_allclose(np.asarray(c0), ref[0], rtol=2e-5, atol=2e-6)
    np.testing.assert_allclose(np.asarray(c1), ref[1], rtol=2e-5, atol=2e-6)
    assert cross.any() and (~cross).any()


@pytest.mark.parametrize("seed", [0, 1])
def test_polynomial_mutation_matches_pymoo_given_the_same_draws(seed):
    rng = np.random.default_rng(seed)
    n, d, eta, prob = 7, 11, 20.0, 0.3
    xl, xu = -2.0 * np.ones(d), np.ones(d)
    x = rng.uniform(-2, 1, (n, d))
    x[0, 0], x[1, 1] = -2.0, 1.0  # on the bounds
    u_mut, u = rng.random((n, d)), rng.random((n, d))
    got = var.pm_from_uniforms(jnp.asarray(x), jnp.asarray(xl), jnp.asarray(xu), eta, prob, jnp.asarray(u_mut),
                               jnp.asarray(u))
    mut = u_mut < prob
    ref = mut_pm(x, xl, xu, np.full(n, eta), np.full(n, prob), at_least_once=False,
                 random_state=_Replay([u_mut, u[mut]]))
    np.testing.assert_allclose(np.asarray(got), ref, rtol=2e-5, atol=2e-6)
    assert mut.any()


def test_binary_tournament_picks_the_better_of_permutation_pairs():
    key = jax.random.PRNGKey(3)
    n = 10
    winners = np.asarray(var.tournament(key, n, n))
    # The draws behind the winners: two permutations of the population, paired in order.
    perms = np.asarray(jax.vmap(lambda k: jax.random.permutation(k, n))(jax.random.split(key, 2)))
    pairs = perms.reshape(-1).reshape(n, 2)
    np.testing.assert_array_equal(winners, pairs.min(axis=1))
    # Every member entered exactly two tournaments; the best one won both, the worst none.
    assert np.bincount(pairs.reshape(-1), minlength=n).tolist() == [2] * n
    assert np.sum(winners == 0) == 2 and np.sum(winners == n - 1) == 0


def test_gaussian_step_is_parent_plus_sigma_noise():
    knobs = type("K", (), {"sigma": jnp.float32(0.05)})()
    pop = jnp.asarray(np.random.default_rng(0).normal(size=(16, 4000)), jnp.float32)
    child = np.asarray(gaussian_step(jax.random.PRNGKey(1), pop, knobs, None))
    # Each child's nearest population row is its parent, and the step has std σ, mean 0.
    d2 = ((child[:, None, :] - np.asarray(pop)[None]) ** 2).sum(-1)
    step = child - np.asarray(pop)[d2.argmin(1)]
    assert abs(step.std() - 0.05) < 0.002 and abs(step.mean()) < 0.002
    clipped = np.asarray(gaussian_step(jax.random.PRNGKey(1), pop, knobs, (jnp.float32(-0.5), jnp.float32(0.5))))
    assert clipped.min() >= -0.5 and clipped.max() <= 0.5


def test_sbx_pm_offspring_stay_in_the_box_and_copy_without_crossover_or_mutation():
    problem = zdt1(num_params=6)
    static, knobs, _ = resolve(Config(env="zdt1", variation="sbx", population_size=9), problem)
    pop = jax.random.uniform(jax.random.PRNGKey(0), (9, 6))
    box = (knobs.tables.clip_low, knobs.tables.clip_high)
    child = np.asarray(var.sbx_pm(jax.random.PRNGKey(1), pop, knobs.params.variation, box))
    assert child.shape == (9, 6) and child.min() >= 0.0 and child.max() <= 1.0
    assert not np.allclose(child, np.asarray(pop))
    frozen = knobs.params.variation.replace(sbx_prob=jnp.float32(0.0), pm_prob=jnp.float32(0.0))
    copies = np.asarray(var.sbx_pm(jax.random.PRNGKey(1), pop, frozen, box))
    for row in copies:  # every offspring is one of its (tournament-picked) parents
        assert np.min(np.abs(np.asarray(pop) - row).max(1)) == 0.0


@pytest.mark.parametrize("variation", ["sbx", "gaussian"])
def test_variation_runs_deterministically_and_its_knobs_do_not_recompile(variation):
    problem = zdt1(num_params=5)
    config = Config(env="zdt1", variation=variation, population_size=8, generations=3, progress=False, archive_size=8)
    a = evolve(config, problem=problem)
    b = evolve(config, problem=problem)
    np.testing.assert_array_equal(a.population, b.population)
    static, knobs, eps = resolve(config, problem)
    engine = make_engine(static, problem)
    step = jax.jit(engine.step)
    state = jax.jit(engine.init)(jax.random.PRNGKey(0), knobs, eps)
    s1, _ = step(state, jax.random.PRNGKey(1), knobs)
    own = knobs.params.variation  # the operator's knobs: a change is a new leaf value, not a new program
    changed = own.replace(sigma=jnp.float32(0.3)) if variation == "gaussian" else own.replace(sbx_eta=jnp.float32(5.0))
    step(s1, jax.random.PRNGKey(2), knobs.replace(params=knobs.params.replace(variation=changed)))
    assert step._cache_size() == 1


def test_variation_improves_zdt1_like_de():
    # A property that can fail: each operator must bring a 1-party ZDT1 run close to its front.
    problem = zdt1(num_params=5)
    for variation, extra in (("sbx", {}), ("gaussian", {"sigma": 0.05})):
        r = evolve(Config(env="zdt1", algorithm="mpnds", variation=variation, population_size=32, generations=100,
                          progress=False, archive_size=32, **extra), problem=problem)
        f1, f2 = -r.front_objectives[:, 0], -r.front_objectives[:, 1]
        assert np.mean(np.abs(f2 - (1 - np.sqrt(np.clip(f1, 0, 1))))) < 0.1, variation


@pytest.mark.parametrize("field,value", [("variation", "cma"), ("sigma", 0.0), ("sigma", -1.0), ("sbx_eta", 0.0),
                                         ("sbx_prob", 1.5), ("pm_eta", -1.0), ("pm_prob", 2.0), ("F", 3.0)])
def test_variation_fields_are_validated(field, value):
    with pytest.raises(ConfigError, match=rf"config\.{field}: got .*allowed"):
        Config(**{field: value})
