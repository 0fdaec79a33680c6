"""Tests for mppn_jax.core.metrics (docs/method.md §7; paper §5.1 eq. 9-13, App. D.4 eq. 38-40, D.7).

Expected values come from independent libraries (moocore, pymoo) or are computed by hand in
the comments; nothing is compared against a stored output of the code under test.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import moocore
import numpy as np
import pytest

from mppn_jax.core import metrics

# One jitted wrapper per function: each shape compiles once for the whole module.
hv_jit = jax.jit(metrics.hypervolume)
sp_jit = jax.jit(metrics.sparsity)
jain_jit = jax.jit(metrics.adjusted_jain)
PARTITION = ((0, 1), (2, 3))
pfm_jit = jax.jit(metrics.front_metrics, static_argnames=("partition", "dedup"))

N_PAD = 40  # random sets use a fixed padded shape so each dimension compiles once


def _reference_hv(points: np.ndarray, mask: np.ndarray) -> float:
    """HV by moocore (maximisation, reference 0) of the selected, strictly positive points."""
    q = points[mask & np.all(points > 0, axis=1)].astype(np.float64)
    if len(q) == 0:
        return 0.0
    return float(moocore.hypervolume(q, ref=np.zeros(points.shape[1]), maximise=True))


# ------------------------------------------------------------------------------------------
# hypervolume
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("d", [2, 3, 4])
def test_hv_matches_moocore_random(d):
    rng = np.random.default_rng(100 + d)
    for trial in range(25):
        n = int(rng.integers(5, N_PAD + 1))  # real set size 5..40, rest is padding
        pts = rng.uniform(-0.2, 1.0, size=(N_PAD, d)).astype(np.float32)
        mask = np.zeros(N_PAD, bool)
        mask[:n] = rng.uniform(size=n) < 0.85  # some of the real points masked too
        got = float(hv_jit(jnp.asarray(pts), jnp.asarray(mask)))
        want = _reference_hv(pts, mask)
        assert got == pytest.approx(want, rel=1e-5, abs=1e-6), (d, trial)


def test_hv_matches_pymoo_3d():
    from pymoo.indicators.hv import HV

    rng = np.random.default_rng(7)
    for _ in range(5):
        pts = rng.uniform(0.01, 1.0, size=(N_PAD, 3)).astype(np.float32)
        mask = np.ones(N_PAD, bool)
        want = HV(ref_point=np.zeros(3))(-pts.astype(np.float64))  # pymoo minimises
        got = float(hv_jit(jnp.asarray(pts), jnp.asarray(mask)))
        assert got == pytest.approx(want, rel=1e-5)


def test_hv_near_front_points_3d():
    # Many mutually non-dominated points (on the simplex): the hard case for slicing.
    rng = np.random.default_rng(3)
    pts = rng.dirichlet(np.ones(3), size=N_PAD).astype(np.float32)
    mask = np.ones(N_PAD, bool)
    got = float(hv_jit(jnp.asarray(pts), jnp.asarray(mask)))
    assert got == pytest.approx(_reference_hv(pts, mask), rel=1e-5)


@pytest.mark.parametrize(
    "points, mask, want",
    [
        # single point: 0.5 * 0.5
        ([[0.5, 0.5]], None, 0.25),
        # union of [0,1]x[0,0.5] and [0,0.5]x[0,1]: 0.5 + 0.5 - 0.25
        ([[1.0, 0.5], [0.5, 1.0]], None, 0.75),
        # + a dominated point and a duplicate: unchanged
        ([[1.0, 0.5], [0.5, 1.0], [0.4, 0.4], [1.0, 0.5]], None, 0.75),
        # a point with a coordinate below / at the reference adds nothing
        ([[1.0, 0.5], [0.5, 1.0], [2.0, -0.1], [3.0, 0.0]], None, 0.75),
        # staircase (1,.2),(.6,.6),(.2,1): .4*.2 + .4*.6 + .2*1
        ([[1.0, 0.2], [0.6, 0.6], [0.2, 1.0]], None, 0.52),
        # masked-out big point is ignored
        ([[0.5, 0.5], [9.0, 9.0]], [True, False], 0.25),
        # all masked -> 0
        ([[0.5, 0.5], [0.7, 0.1]], [False, False], 0.0),
        # 3-D unit-cube corner
        ([[1.0, 1.0, 1.0]], None, 1.0),
        # 3-D box 0.5*0.4*0.2
        ([[0.5, 0.4, 0.2]], None, 0.04),
        # 3-D: (1,1,.5) and (.5,.5,1): .5 + .25 - .125
        ([[1.0, 1.0, 0.5], [0.5, 0.5, 1.0]], None, 0.625),
        # 3-D: three unit slabs along each axis, pairwise overlaps .25, triple .125
        #   inclusion-exclusion: 3*.5 - 3*.25 + .125
        ([[1.0, 1.0, 0.5], [1.0, 0.5, 1.0], [0.5, 1.0, 1.0]], None, 0.875),
        # 4-D single box
        ([[0.5, 0.5, 0.5, 0.5]], None, 0.0625),
        # 4-D: (1,1,1,.5) and (.5,.5,.5,1): .5 + .125 - .0625
        ([[1.0, 1.0, 1.0, 0.5], [0.5, 0.5, 0.5, 1.0]], None, 0.5625),
        # 1-D: max of the positive values
        ([[0.3], [0.7], [-1.0]], None, 0.7),
    ],
)
def test_hv_golden(points, mask, want):
    p = jnp.asarray(points, jnp.float32)
    m = None if mask is None else jnp.asarray(mask)
    assert float(metrics.hypervolume(p, m)) == pytest.approx(want, abs=1e-6)


def test_hv_jit_equals_eager():
    rng = np.random.default_rng(11)
    pts = jnp.asarray(rng.uniform(-0.1, 1.0, size=(N_PAD, 3)), jnp.float32)
    mask = jnp.asarray(rng.uniform(size=N_PAD) < 0.7)
    eager = float(metrics.hypervolume(pts, mask))
    assert float(hv_jit(pts, mask)) == pytest.approx(eager, rel=1e-6)


def test_hv_float64():
    rng = np.random.default_rng(12)
    pts = rng.uniform(0.0, 1.0, size=(30, 3))
    with jax.enable_x64(True):
        out = metrics.hypervolume(jnp.asarray(pts, jnp.float64))
        assert out.dtype == jnp.float64
        got = float(out)
    assert got == pytest.approx(_reference_hv(pts, np.ones(30, bool)), rel=1e-12)


def test_hv_nan_rows():
    base = np.array([[1.0, 0.5], [0.5, 1.0], [np.nan, 0.9], [np.inf, np.nan]], np.float32)
    # NaN / inf rows masked out: no NaN in the result, value of the clean rows (0.75).
    got = hv_jit(jnp.asarray(base), jnp.asarray([True, True, False, False]))
    assert float(got) == pytest.approx(0.75, abs=1e-6)
    # Documented behaviour: unmasked non-finite rows are ignored too.
    got = metrics.hypervolume(jnp.asarray(base), jnp.asarray([True, True, True, True]))
    assert float(got) == pytest.approx(0.75, abs=1e-6)


# ------------------------------------------------------------------------------------------
# sparsity
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "points, mask, want",
    [
        # even spacing: per objective gaps .5,.5 -> .5; two objectives -> 1.0; / (3-1)
        ([[0.0, 1.0], [0.5, 0.5], [1.0, 0.0]], None, 0.5),
        # x: 0,.2,1 -> .04+.64 = .68; y: 0,.8,1 -> .64+.04 = .68; 1.36 / 2
        ([[0.0, 1.0], [0.2, 0.8], [1.0, 0.0]], None, 0.68),
        # masked row ignored: same as the first case
        ([[0.0, 1.0], [0.5, 0.5], [0.9, 0.3], [1.0, 0.0]], [True, True, False, True], 0.5),
        # two points: (.2^2 + .6^2) / 1
        ([[0.1, 0.9], [0.3, 0.3]], None, 0.4),
        # fewer than 2 selected -> 0
        ([[0.1, 0.9], [0.3, 0.3]], [True, False], 0.0),
        ([[0.1, 0.9], [0.3, 0.3]], [False, False], 0.0),
        # 3-D, objectives sorted independently: x 0,.5,1 -> .5; y 0,.5,1 -> .5; z 0,0,.3 -> .09
        ([[0.0, 1.0, 0.0], [0.5, 0.0, 0.3], [1.0, 0.5, 0.0]], None, 0.545),
    ],
)
def test_sp_golden(points, mask, want):
    p = jnp.asarray(points, jnp.float32)
    m = None if mask is None else jnp.asarray(mask)
    assert float(metrics.sparsity(p, m)) == pytest.approx(want, abs=1e-6)


def test_sp_masked_nan_rows_and_jit():
    pts = jnp.asarray([[0.0, 1.0], [np.nan, np.nan], [0.5, 0.5], [1.0, 0.0]], jnp.float32)
    mask = jnp.asarray([True, False, True, True])
    assert float(sp_jit(pts, mask)) == pytest.approx(0.5, abs=1e-6)
    assert float(sp_jit(pts, jnp.ones(4, bool))) == pytest.approx(0.5, abs=1e-6)  # ignored too


# ------------------------------------------------------------------------------------------
# party metrics, MPHV / MPSP
# ------------------------------------------------------------------------------------------

# Party 0 (cols 0,1): (1,.2), (.2,1), (.6,.6) non-dominated; (.3,.3) dominated.
#   HV0 = .4*.2 + .4*.6 + .2*1 = .52; SP0 over L0: x .2,.6,1 -> .32, y same -> .64/2 = .32
#   (with the dominated point it would be (.01+.09+.16)*2/3 = .1733).
# Party 1 (cols 2,3): (.5,.5) twice, (1,.1), (.1,.9): all non-dominated, one duplicate.
#   HV1 = .5*.1 + .4*.5 + .1*.9 = .34
#   SP1 (set): x .1,.5,1 -> .16+.25 = .41; y .1,.5,.9 -> .32; .73/2 = .365
#   SP1 (dedup=False): same gap sums with one extra zero gap; .73/3
# Row 4 is NaN and masked out (it would otherwise dominate everything).
G = np.array(
    [
        [1.0, 0.2, 0.5, 0.5],
        [0.2, 1.0, 0.5, 0.5],
        [0.6, 0.6, 1.0, 0.1],
        [0.3, 0.3, 0.1, 0.9],
        [np.nan, 5.0, 5.0, np.nan],
    ],
    np.float32,
)
G_MASK = np.array([True, True, True, True, False])


def test_front_metrics_golden():
    w = 1.0 - jnp.asarray([0.5, 0.5])  # the default weights 1 − ε_init
    out = pfm_jit(jnp.asarray(G), jnp.asarray(G_MASK), partition=PARTITION, weights=w)
    np.testing.assert_allclose(np.asarray(out["hv"]), [0.52, 0.34], atol=1e-6)
    np.testing.assert_allclose(np.asarray(out["sp"]), [0.32, 0.365], atol=1e-6)
    assert float(out["mphv"]) == pytest.approx(0.5 * 0.52 + 0.5 * 0.34, abs=1e-6)
    assert float(out["mpsp"]) == pytest.approx(0.5 * 0.32 + 0.5 * 0.365, abs=1e-6)
    np.testing.assert_array_equal(np.asarray(out["front_size"]), [3, 3])
    for v in out.values():
        assert np.all(np.isfinite(np.asarray(v)))


def test_front_metrics_no_dedup_and_raw_scale():
    w = jnp.asarray([1.0, 0.0])
    scale = metrics.raw_hv_scale([0, 0, -1, 0], [2, 1, 1, 1.5], PARTITION)  # (2*1, 2*1.5)
    np.testing.assert_allclose(scale, [2.0, 3.0])
    out = pfm_jit(
        jnp.asarray(G), jnp.asarray(G_MASK), partition=PARTITION, weights=w,
        raw_scale=jnp.asarray(scale), dedup=False,
    )
    np.testing.assert_allclose(np.asarray(out["hv"]), [1.04, 1.02], atol=1e-6)
    np.testing.assert_allclose(np.asarray(out["sp"]), [0.32, 0.73 / 3], atol=1e-6)
    assert float(out["mphv"]) == pytest.approx(1.04, abs=1e-6)
    assert float(out["mpsp"]) == pytest.approx(0.32, abs=1e-6)


def test_mphv_mpsp_helpers():
    assert float(metrics.mphv(jnp.asarray([0.2, 0.6]), jnp.asarray([0.5, 0.25]))) == (
        pytest.approx(0.25)
    )
    assert float(metrics.mpsp(jnp.asarray([0.1, 0.3]), jnp.asarray([1.0, 0.5]))) == (
        pytest.approx(0.25)
    )


# ------------------------------------------------------------------------------------------
# adjusted Jain (eq. 38-40)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "hvs, alpha, want",
    [
        ([0.3, 0.3], 0.1, 0.6 / 0.7),  # J = 1, S = .6/.7
        ([0.4, 0.0], 0.1, 0.4),  # J = .16/(2*.16) = .5, S = .4/.5
        ([0.1, 0.2, 0.3], 0.4, 0.36 / 0.42 * 0.6),  # K = 3: J = .36/(3*.14), S = .6/1
        ([0.0, 0.0], 0.1, 0.0),
        ([0.0, 0.0], 0.0, 0.0),  # degenerate alpha: still 0, no NaN
    ],
)
def test_adjusted_jain(hvs, alpha, want):
    assert float(jain_jit(jnp.asarray(hvs, jnp.float32), alpha)) == pytest.approx(want, abs=1e-6)
