"""The exact hypervolume of ZDT1's true front (what ``mphv_fraction_of_true`` divides by).

ZDT1's front is a curve, ``f2 = 1 − sqrt(f1)`` on ``f1 ∈ [0, 1]`` (minimisation form). The HV of
``k`` samples of it is the area under their staircase, which misses the slivers between the
staircase and the curve: about ``1 / (2k)`` in raw units, 0.3 % of the whole at ``k = 200``, so a
run that reaches the front scored above 100 % of "true". ``zdt1().true_front_hv`` holds the exact
value; it is checked here against a numerical integral and against moocore on a dense sample.

In this project ZDT1 is maximised (``f = −(f1, f2)``, ``low = (−1.1, −1.1)``, ``high = (0, 0)``):
normalised ``g = (f − low) / (high − low) = (1.1 − f_min) / 1.1``, so the normalised HV is the
raw-unit HV at the reference (1.1, 1.1) divided by 1.1².
"""

from __future__ import annotations

import jax.numpy as jnp
import moocore
import numpy as np
import pytest
from scipy import integrate

from mppn_jax import zdt1
from mppn_jax.core import metrics
from mppn_jax.core.problems import zdt1_front_hv

REF = 1.1


def _integral_hv(ref: float) -> float:
    """Raw-unit HV by quadrature: the height ``ref − f2(f1)`` of the dominated region above the
    front, integrated over ``f1 ∈ [0, ref]`` (``f2 = 0`` past the front's end at ``f1 = 1``)."""
    height = lambda t: ref - (1.0 - np.sqrt(t)) if t <= 1.0 else ref  # noqa: E731
    value, err = integrate.quad(height, 0.0, ref, points=[1.0], epsabs=1e-13, epsrel=1e-13)
    assert err < 1e-10
    return value


def _dense_front(k: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, k)
    return np.stack([t, 1.0 - np.sqrt(t)], axis=1)  # minimisation form


def test_closed_form_matches_the_integral_and_the_hand_value():
    assert zdt1_front_hv(REF) == pytest.approx(0.11 + 0.1 + 2.0 / 3.0, abs=1e-15)
    for ref in (1.0, 1.1, 2.0):
        assert zdt1_front_hv(ref) == pytest.approx(_integral_hv(ref), abs=1e-12)


def test_problem_true_front_hv_is_the_exact_normalised_value():
    problem = zdt1(num_params=5)
    assert problem.true_front_hv is not None and len(problem.true_front_hv) == problem.num_parties == 1
    exact = _integral_hv(REF) / REF**2  # normalised units (see the module docstring)
    assert problem.true_front_hv[0] == pytest.approx(exact, abs=1e-12)
    # moocore on 10^5 samples of the front (minimisation, reference (1.1, 1.1)): within 1e-5 of
    # the exact value and below it, as a sample's staircase must be.
    dense = moocore.hypervolume(_dense_front(100_000), ref=np.array([REF, REF])) / REF**2
    assert exact - 1e-5 < dense < exact


def test_the_sampled_front_alone_is_low_by_the_staircase():
    # Why the exact value is needed: the 200 plotted samples' HV, as the metrics compute it from
    # the maximised, normalised objectives, is low by about 1 / (2k) raw units (0.3 %).
    problem = zdt1(num_params=5)
    g = (jnp.asarray(problem.true_front, jnp.float32) - problem.low) / (problem.high - problem.low)
    sampled = float(metrics.hypervolume(g))
    exact = problem.true_front_hv[0]
    k = len(problem.true_front)
    moo = moocore.hypervolume(_dense_front(k), ref=np.array([REF, REF])) / REF**2
    assert sampled == pytest.approx(moo, rel=1e-5)  # the metric is right about the samples
    assert (exact - sampled) * REF**2 == pytest.approx(1.0 / (2 * k), rel=0.1)
    assert 1.002 < exact / sampled < 1.004


def test_evolve_true_front_metrics_use_the_exact_hv():
    from mppn_jax.runner.result import true_front_metrics

    problem = zdt1(num_params=5)
    got = true_front_metrics(problem, np.array([1.0]))
    exact = _integral_hv(REF) / REF**2
    assert got["hv"][0] == pytest.approx(exact, rel=1e-6)
    assert got["mphv"] == pytest.approx(exact, rel=1e-6)
