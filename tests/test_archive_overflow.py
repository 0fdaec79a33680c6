"""The bounded MP-non-dominated archive past its capacity (docs/method.md §6; ``mppn_jax.core.archive``).

The archive is fed more mutually MP-non-dominated points than it can hold, over several updates,
mixed with points it must refuse (MP-dominated, copies within the tolerance, non-finite rows).
Its content after every update is checked against an independent numpy re-implementation of
the documented rule:

1. merge the archive with the candidates (archive rows first);
2. keep the valid rows that no valid row MP-dominates (Def. 3.2: Pareto-dominates in *every*
   party's objectives), and of each group of copies (within the tolerance) the first;
3. past the capacity the most crowded go first: sort by NSGA-II crowding distance over all
   normalised objectives, largest first, ties by merged index, and keep the first ``A``.

The front points have party 0's objectives on the line ``g0 + g1 = 1``, so no point ever
Pareto-dominates another in party 0 and therefore none MP-dominates another: every kept point is
MP-non-dominated among *all* points seen, however truncation went (a bounded archive cannot
promise that in general: a point it dropped may dominate a later one).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.core import archive, sorting

PARTITION = ((0, 1), (2, 3))
M = 4
CAPACITY = 8
TOL = sorting.DUPLICATE_TOL


# ---- the numpy reference ---------------------------------------------------------------------


def np_mp_nondominated(f: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Valid rows that no valid row Pareto-dominates in every party (brute force)."""
    n = len(f)
    out = ok.copy()
    for i in range(n):
        for j in range(n):
            if i == j or not (ok[i] and ok[j]):
                continue
            if all(np.all(f[j, p] >= f[i, p]) and np.any(f[j, p] > f[i, p]) for p in map(list, PARTITION)):
                out[i] = False
                break
    return out


