"""Tests for the evolutionary operators: dominance, selection, negotiation, DE (docs/method.md §2-§5).

Every objective is maximised (docs/method.md §1). Expected values come from hand-labelled golden cases
(derivations in the comments) or from independent libraries: pymoo / moocore for
non-dominated sorting (both minimise by default, so points are negated or ``maximise=True``)
and pymoo's crowding distance (which returns the per-objective SUM divided by M, so ours is
pymoo × M on sets with distinct values). Nothing is compared against a stored output of the
code under test.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import moocore
import numpy as np
import pytest
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

from mppn_jax import algorithms
from mppn_jax.variation import de
from mppn_jax.core import negotiation, selection, sorting
from mppn_jax.core.negotiation import NegotiationState
from mppn_jax.algorithms import RankInputs

# ------------------------------------------------------------------------------------------
# Module-level jitted wrappers: each shape compiles once for the whole module.
# ------------------------------------------------------------------------------------------

front_jit = jax.jit(sorting.pareto_ranks)
nondom_jit = jax.jit(sorting.nondominated)
dup_jit = jax.jit(sorting.duplicates, static_argnames=("atol",))
mp_dom_jit = jax.jit(sorting.mp_dominance_matrix, static_argnames=("partition",))
mp_nd_jit = jax.jit(sorting.mp_nondominated, static_argnames=("partition",))

crowd_jit = jax.jit(sorting.crowding_distance)
# Revision 2's key, (group, Σ L_k) (fill="level_sum"): the golden cases below were derived for it.
rank_mppn_jit = jax.jit(algorithms.mppn.rank_by_level_sum)
rank_mpnds_jit = jax.jit(algorithms.mpnds.rank)


@jax.jit
def select_mppn(inputs, dup):
    return selection.environmental_selection(inputs.g, inputs.valid, algorithms.mppn.rank_by_level_sum(inputs), dup)


@jax.jit
def select_mpnds(inputs, dup):
    return selection.environmental_selection(inputs.g, inputs.valid, algorithms.mpnds.rank(inputs), dup)


PARTITION = ((0, 1), (2, 3))
MEM2 = negotiation.membership(PARTITION, 4)
ref_jit = jax.jit(negotiation.reference_point)
accept_jit = jax.jit(lambda g, valid, ref, eps: negotiation.acceptance(g, valid, ref, eps, MEM2))
update_jit = jax.jit(negotiation.update)

N_DE = 6
donors_jit = jax.jit(de.sample_donor_indices, static_argnums=1)
donors_many_jit = jax.jit(jax.vmap(functools.partial(de.sample_donor_indices, population_size=N_DE)))
cx_jit = jax.jit(de.binomial_crossover_mask, static_argnums=1)
de_jit = jax.jit(de.de_rand_1_bin)

N_PAD = 40  # random NDS sets use one padded shape per dimension


def _pymoo_ranks(points: np.ndarray) -> np.ndarray:
    """Front index (0 = best) by pymoo, maximisation via negation."""
    _, rank = NonDominatedSorting().do(-np.asarray(points, np.float64), return_rank=True)
    return np.asarray(rank)


# ==========================================================================================
# 1. dominance
# ==========================================================================================

# Hand-labelled 2-D case (maximise). Fronts by peeling:
#   front 0: p0 (5,1), p1 (4,4), p2 (1,5), p6 (4,4) [copy of p1: copies do not dominate]
#   front 1: p3 (3,3) [by p1], p7 (0,5) [by p2], p8 (5,0) [by p0]
#   front 2: p4 (2,2) [by p3], p11 (3,0.5) [by p3]
#   front 3: p9 (2,1) [by p4]
#   front 4: p5 (1,1) [by p9]
#   front 5: p10 (0,0) [by p5]
GOLDEN_2D = np.array(
    [[5, 1], [4, 4], [1, 5], [3, 3], [2, 2], [1, 1], [4, 4], [0, 5], [5, 0], [2, 1], [0, 0], [3, 0.5]],
    dtype=np.float32,
)
GOLDEN_2D_FRONTS = np.array([0, 0, 0, 1, 2, 4, 0, 1, 1, 3, 5, 2])


def test_pareto_ranks_golden_2d():
    got = np.asarray(front_jit(jnp.asarray(GOLDEN_2D), jnp.ones(len(GOLDEN_2D), bool)))
    np.testing.assert_array_equal(got, GOLDEN_2D_FRONTS)


def test_pareto_ranks_golden_invalid_rows():
    # Two invalid rows: one that would dominate everything, one NaN. They get index n and
    # the valid rows keep their hand-labelled fronts.
    pts = np.vstack([GOLDEN_2D[:6], [[100.0, 100.0]], GOLDEN_2D[6:], [[np.nan, 3.0]]]).astype(np.float32)
    valid = np.ones(len(pts), bool)
    valid[6] = False
    valid[-1] = False
    got = np.asarray(front_jit(jnp.asarray(pts), jnp.asarray(valid)))
    n = len(pts)
    assert got[6] == n and got[-1] == n
    np.testing.assert_array_equal(got[valid], GOLDEN_2D_FRONTS)


@pytest.mark.parametrize("d", [2, 3, 4])
@pytest.mark.parametrize("seed", range(4))
def test_pareto_ranks_vs_pymoo_moocore(d, seed):
    rng = np.random.default_rng(100 * d + seed)
    if seed % 2 == 0:
        pts = rng.integers(0, 4, size=(N_PAD, d)).astype(np.float32)  # many ties and copies
    else:
        pts = rng.normal(size=(N_PAD, d)).astype(np.float32)
        pts[5] = pts[3]  # an exact duplicate
    n_valid = int(rng.integers(10, N_PAD + 1))
    valid = np.zeros(N_PAD, bool)
    valid[rng.permutation(N_PAD)[:n_valid]] = True
    # invalid rows carry values that would dominate every valid row if they took part
    pts_in = pts.copy()
    pts_in[~valid] = 1e6
    got = np.asarray(front_jit(jnp.asarray(pts_in), jnp.asarray(valid)))
    np.testing.assert_array_equal(got[~valid], N_PAD)
    ref_pymoo = _pymoo_ranks(pts[valid])
    ref_moo = moocore.pareto_rank(pts[valid].astype(np.float64), maximise=True)
    np.testing.assert_array_equal(ref_pymoo, ref_moo)  # the two oracles agree
    np.testing.assert_array_equal(got[valid], ref_pymoo)

    nd = np.asarray(nondom_jit(jnp.asarray(pts_in), jnp.asarray(valid)))
    assert not nd[~valid].any()
    np.testing.assert_array_equal(
        nd[valid], moocore.is_nondominated(pts[valid].astype(np.float64), maximise=True, keep_weakly=True)
    )


def test_nondominated_golden_and_no_mask():
    got = np.asarray(nondom_jit(jnp.asarray(GOLDEN_2D)))  # valid=None: every row counts
    np.testing.assert_array_equal(got, GOLDEN_2D_FRONTS == 0)
    # invalidating p1 and p6 (the two (4,4)) promotes p3 (3,3) to the first front
    valid = np.ones(len(GOLDEN_2D), bool)
    valid[[1, 6]] = False
    got = np.asarray(nondom_jit(jnp.asarray(GOLDEN_2D), jnp.asarray(valid)))
    expected = np.zeros(len(GOLDEN_2D), bool)
    expected[[0, 2, 3]] = True
    np.testing.assert_array_equal(got, expected)


# Paper Fig. 2 idea: 5 policies, partition ((0,1),(2,3)), MP-front = {pi2, pi5}.
#   pi1 (1,1 | 1,1)     MP-dominated by everyone else
#   pi2 (3,3 | 3,3)
#   pi3 (2,2 | 2.5,3)   pi2 dominates it in party 0 ((3,3)>(2,2)) and party 1 ((3,3)>=(2.5,3))
#   pi4 (4,1 | 2,2)     pi5 dominates it in party 0 ((5,2)>(4,1)) and party 1 ((2,3)>=(2,2))
#   pi5 (5,2 | 2,3)
# pi2 vs pi5: neither dominates in party 0. pi5 vs pi3: party 1 (2,3) vs (2.5,3) fails.
FIG2 = np.array(
    [[1, 1, 1, 1], [3, 3, 3, 3], [2, 2, 2.5, 3], [4, 1, 2, 2], [5, 2, 2, 3]], dtype=np.float32
)
FIG2_DOM = np.zeros((5, 5), bool)
FIG2_DOM[1, [0, 2]] = True
FIG2_DOM[2, 0] = True
FIG2_DOM[3, 0] = True
FIG2_DOM[4, [0, 3]] = True


def test_mp_dominance_fig2_golden():
    valid = jnp.ones(5, bool)
    got = np.asarray(mp_dom_jit(jnp.asarray(FIG2), PARTITION, valid))
    np.testing.assert_array_equal(got, FIG2_DOM)
    nd = np.asarray(mp_nd_jit(jnp.asarray(FIG2), PARTITION, valid))
    np.testing.assert_array_equal(nd, [False, True, False, False, True])


def test_mp_nondominated_needs_every_party():
    # c dominates d in party 0 and equals it in party 1: ordinary Pareto dominance over all
    # four objectives holds, multi-party dominance does not (it needs domination in each party).
    # e is invalid and would MP-dominate everyone.
    pts = jnp.asarray(
        [[2, 2, 1, 1], [1, 1, 1, 1], [1, 1, 2, 2], [9, 9, 9, 9]], dtype=jnp.float32
    )
    valid = jnp.asarray([True, True, True, False])
    np.testing.assert_array_equal(np.asarray(mp_nd_jit(pts, PARTITION, valid)), [True, True, True, False])
    np.testing.assert_array_equal(np.asarray(nondom_jit(pts, valid)), [True, False, True, False])
    dom = np.asarray(mp_dom_jit(pts, PARTITION, valid))
    assert not dom.any()
    # with e valid it MP-dominates all three others
    dom_all = np.asarray(mp_dom_jit(pts, PARTITION, jnp.ones(4, bool)))
    np.testing.assert_array_equal(dom_all[3], [True, True, True, False])
    assert not dom_all[:3].any()


def test_duplicates_flags_later_copies_only():
    atol = 1e-3
    pts = np.array(
        [
            [0.0, 0.0],  # 0 first of its kind
            [1.0, 1.0],  # 1 first
            [0.0, 0.0005],  # 2 copy of 0 within atol
            [1.0, 1.0],  # 3 exact copy of 1
            [0.5, 0.5],  # 4 first
            [0.5, 0.502],  # 5 differs from 4 by 2*atol: not a copy
            [0.5, 0.5],  # 6 INVALID copy of 4: never flagged
            [0.5, 0.5],  # 7 valid copy of 4 (6 is invalid, 4 is the earlier valid copy)
            [7.0, 7.0],  # 8 INVALID
            [7.0, 7.0],  # 9 its only earlier copy is invalid: not flagged
        ],
        dtype=np.float32,
    )
    valid = np.ones(len(pts), bool)
    valid[[6, 8]] = False
    got = np.asarray(dup_jit(jnp.asarray(pts), jnp.asarray(valid), atol=atol))
    expected = np.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 0], bool)
    np.testing.assert_array_equal(got, expected)
    # without a mask, rows 6, 7 and 9 are later copies
    got = np.asarray(dup_jit(jnp.asarray(pts), None, atol=atol))
    np.testing.assert_array_equal(got, np.array([0, 0, 1, 1, 0, 0, 1, 1, 0, 1], bool))


def test_duplicates_default_atol_exact_copies():
    pts = jnp.asarray(GOLDEN_2D)
    got = np.asarray(dup_jit(pts, jnp.ones(len(GOLDEN_2D), bool)))
    expected = np.zeros(len(GOLDEN_2D), bool)
    expected[6] = True  # p6 = p1
    np.testing.assert_array_equal(got, expected)


# ==========================================================================================
# 2. selection
# ==========================================================================================

N_CROWD, M_CROWD = 20, 3


def _pymoo_crowding_times_m(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, np.float64)
    return calc_crowding_distance(g) * g.shape[1]


def _assert_crowding_equal(got, expected):
    got = np.asarray(got, np.float64)
    expected = np.asarray(expected, np.float64)
    np.testing.assert_array_equal(np.isposinf(got), np.isposinf(expected))
    fin = np.isfinite(expected)
    np.testing.assert_allclose(got[fin], expected[fin], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_crowding_single_stratum_vs_pymoo(seed):
    rng = np.random.default_rng(seed)
    g = rng.random((N_CROWD, M_CROWD)).astype(np.float32)  # distinct values a.s.
    got = crowd_jit(jnp.asarray(g), jnp.zeros(N_CROWD, jnp.int32), jnp.ones(N_CROWD, bool))
    _assert_crowding_equal(got, _pymoo_crowding_times_m(g))
    got = np.asarray(got)
    # boundary points of every objective are +inf, and they are exactly the infinite ones
    boundary = np.zeros(N_CROWD, bool)
    boundary[np.argmin(g, axis=0)] = True
    boundary[np.argmax(g, axis=0)] = True
    np.testing.assert_array_equal(np.isposinf(got), boundary)
    assert np.all(got[~boundary] > 0)


@pytest.mark.parametrize("seed", range(3))
def test_crowding_multiple_strata_vs_pymoo(seed):
    rng = np.random.default_rng(10 + seed)
    g = rng.random((N_CROWD, M_CROWD)).astype(np.float32)
    stratum = rng.integers(0, 4, size=N_CROWD).astype(np.int32)
    include = rng.random(N_CROWD) < 0.8
    got = np.asarray(crowd_jit(jnp.asarray(g), jnp.asarray(stratum), jnp.asarray(include)))
    expected = np.zeros(N_CROWD)
    for s in np.unique(stratum):
        rows = np.flatnonzero((stratum == s) & include)
        if len(rows):
            expected[rows] = _pymoo_crowding_times_m(g[rows]) if len(rows) > 2 else np.inf
    _assert_crowding_equal(got, expected)
    np.testing.assert_array_equal(got[~include], 0.0)


def test_crowding_small_strata_all_inf():
    # strata: {0} size 1, {1, 2} size 2, {3, 4, 5} size 3 (only the middle one, row 4, finite)
    g = jnp.asarray([[0.3, 0.3], [0.1, 0.9], [0.9, 0.1], [0.0, 1.0], [0.5, 0.5], [1.0, 0.0]], jnp.float32)
    stratum = jnp.asarray([7, 2, 2, 5, 5, 5], jnp.int32)
    got = np.asarray(crowd_jit(g, stratum, jnp.ones(6, bool)))
    assert np.all(np.isposinf(got[:4])) and np.isposinf(got[5])
    # row 4: obj 0 neighbours 0.0 and 1.0 over range 1 -> 1; obj 1 the same -> total 2
    np.testing.assert_allclose(got[4], 2.0, rtol=1e-6)


def test_crowding_excluded_rows_are_not_neighbours():
    # Five included rows on a line plus excluded rows placed between them (and one NaN row).
    # Included (x, 1-x) at x = 0, .25, .5, .75, 1: interior crowding per objective = 0.5,
    # total 1.0 each; the extremes are +inf. If the excluded rows acted as neighbours the
    # interior values would shrink.
    inc_x = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    exc_x = np.array([0.1, 0.4, 0.6, 0.9])
    xs = np.concatenate([inc_x, exc_x])
    g = np.stack([xs, 1.0 - xs], axis=1).astype(np.float32)
    g = np.vstack([g, [[np.nan, np.nan]]]).astype(np.float32)
    include = np.array([True] * 5 + [False] * 5)
    stratum = np.zeros(10, np.int32)
    got = np.asarray(crowd_jit(jnp.asarray(g), jnp.asarray(stratum), jnp.asarray(include)))
    np.testing.assert_array_equal(got[5:], 0.0)
    assert np.isposinf(got[0]) and np.isposinf(got[4])
    np.testing.assert_allclose(got[1:4], 1.0, rtol=1e-6)
    _assert_crowding_equal(got[:5], _pymoo_crowding_times_m(g[:5]))


# ---- hand-labelled environmental selection, K = 2, partition ((0,1),(2,3)) --------------
# rows (party-0 point | party-1 point):
#   r0 (1,0 | 1,0)        r1 (0,1 | 0,1)        r2 (.6,.3 | .3,.8)     r3 (.25,.25 | .8,.3)
#   r4 (.3,.6 | .25,.25)  r5 (.5,.5 | .5,.5)    r6 (.1,.1 | .1,.1)     r7 = r2 (duplicate)
#   r8 (.9,.05 | .05,.9)  r9 NaN (invalid)
# Party 0: r3 is dominated only by front-0 points (r2, r4, r5, r7) -> L0 = 1; r6 is dominated
# by r3 -> L0 = 2; everything else non-dominated. Party 1: r4 (.25,.25) -> L1 = 1 (by r2, r3,
# r5, r7); r6 -> 2 (by r4). Invalid -> n = 10 in both.
SEL_G = np.array(
    [
        [1.0, 0.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, 1.0],
        [0.6, 0.3, 0.3, 0.8],
        [0.25, 0.25, 0.8, 0.3],
        [0.3, 0.6, 0.25, 0.25],
        [0.5, 0.5, 0.5, 0.5],
        [0.1, 0.1, 0.1, 0.1],
        [0.6, 0.3, 0.3, 0.8],
        [0.9, 0.05, 0.05, 0.9],
        [np.nan, np.nan, np.nan, np.nan],
    ],
    dtype=np.float32,
)
SEL_VALID = np.array([True] * 9 + [False])
SEL_PF = np.array(
    [[0, 0], [0, 0], [0, 0], [1, 0], [0, 1], [0, 0], [2, 2], [0, 0], [0, 0], [10, 10]], np.int32
)
# acceptance (hand-given): r4 accepted by nobody (group 2), r8 only by party 1 (group 1),
# invalid r9 by nobody; the rest by both (group 0).
SEL_ACC = np.array(
    [[1, 1], [1, 1], [1, 1], [1, 1], [0, 0], [1, 1], [1, 1], [1, 1], [0, 1], [0, 0]], bool
)
SEL_DUP = np.array([0, 0, 0, 0, 0, 0, 0, 1, 0, 0], bool)


def _sel_inputs():
    return RankInputs(
        g=jnp.asarray(SEL_G),
        valid=jnp.asarray(SEL_VALID),
        party_ranks=jnp.asarray(SEL_PF),
        accept=jnp.asarray(SEL_ACC),
    )


def test_golden_selection_inputs_are_consistent():
    # the hand labels agree with the (separately tested) dominance operators
    valid = jnp.asarray(SEL_VALID)
    for k, party in enumerate(PARTITION):
        pf = np.asarray(front_jit(jnp.asarray(SEL_G[:, list(party)]), valid))
        np.testing.assert_array_equal(pf, SEL_PF[:, k])
    np.testing.assert_array_equal(np.asarray(dup_jit(jnp.asarray(SEL_G), valid)), SEL_DUP)


def test_environmental_selection_mppn_golden():
    # (group, ΣL) strata among unique valid rows:
    #   (0,0): r0 r1 r2 r5   (0,1): r3   (0,4): r6   (1,0): r8   (2,1): r4
    # Crowding in (0,0) over all 4 objectives (ranges are 1 in every objective):
    #   obj0 sorted r1 0, r5 .5, r2 .6, r0 1   -> r5 .6, r2 .5
    #   obj1 sorted r0 0, r2 .3, r5 .5, r1 1   -> r2 .5, r5 .7
    #   obj2 sorted r1 0, r2 .3, r5 .5, r0 1   -> r2 .5, r5 .7
    #   obj3 sorted r0 0, r5 .5, r2 .8, r1 1   -> r5 .8, r2 .5
    #   r5 = 2.8, r2 = 2.0, r0 = r1 = +inf. Singletons +inf. Duplicate r7 and invalid r9: 0.
    # Key (invalid, dup, group, ΣL, -crowding, index):
    #   r0, r1 (inf, by index), r5 (2.8), r2 (2.0), r3, r6, r8 (group 1 after group 0 even
    #   though ΣL = 0 < 4), r4, r7 (duplicate), r9 (invalid)
    sel = select_mppn(_sel_inputs(), jnp.asarray(SEL_DUP))
    np.testing.assert_array_equal(np.asarray(sel.order), [0, 1, 5, 2, 3, 6, 8, 4, 7, 9])
    crowd = np.asarray(sel.crowding)
    assert np.all(np.isposinf(crowd[[0, 1, 3, 4, 6, 8]]))
    np.testing.assert_allclose(crowd[[2, 5]], [2.0, 2.8], rtol=1e-5)
    np.testing.assert_array_equal(crowd[[7, 9]], 0.0)
    np.testing.assert_array_equal(np.asarray(sel.duplicate), SEL_DUP)
    # survivors for N = 5
    np.testing.assert_array_equal(np.asarray(sel.order)[:5], [0, 1, 5, 2, 3])


def test_environmental_selection_mpnds_golden_ignores_acceptance():
    # MPNDS strata by ΣL only: s0 {r0 r1 r2 r5 r8}, s1 {r3 r4}, s4 {r6}.
    # Crowding in s0:
    #   obj0 r1 0, r5 .5, r2 .6, r8 .9, r0 1    -> r5 .6, r2 .4, r8 .4
    #   obj1 r0 0, r8 .05, r2 .3, r5 .5, r1 1   -> r8 .3, r2 .45, r5 .7
    #   obj2 r1 0, r8 .05, r2 .3, r5 .5, r0 1   -> r8 .3, r2 .45, r5 .7
    #   obj3 r0 0, r5 .5, r2 .8, r8 .9, r1 1    -> r5 .8, r2 .4, r8 .2
    #   r5 2.8, r2 1.7, r8 1.2. s1 has size 2 -> both +inf.
    inputs = _sel_inputs()
    sel = select_mpnds(inputs, jnp.asarray(SEL_DUP))
    expected_order = [0, 1, 5, 2, 8, 3, 4, 6, 7, 9]
    np.testing.assert_array_equal(np.asarray(sel.order), expected_order)
    np.testing.assert_allclose(np.asarray(sel.crowding)[[5, 2, 8]], [2.8, 1.7, 1.2], rtol=1e-5)
    # acceptance plays no role: flipping it changes neither key nor order
    flipped = inputs._replace(accept=~inputs.accept & inputs.valid[:, None])
    np.testing.assert_array_equal(np.asarray(rank_mpnds_jit(flipped)), np.asarray(rank_mpnds_jit(inputs)))
    np.testing.assert_array_equal(np.asarray(select_mpnds(flipped, jnp.asarray(SEL_DUP)).order), expected_order)


def _lex_sign(a, b):
    return (a > b).astype(int) - (a < b).astype(int)


@pytest.mark.parametrize("seed", range(3))
def test_selection_random_invariants(seed):
    """Random K=2 candidate sets with ties, duplicates and NaN rows."""
    n, m = 16, 4
    rng = np.random.default_rng(seed)
    g = rng.integers(0, 3, size=(n, m)).astype(np.float32) / 2.0  # many ties and copies
    g[5], g[9], g[12] = g[2], g[3], g[2]  # explicit copies (besides chance ones)
    bad = rng.random(n) < 0.2
    bad[0] = True
    bad[[2, 3, 5, 9, 12]] = False
    g[bad] = np.nan
    valid = ~bad
    gj, vj = jnp.asarray(g), jnp.asarray(valid)
    pf = np.stack([np.asarray(front_jit(gj[:, list(p)], vj)) for p in PARTITION], axis=1)
    acc = (rng.random((n, 2)) < 0.6) & valid[:, None]
    dup = np.asarray(dup_jit(gj, vj))
    assert dup.any(), "the random case should contain duplicates"
    inputs = RankInputs(g=gj, valid=vj, party_ranks=jnp.asarray(pf), accept=jnp.asarray(acc))

    # rank_mppn orders exactly like the pair (group, ΣL) (docs/method.md §4)
    group = 2 - acc.sum(axis=1)
    lsum = pf.sum(axis=1)
    prim = np.asarray(rank_mppn_jit(inputs)).astype(np.int64)
    for i, j in itertools.product(range(n), repeat=2):
        pair = _lex_sign(group[i], group[j]) or _lex_sign(lsum[i], lsum[j])
        assert _lex_sign(prim[i], prim[j]) == pair, (i, j)
    np.testing.assert_array_equal(np.asarray(rank_mpnds_jit(inputs)), lsum)

    for select in (select_mppn, select_mpnds):
        order = np.asarray(select(inputs, jnp.asarray(dup)).order)
        assert sorted(order.tolist()) == list(range(n))
        n_unique = int((valid & ~dup).sum())
        n_dup = int((valid & dup).sum())
        # unique valid members first, then duplicates, then invalid rows
        assert np.all(valid[order[:n_unique]] & ~dup[order[:n_unique]])
        assert np.all(valid[order[n_unique : n_unique + n_dup]] & dup[order[n_unique : n_unique + n_dup]])
        assert np.all(~valid[order[n_unique + n_dup :]])


# ==========================================================================================
# 3. negotiation
# ==========================================================================================

# Golden acceptance case, M = 4, partition ((0,1),(2,3)), binary fractions throughout.
NEG_G = np.array(
    [
        [1.0, 0.5, 0.25, 0.75],
        [0.5, 1.0, 1.0, 0.5],
        [0.75, 0.75, 0.5, 1.0],
        [0.25, 0.25, 0.0, 0.0],
        [5.0, 5.0, 5.0, 5.0],  # invalid: must not set the ideal, accepted by nobody
        [np.nan, np.nan, np.nan, np.nan],  # invalid
    ],
    dtype=np.float32,
)
NEG_VALID = np.array([True, True, True, True, False, False])
NO_FIX = jnp.zeros(4, bool)
ZERO4 = jnp.zeros(4, jnp.float32)


def test_reference_point_ideal_and_fixed():
    ref = np.asarray(ref_jit(jnp.asarray(NEG_G), jnp.asarray(NEG_VALID), NO_FIX, ZERO4))
    np.testing.assert_array_equal(ref, [1.0, 1.0, 1.0, 1.0])
    fixed_mask = jnp.asarray([False, False, True, True])
    fixed_vals = jnp.asarray([9.0, 9.0, 0.5, 0.25], jnp.float32)  # 9.0 must be ignored
    ref = np.asarray(ref_jit(jnp.asarray(NEG_G), jnp.asarray(NEG_VALID), fixed_mask, fixed_vals))
    np.testing.assert_array_equal(ref, [1.0, 1.0, 0.5, 0.25])


@pytest.mark.parametrize("seed", range(3))
def test_reference_point_random(seed):
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(6, 4)).astype(np.float32)
    valid = rng.random(6) < 0.6
    valid[0] = True
    g[~valid] = 50.0
    g[~valid & (rng.random(6) < 0.5)] = np.nan
    fixed_mask = rng.random(4) < 0.5
    fixed_vals = rng.normal(size=4).astype(np.float32)
    got = np.asarray(ref_jit(jnp.asarray(g), jnp.asarray(valid), jnp.asarray(fixed_mask), jnp.asarray(fixed_vals)))
    expected = np.where(fixed_mask, fixed_vals, g[valid].max(axis=0))
    np.testing.assert_array_equal(got, expected)


def test_acceptance_golden():
    # ideal ref = (1,1,1,1). The smallest ε at which each party accepts, max_i (ref_i - g_i)⁺:
    # party 0: x0 max(0, .5) = .5, x1 max(.5, 0) = .5, x2 max(.25,.25) = .25, x3 .75
    # party 1: x0 max(.75,.25) = .75, x1 max(0, .5) = .5, x2 max(.5, 0) = .5, x3 1
    g, valid = jnp.asarray(NEG_G), jnp.asarray(NEG_VALID)
    ref = jnp.ones(4, jnp.float32)
    # ε = (0.25, 0.5): party 0 accepts only x2 (exactly on the boundary), party 1 x1 and x2.
    acc = np.asarray(accept_jit(g, valid, ref, jnp.asarray([0.25, 0.5], jnp.float32)))
    np.testing.assert_array_equal(
        acc, [[False, False], [False, True], [True, True], [False, False], [False, False], [False, False]]
    )
    # swapping ε matters: ε = (0.5, 0.25): party 0 accepts x0 x1 x2, party 1 none
    acc = np.asarray(accept_jit(g, valid, ref, jnp.asarray([0.5, 0.25], jnp.float32)))
    np.testing.assert_array_equal(acc[:, 0], [True, True, True, False, False, False])
    assert not acc[:, 1].any()
    # huge ε: every valid row accepted, invalid rows still by nobody
    acc = np.asarray(accept_jit(g, valid, ref, jnp.asarray([100.0, 100.0], jnp.float32)))
    np.testing.assert_array_equal(acc, np.repeat(NEG_VALID[:, None], 2, axis=1))


def test_hard_constraint_acceptance():
    # Party 1 is a hard constraint: fixed reference 0.5 for objectives 2, 3 and ε = 0, so it
    # accepts exactly the rows with g_2 >= .5 and g_3 >= .5: x1 (1, .5) and x2 (.5, 1).
    g, valid = jnp.asarray(NEG_G), jnp.asarray(NEG_VALID)
    ref = ref_jit(g, valid, jnp.asarray([False, False, True, True]), jnp.asarray([0, 0, 0.5, 0.5], jnp.float32))
    acc = np.asarray(accept_jit(g, valid, ref, jnp.asarray([1.0, 0.0], jnp.float32)))
    np.testing.assert_array_equal(acc[:, 1], [False, True, True, False, False, False])
    np.testing.assert_array_equal(acc[:, 0], NEG_VALID)


@pytest.mark.parametrize("seed", range(5))
def test_lemma1_acceptance_nested_in_epsilon(seed):
    n = 30
    rng = np.random.default_rng(seed)
    g = rng.random((n, 4)).astype(np.float32)
    valid = rng.random(n) < 0.9
    g[~valid] = np.nan
    gj, vj = jnp.asarray(g), jnp.asarray(valid)
    refs = [ref_jit(gj, vj, NO_FIX, ZERO4), jnp.asarray(rng.random(4) + 0.5, jnp.float32)]
    strict = 0
    for ref in refs:
        for _ in range(4):
            eps_b = rng.random(2).astype(np.float32) * 0.6
            eps_a = eps_b + rng.random(2).astype(np.float32) * 0.4 * (rng.random(2) < 0.8)
            assert np.all(eps_a >= eps_b)
            a = np.asarray(accept_jit(gj, vj, ref, jnp.asarray(eps_a)))
            b = np.asarray(accept_jit(gj, vj, ref, jnp.asarray(eps_b)))
            assert np.all(~b | a), "per-party acceptance must be nested in ε"
            ja, jb = a.all(axis=1), b.all(axis=1)
            assert np.all(~jb | ja), "joint acceptance must be nested in ε"
            assert not a[~valid].any()
            strict += int((a & ~b).sum())
    assert strict > 0  # the inclusions were not all trivial equalities


@pytest.mark.parametrize("seed", range(3))
def test_acceptance_matches_the_smallest_accepting_epsilon(seed):
    # all values are multiples of 1/8, so ref - g, ε and the comparisons are exact
    n = 24
    rng = np.random.default_rng(seed)
    g = (rng.integers(0, 9, size=(n, 4)) / 8.0).astype(np.float32)
    valid = rng.random(n) < 0.85
    gj, vj = jnp.asarray(g), jnp.asarray(valid)
    for ref in (ref_jit(gj, vj, NO_FIX, ZERO4), jnp.asarray(rng.integers(0, 9, size=4) / 8.0, jnp.float32)):
        # the smallest ε at which party k accepts x: max_i (ref_i - g_i)^+ over k's objectives
        r = np.asarray(ref)
        lv = np.stack([np.max(np.maximum(r[list(p)] - g[:, list(p)], 0.0), axis=1) for p in PARTITION], 1)
        for e0, e1 in itertools.product(range(0, 9, 2), repeat=2):
            eps = np.array([e0, e1], np.float32) / 8.0
            acc = np.asarray(accept_jit(gj, vj, ref, jnp.asarray(eps)))
            np.testing.assert_array_equal(acc, (lv <= eps[None, :]) & valid[:, None])


def _state(eps, prev):
    return negotiation.initial_state(eps, prev, jnp.zeros((4,)))


def _upd(state, joint, hv, tau, de_, emin, emax, jit=True):
    fn = update_jit if jit else negotiation.update
    return fn(
        state,
        jnp.asarray(joint, jnp.int32),
        jnp.asarray(hv, jnp.float32),
        jnp.asarray(tau, jnp.float32),
        jnp.asarray(de_, jnp.float32),
        jnp.asarray(emin, jnp.float32),
        jnp.asarray(emax, jnp.float32),
    )


def _close(x, y):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y, np.float32), rtol=1e-6, atol=1e-7)


def test_update_a_joint_large_shrinks_with_floor():
    # 0.5 * 0.9 = 0.45; 0.011 * 0.9 = 0.0099 -> floored at 0.01. hv irrelevant.
    for joint in (5, 7):  # |F_joint| = τ counts as large enough
        s = _upd(_state([0.5, 0.011], [0.3, 0.5]), joint, [0.1, 0.1], 5, 0.9, [0.01, 0.01], [1, 1])
        _close(s.epsilon, [0.45, 0.01])
        _close(s.prev_hv, [0.1, 0.1])


def test_update_b_one_party_fails_relaxes_the_other():
    # joint 4 < τ 5; party 0 hv 0.3 == prev 0.3 (not an increase: failed); party 1 improved.
    # -> only party 1 relaxes: 0.45 / 0.9 = 0.5; party 0 stays 0.4.
    s = _upd(_state([0.4, 0.45], [0.3, 0.5]), 4, [0.3, 0.6], 5, 0.9, [0.01, 0.01], [1, 1])
    _close(s.epsilon, [0.4, 0.5])
    _close(s.prev_hv, [0.3, 0.6])
    # relaxation capped at ε_max: 0.95 / 0.9 = 1.0556 -> 0.8
    s = _upd(_state([0.4, 0.95], [0.3, 0.5]), 4, [0.3, 0.6], 5, 0.9, [0.01, 0.01], [1, 0.8])
    _close(s.epsilon, [0.4, 0.8])
    # mirrored: party 1 fails (hv decreased), party 0 improved -> party 0 relaxes
    s = _upd(_state([0.4, 0.45], [0.3, 0.5]), 4, [0.35, 0.4], 5, 0.9, [0.01, 0.01], [1, 1])
    _close(s.epsilon, [0.4 / 0.9, 0.45])


def test_update_c_both_fail_both_relax():
    s = _upd(_state([0.4, 0.45], [0.3, 0.5]), 0, [0.2, 0.5], 5, 0.9, [0.01, 0.01], [1, 1])
    _close(s.epsilon, [0.4 / 0.9, 0.5])
    _close(s.prev_hv, [0.2, 0.5])


def test_update_d_both_improve_unchanged():
    s = _upd(_state([0.4, 0.45], [0.3, 0.5]), 4, [0.31, 0.51], 5, 0.9, [0.01, 0.01], [1, 1])
    _close(s.epsilon, [0.4, 0.45])
    _close(s.prev_hv, [0.31, 0.51])


@pytest.mark.parametrize(
    "joint,hv",
    [
        (9, [0.2, 0.2]),  # (a) shrink
        (1, [0.3, 0.9]),  # party 0 fails -> would relax party 1
        (1, [0.1, 0.1]),  # both fail
        (1, [0.9, 0.9]),  # both improve
    ],
)
def test_update_e_hard_constraint_stays_zero(joint, hv):
    s = _upd(_state([0.5, 0.0], [0.3, 0.5]), joint, hv, 5, 0.9, [0.01, 0.0], [1.0, 0.0])
    assert float(s.epsilon[1]) == 0.0
    if joint >= 5:
        _close(s.epsilon[0], 0.45)
    elif hv[1] <= 0.5:  # party 1 failed -> party 0 relaxes
        _close(s.epsilon[0], 0.5 / 0.9)
    else:
        _close(s.epsilon[0], 0.5)


def test_update_f_three_parties():
    # party 0 fails (0.2 < 0.3), parties 1 and 2 improve -> parties 1 and 2 relax, 0 unchanged
    s = _upd(_state([0.4, 0.45, 0.9], [0.3, 0.5, 0.1]), 2, [0.2, 0.6, 0.2], 5, 0.9, [0.01] * 3, [1, 1, 0.95])
    _close(s.epsilon, [0.4, 0.5, 0.95])
    _close(s.prev_hv, [0.2, 0.6, 0.2])
    # party 2 fails too -> party 0 relaxes as well (relaxed by party 2); 1 relaxed once only
    s = _upd(_state([0.4, 0.45, 0.5], [0.3, 0.5, 0.1]), 2, [0.2, 0.6, 0.1], 5, 0.9, [0.01] * 3, [1, 1, 1])
    _close(s.epsilon, [0.4 / 0.9, 0.5, 0.5 / 0.9])
    # only party 1 fails -> parties 0 and 2 relax
    s = _upd(_state([0.4, 0.45, 0.5], [0.3, 0.5, 0.1]), 2, [0.4, 0.5, 0.2], 5, 0.9, [0.01] * 3, [1, 1, 1])
    _close(s.epsilon, [0.4 / 0.9, 0.45, 0.5 / 0.9])
    # joint large: all three shrink
    s = _upd(_state([0.4, 0.45, 0.5], [0.3, 0.5, 0.1]), 6, [0.0, 0.0, 0.0], 5, 0.9, [0.01] * 3, [1, 1, 1])
    _close(s.epsilon, [0.36, 0.405, 0.45])


@pytest.mark.parametrize("seed", range(3))
def test_update_jit_equals_eager(seed):
    rng = np.random.default_rng(seed)
    st = _state(rng.random(2) * 0.9 + 0.05, rng.random(2))
    args = (int(rng.integers(0, 10)), rng.random(2), 5, 0.9, [0.01, 0.01], [1, 1])
    a = _upd(st, *args, jit=True)
    b = _upd(st, *args, jit=False)
    np.testing.assert_allclose(np.asarray(a.epsilon), np.asarray(b.epsilon), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(a.prev_hv), np.asarray(b.prev_hv))


# ==========================================================================================
# 4. differential evolution
# ==========================================================================================


@pytest.fixture(scope="module")
def donor_draws():
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    return np.asarray(donors_many_jit(keys))  # (2000, N, 3)


def test_donor_indices_distinct_in_range(donor_draws):
    r = donor_draws
    assert r.shape == (2000, N_DE, 3)
    assert r.min() >= 0 and r.max() < N_DE
    i = np.arange(N_DE)[None, :, None]
    assert np.all(r != i), "a donor equals its target"
    assert np.all(r[..., 0] != r[..., 1]) and np.all(r[..., 0] != r[..., 2]) and np.all(r[..., 1] != r[..., 2])


def test_donor_indices_uniform(donor_draws):
    # For each target i and each slot, the 5 admissible donors should each appear ~400 times.
    # Chi-square with 4 dof: 35 is far in the tail (p ~ 5e-7) and catches gross bias.
    draws = donor_draws.shape[0]
    for i in range(N_DE):
        others = [j for j in range(N_DE) if j != i]
        for slot in range(3):
            counts = np.array([(donor_draws[:, i, slot] == j).sum() for j in others])
            exp = draws / (N_DE - 1)
            chi2 = ((counts - exp) ** 2 / exp).sum()
            assert chi2 < 35, (i, slot, counts)
    # ordered triples are uniform too: 5*4*3 = 60 equally likely triples per target, pooled
    triples = donor_draws[:, 0, :]
    codes = triples[:, 0] * 36 + triples[:, 1] * 6 + triples[:, 2]
    _, counts = np.unique(codes, return_counts=True)
    assert len(counts) == 60
    exp = draws / 60
    assert ((counts - exp) ** 2 / exp).sum() < 120  # 59 dof; mean 59, sd ~11


def test_donor_indices_single_call():
    r = np.asarray(donors_jit(jax.random.PRNGKey(3), 4))  # smallest legal N
    for i in range(4):
        assert sorted(r[i].tolist()) == [j for j in range(4) if j != i]


def test_crossover_rate():
    n, d, cr = 8, 2000, 0.3
    for s in range(3):
        mask = np.asarray(cx_jit(jax.random.PRNGKey(s), (n, d), jnp.float32(cr)))
        # per row: the forced gene plus Binomial(D-1, CR) of the others
        total = mask.sum()
        mean = n * (1 + (d - 1) * cr)
        sd = np.sqrt(n * (d - 1) * cr * (1 - cr))
        assert abs(total - mean) < 5 * sd, (total, mean, sd)
        assert np.all(mask.sum(axis=1) >= 1)


def test_crossover_extremes():
    n, d = 8, 50
    for s in range(5):
        m0 = np.asarray(cx_jit(jax.random.PRNGKey(s), (n, d), jnp.float32(0.0)))
        np.testing.assert_array_equal(m0.sum(axis=1), 1)  # only the forced gene
        m1 = np.asarray(cx_jit(jax.random.PRNGKey(s), (n, d), jnp.float32(1.0)))
        assert m1.all()
    # the forced gene's position varies (over rows and keys) rather than sitting at one column
    pos = np.concatenate(
        [np.argmax(np.asarray(cx_jit(jax.random.PRNGKey(s), (n, d), jnp.float32(0.0))), axis=1) for s in range(5)]
    )
    assert len(np.unique(pos)) > 10


D_DE = 5


def test_de_rand_1_bin_reproduces_formula():
    # integer population and F = 0.5: the mutant is exact in float32, so equality is exact
    rng = np.random.default_rng(0)
    pop = rng.integers(-50, 50, size=(N_DE, D_DE)).astype(np.float32)
    f, cr = 0.5, 0.5
    for s in range(5):
        key = jax.random.PRNGKey(s)
        trial = np.asarray(de_jit(key, jnp.asarray(pop), jnp.float32(f), jnp.float32(cr)))
        # the function splits key -> (key_idx, key_cx)
        key_idx, key_cx = jax.random.split(key)
        idx = np.asarray(donors_jit(key_idx, N_DE))
        mask = np.asarray(cx_jit(key_cx, (N_DE, D_DE), jnp.float32(cr)))
        p64 = pop.astype(np.float64)
        mutant = p64[idx[:, 0]] + f * (p64[idx[:, 1]] - p64[idx[:, 2]])
        np.testing.assert_array_equal(trial[mask], mutant[mask])
        np.testing.assert_array_equal(trial[~mask], pop[~mask])
        assert (~mask).any()


def test_de_rand_1_bin_identifiable_donors():
    # CR = 1: every gene is the mutant. Row j of the population is 10^j, so
    # v = 10^a + 0.5 (10^b - 10^c) identifies the ordered triple (a, b, c) uniquely.
    pop = np.repeat((10.0 ** np.arange(N_DE))[:, None], D_DE, axis=1).astype(np.float32)
    table = {}
    for a, b, c in itertools.permutations(range(N_DE), 3):
        v = 10.0**a + 0.5 * (10.0**b - 10.0**c)
        assert v not in table
        table[v] = (a, b, c)
    seen = set()
    for s in range(20):
        trial = np.asarray(de_jit(jax.random.PRNGKey(100 + s), jnp.asarray(pop), jnp.float32(0.5), jnp.float32(1.0)))
        for i in range(N_DE):
            assert np.all(trial[i] == trial[i, 0])
            triple = table[float(trial[i, 0])]
            assert len(set(triple)) == 3 and i not in triple
            seen.add((i, triple))
    assert len(seen) > 50  # donors genuinely vary


def test_de_rand_1_bin_bounds_and_keys():
    rng = np.random.default_rng(1)
    pop = jnp.asarray(rng.normal(size=(N_DE, D_DE)) * 3, jnp.float32)
    low = jnp.full((D_DE,), -1.0, jnp.float32)
    high = jnp.full((D_DE,), 1.0, jnp.float32)
    f, cr = jnp.float32(0.5), jnp.float32(0.9)
    key = jax.random.PRNGKey(7)
    free = np.asarray(de_jit(key, pop, f, cr))
    clipped = np.asarray(de_jit(key, pop, f, cr, (low, high)))
    assert clipped.min() >= -1.0 and clipped.max() <= 1.0
    assert np.any(np.abs(free) > 1.0)  # clipping had something to do
    np.testing.assert_array_equal(clipped, np.clip(free, -1.0, 1.0))
    # same key -> identical; different key -> different
    np.testing.assert_array_equal(np.asarray(de_jit(key, pop, f, cr)), free)
    other = np.asarray(de_jit(jax.random.PRNGKey(8), pop, f, cr))
    assert not np.array_equal(other, free)
