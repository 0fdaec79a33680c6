"""One notion of "duplicate" for the engine and the metrics (docs/method.md §4, §6–§7).

The engine drops copies from the front (and ranks them last in selection, and keeps one in the
archive) at ``Config.duplicate_tol``; ``metrics.front_metrics`` drops copies from each
party's ``L_k`` before sparsity. When the two tolerances differ, a pair of points the engine
counts as one solution is two in the metrics (``front_size`` per party disagrees and SP changes),
or the reverse. Both default to ``sorting.DUPLICATE_TOL``, and the engine hands the run's
tolerance to the metrics.
"""

from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax import Config, function_problem
from mppn_jax.core import archive, metrics, sorting
from mppn_jax.runner.knobs import resolve
from mppn_jax.runner.engine import make_engine

ONE_PARTY = ((0, 1),)
# a and a_close are 1e-7 apart per objective (float32 represents the gap: the spacing near 0.2
# is 1.5e-8): one solution at the default 1e-6, two at the old metrics default 1e-9. Neither
# Pareto-dominates the other, so only the tolerance decides.
A = (0.2, 0.8)
A_CLOSE = (np.float32(0.2) + np.float32(1e-7), np.float32(0.8) - np.float32(1e-7))
POINTS = np.array([A, A_CLOSE, (0.5, 0.5), (0.8, 0.2)], np.float32)


def _engine_front(points, partition, config):
    """The engine's ``front(state)`` on a population whose objectives are ``points`` (identity
    problem: raw = normalised, low 0, high 1)."""
    m = points.shape[1]
    problem = function_problem(lambda x: x, m, partition, low=(0.0,) * m, high=(1.0,) * m)
    static, knobs, eps = resolve(config, problem)
    engine = make_engine(static, problem)
    state = engine.init(jax.random.PRNGKey(0), knobs, eps)
    state = state.replace(population=jnp.asarray(points), fitness=jnp.asarray(points),
                          valid=jnp.ones((len(points),), bool))
    mask, _, m_front = engine.front(state, knobs)
    return np.asarray(mask), m_front, static, knobs


def test_every_default_is_the_one_constant():
    assert Config().duplicate_tol == sorting.DUPLICATE_TOL
    assert inspect.signature(sorting.duplicates).parameters["atol"].default == sorting.DUPLICATE_TOL
    sig = inspect.signature(metrics.front_metrics)
    assert sig.parameters["duplicate_tol"].default == sorting.DUPLICATE_TOL


def test_points_1e7_apart_are_one_solution_for_the_engine_and_for_the_metrics():
    config = Config(env="custom", population_size=len(POINTS), progress=False, archive_size=8)
    mask, m_engine, static, knobs = _engine_front(POINTS, ONE_PARTY, config)
    np.testing.assert_array_equal(mask, [True, False, True, True])  # a_close is a's copy
    assert int(m_engine["front_size"]) == 3
    # The metrics on their own, at their defaults, on the whole set: one party, so L_0 is the
    # party's non-dominated set, and it must hold the same three solutions.
    weights = jnp.ones((1,), jnp.float32)
    m_default = metrics.front_metrics(jnp.asarray(POINTS), None, ONE_PARTY, weights)
    assert int(m_default["front_size"][0]) == 3
    # ... with the sparsity of the three distinct points (gaps 0.3, 0.3 per objective over |L|-1 = 2).
    np.testing.assert_allclose(float(m_default["sp"][0]), 4 * 0.3**2 / 2, rtol=1e-5)
    np.testing.assert_allclose(float(m_engine["sp"][0]), float(m_default["sp"][0]), rtol=1e-6)
    np.testing.assert_allclose(float(m_engine["hv"][0]), float(m_default["hv"][0]), rtol=1e-6)
    # The archive, fed the same points at the run's tolerance, keeps the same three.
    arch = archive.update(archive.empty(8, 2, 2), jnp.asarray(POINTS), jnp.asarray(POINTS),
                          jnp.ones((4,), bool), knobs.tables.low, knobs.tables.high, ONE_PARTY, static.duplicate_tol)
    assert int(jnp.sum(arch.valid)) == 3


def test_a_configured_tolerance_reaches_the_front_metrics():
    # Two parties; b and b_close differ by 1e-4 in party 0's objectives and a lot in party 1's,
    # so the engine's front keeps both (full vectors differ) and only party 0's L_0 may merge
    # them. At duplicate_tol = 1e-3 it must: the front's SP for party 0 is that of {b, c}.
    points = np.array([
        [0.2, 0.8, 0.1, 0.9],
        [0.2001, 0.7999, 0.9, 0.1],
        [0.8, 0.2, 0.5, 0.5],
        [0.8, 0.2, 0.5, 0.5],  # an exact copy: never in the front
    ], np.float32)
    partition = ((0, 1), (2, 3))
    config = Config(env="custom", population_size=4, progress=False, archive_size=8, duplicate_tol=1e-3,
                    epsilon_init=0.5)
    mask, m_engine, _, _ = _engine_front(points, partition, config)
    np.testing.assert_array_equal(mask, [True, True, True, False])
    want = metrics.front_metrics(jnp.asarray(points[[0, 2]]), None, partition, jnp.ones((2,)))
    np.testing.assert_allclose(float(m_engine["sp"][0]), float(want["sp"][0]), rtol=1e-5)  # 2·0.6² / 1
    np.testing.assert_allclose(float(m_engine["sp"][0]), 0.72, rtol=1e-5)