def np_first_copies(f: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``keep`` without the rows that repeat an earlier kept row within ``TOL``."""
    out = keep.copy()
    for i in range(len(f)):
        if keep[i] and any(keep[j] and np.all(np.abs(f[i] - f[j]) <= TOL) for j in range(i)):
            out[i] = False
    return out


def np_crowding(f: np.ndarray) -> np.ndarray:
    """NSGA-II crowding distance of the rows of ``f`` (one set): per objective, sorted by value
    (ties by row), the two ends get +inf and the others (next − previous) / (max − min)."""
    n = len(f)
    d = np.zeros(n)
    for k in range(f.shape[1]):
        order = np.lexsort((np.arange(n), f[:, k]))
        v = f[order, k].astype(np.float64)
        span = v[-1] - v[0]
        dk = np.full(n, np.inf)
        if n > 2:
            dk[1:-1] = (v[2:] - v[:-2]) / span if span > 0 else 0.0
        d[order] += dk
    return d


def np_archive_update(arch_f, arch_ok, cand_f, cand_ok):
    """The rule of the module docstring; returns ``(rows kept (A', M), their crowding, the
    crowding of the first row cut)``, kept rows in the archive's order."""
    f = np.concatenate([arch_f, cand_f])
    ok = np.concatenate([arch_ok, cand_ok]) & np.all(np.isfinite(f), axis=1)
    keep = np_first_copies(f, np_mp_nondominated(np.where(ok[:, None], f, 0.0), ok))
    idx = np.flatnonzero(keep)
    crowd = np_crowding(f[idx])
    order = np.lexsort((idx, -crowd))  # largest crowding first, ties by merged index
    cut = crowd[order[CAPACITY]] if len(idx) > CAPACITY else None
    take = order[:CAPACITY]
    return f[idx[take]], crowd[take], cut


# ---- the data --------------------------------------------------------------------------------


def _front_points(rng, n):
    t = rng.uniform(0.05, 0.95, n)
    return np.stack([t, 1.0 - t, rng.uniform(0.05, 0.95, n), rng.uniform(0.05, 0.95, n)], axis=1).astype(np.float32)


def _batches():
    """Five updates: one under the capacity, then four of 12 front points plus rows to refuse."""
    rng = np.random.default_rng(7)
    batches = [(_front_points(rng, 5), np.ones(5, bool))]
    seen_front = [batches[0][0]]
    for _ in range(4):
        front = _front_points(rng, 12)
        extra = [
            front[0] - 0.04,  # MP-dominated by front[0] (worse everywhere)
            front[3] - np.array([0.0, 0.0, 0.0, 0.02], np.float32),  # dominated in both parties
            front[5] + np.float32(1e-7),  # a copy of front[5] within TOL (later row: dropped)
            seen_front[-1][2],  # an exact copy of a point from the previous update
            np.full(M, np.nan, np.float32),  # a diverged member (invalid)
            np.array([np.inf, 0.5, 0.5, 0.5], np.float32),  # an infinite objective (invalid)
        ]
        f = np.concatenate([front, np.stack(extra).astype(np.float32)])
        ok = np.all(np.isfinite(f), axis=1)
        perm = rng.permutation(len(f))  # the refusals are not all at the end
        batches.append((f[perm], ok[perm]))
        seen_front.append(front)
    return batches


def test_archive_overflow_follows_the_documented_rule():
    low, high = jnp.zeros((M,)), jnp.ones((M,))  # g = f
    update = jax.jit(archive.update, static_argnames=("partition", "duplicate_tol"))
    batches = _batches()
    arch = archive.empty(CAPACITY, 1, M)
    seen = []
    for step, (f, ok) in enumerate(batches):
        before_ok = np.asarray(arch.valid)
        before = np.asarray(arch.fitness)[before_ok]
        params = jnp.arange(len(f), dtype=jnp.float32)[:, None] + 100.0 * step  # θ names its row
        arch = update(arch, params, jnp.asarray(f), jnp.asarray(ok), low, high, partition=PARTITION,
                      duplicate_tol=TOL)
        seen.append(f[ok])
        got_ok = np.asarray(arch.valid)
        got = np.asarray(arch.fitness)[got_ok]

        # 1. Exactly the reference's rows, in the reference's order, valid rows first.
        want, crowd, cut = np_archive_update(before, np.ones(len(before), bool), f, ok)
        if cut is not None and np.isfinite(cut):
            # The reference's cut must be clear, or float32 against float64 could flip it.
            assert np.min(crowd) - cut > 1e-4, (step, np.min(crowd), cut)
        assert got.shape == want.shape and np.array_equal(got, want), (step, got, want)
        assert np.all(got_ok[: got_ok.sum()])

        # 2. Properties that do not need the reference.
        assert got_ok.sum() == (5 if step == 0 else CAPACITY)  # full once overflowed
        assert np.all(np.isfinite(got))
        for i in range(len(got)):  # no two rows within the tolerance
            for j in range(i):
                assert not np.all(np.abs(got[i] - got[j]) <= TOL), (step, i, j)
        everything = np.concatenate(seen)
        nd_all = np_mp_nondominated(everything, np.ones(len(everything), bool))
        for row in got:  # every kept row is an MP-non-dominated point among all points seen
            match = np.flatnonzero(np.all(everything == row, axis=1))
            assert len(match) and nd_all[match].all(), (step, row)
        # The extremes of the merged non-dominated set (infinite crowding; at most 2M = 8 of
        # them, the capacity) are never the ones truncated.
        union = np.concatenate([before, f[ok]])
        nd_union = union[np_mp_nondominated(union, np.ones(len(union), bool))]
        np.testing.assert_array_equal(got.max(axis=0), nd_union.max(axis=0))
        np.testing.assert_array_equal(got.min(axis=0), nd_union.min(axis=0))
        # θ travels with its objectives: each kept row's parameters name the candidate it was.
        for p, row in zip(np.asarray(arch.params)[got_ok][:, 0], got):
            s, i = divmod(int(round(p)), 100)
            np.testing.assert_array_equal(batches[s][0][i], row)
