"""``mppn``'s fill key inside the ε groups (SPEC revision 3 §4, paper Alg. 2 line 20;
docs/method.md §4): ``rank`` (NSGA-II's non-domination rank over all M objectives, the default),
``level_sum`` (revision 2's ``Σ_k L_k``) and ``crowding`` (no key).

Oracles: hand-derived golden orders on test_operators' candidate set (derivations in the
comments), pymoo's non-dominated sorting and crowding distance on random candidate sets, and an
uninterrupted run for a checkpoint written before the field existed. The ``level_sum`` goldens
are test_operators' ``mppn`` cases (revision 2), and test_obs_norm's stored digests run with it.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

from mppn_jax import Config, ConfigError, algorithms, dtlz2, evolve
from mppn_jax.core import selection, sorting
from mppn_jax.algorithms import RankInputs, mppn
from mppn_jax.cli import build_parser, config_from_args
from tests.test_operators import SEL_ACC, SEL_DUP, SEL_G, SEL_PF, SEL_VALID


@jax.jit
def _select_all(inputs, dup):
    """Selection under each fill key, one compile."""
    return {fill: selection.environmental_selection(inputs.g, inputs.valid, mppn.RANKS[fill](inputs), dup)
            for fill in mppn.FILLS}


def _sel_inputs():
    return RankInputs(g=jnp.asarray(SEL_G), valid=jnp.asarray(SEL_VALID), party_ranks=jnp.asarray(SEL_PF),
                      accept=jnp.asarray(SEL_ACC))


def test_rank_fill_golden():
    # Pareto over all 4 objectives among the valid rows: only r6 (.1,.1,.1,.1) is dominated
    # (by r2, r3, r4, r5), so r6 has rank 1 and every other valid row rank 0 (r7 = r2 ties).
    # Groups (test_operators): r4 2, r8 1, the rest 0. Strata (group, rank) among unique valid:
    #   (0,0): r0 r1 r2 r3 r5   (0,1): r6   (1,0): r8   (2,0): r4
    # Crowding in (0,0), every objective's range 1:
    #   obj0 r1 0, r3 .25, r5 .5, r2 .6, r0 1  -> r3 .5, r5 .35, r2 .5
    #   obj1 r0 0, r3 .25, r2 .3, r5 .5, r1 1  -> r3 .3, r2 .25, r5 .7
    #   obj2 r1 0, r2 .3, r5 .5, r3 .8, r0 1   -> r2 .5, r5 .5, r3 .5
    #   obj3 r0 0, r3 .3, r5 .5, r2 .8, r1 1   -> r3 .5, r5 .5, r2 .5
    #   r5 2.05, r3 1.8, r2 1.75; r0, r1 +inf; the singletons +inf.
    # (level_sum puts r3 in a stratum of its own behind r2: [0, 1, 5, 2, 3, ...].)
    sel = _select_all(_sel_inputs(), jnp.asarray(SEL_DUP))["rank"]
    np.testing.assert_array_equal(np.asarray(sel.order), [0, 1, 5, 3, 2, 6, 8, 4, 7, 9])
    crowd = np.asarray(sel.crowding)
    np.testing.assert_allclose(crowd[[5, 3, 2]], [2.05, 1.8, 1.75], rtol=1e-5)
    assert np.all(np.isposinf(crowd[[0, 1, 4, 6, 8]]))
    np.testing.assert_array_equal(crowd[[7, 9]], 0.0)


def test_crowding_fill_golden():
    # One stratum per group. Group 0 among unique valid: r0 r1 r2 r3 r5 r6, ranges 1:
    #   obj0 r1 0, r6 .1, r3 .25, r5 .5, r2 .6, r0 1  -> r6 .25, r3 .4, r5 .35, r2 .5
    #   obj1 r0 0, r6 .1, r3 .25, r2 .3, r5 .5, r1 1  -> r6 .25, r3 .2, r2 .25, r5 .7
    #   obj2 r1 0, r6 .1, r2 .3, r5 .5, r3 .8, r0 1   -> r6 .3, r2 .4, r5 .5, r3 .5
    #   obj3 r0 0, r6 .1, r3 .3, r5 .5, r2 .8, r1 1   -> r6 .3, r3 .4, r5 .5, r2 .5
    #   r5 2.05, r2 1.65, r3 1.5, r6 1.1 (dominated, but no key says so).
    sel = _select_all(_sel_inputs(), jnp.asarray(SEL_DUP))["crowding"]
    np.testing.assert_array_equal(np.asarray(sel.order), [0, 1, 5, 2, 3, 6, 8, 4, 7, 9])
    np.testing.assert_allclose(np.asarray(sel.crowding)[[5, 2, 3, 6]], [2.05, 1.65, 1.5, 1.1], rtol=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_rank_fill_is_group_then_pymoo_rank_then_pymoo_crowding(seed):
    """Random K = 2 candidate sets (distinct values, some NaN rows): the survivors' order is the
    lexicographic ``(invalid, group, pymoo's front index over all M, −pymoo's crowding, index)``."""
    n, m = 24, 4
    rng = np.random.default_rng(100 + seed)
    g = rng.random((n, m)).astype(np.float32)
    g[:, 2:] = 1.0 - g[:, :2] + 0.3 * g[:, 2:]  # conflict between the parties: several fronts
    valid = rng.random(n) > 0.15
    g[~valid] = np.nan
    accept = (rng.random((n, 2)) < 0.6) & valid[:, None]
    gj, vj = jnp.asarray(np.where(valid[:, None], g, 0.0)), jnp.asarray(valid)
    party = np.stack([np.asarray(sorting.pareto_ranks(gj[:, list(p)], vj)) for p in ((0, 1), (2, 3))], axis=1)
    dup = jnp.zeros(n, bool)  # distinct values almost surely
    inputs = RankInputs(g=gj, valid=vj, party_ranks=jnp.asarray(party), accept=jnp.asarray(accept))
    sel = _select_all(inputs, dup)["rank"]

    rows = np.flatnonzero(valid)
    front = np.full(n, n)
    for r, members in enumerate(NonDominatedSorting().do(-g[rows].astype(np.float64))):  # pymoo minimises
        front[rows[members]] = r
    group = 2 - accept.sum(axis=1)
    crowd = np.zeros(n)
    for key in {(a, b) for a, b in zip(group[rows], front[rows])}:
        s = rows[(group[rows] == key[0]) & (front[rows] == key[1])]
        crowd[s] = calc_crowding_distance(g[s].astype(np.float64)) * m if len(s) > 2 else np.inf
    expected = np.lexsort((np.arange(n), -crowd, front, group, ~valid))
    assert len(set(zip(group[rows], front[rows]))) > 2, "the case should have several strata"
    np.testing.assert_array_equal(np.asarray(sel.order), expected)


def test_with_fill_reaches_mppn_and_mppn_moppo_only():
    for fill in mppn.FILLS:
        assert algorithms.with_fill(algorithms.get("mppn"), fill).rank is mppn.RANKS[fill]
        assert algorithms.with_fill(algorithms.get("mppn_moppo"), fill).rank is mppn.RANKS[fill]
        assert algorithms.with_fill(algorithms.get("mppn_moppo"), fill).policy_gradient
        for other in ("mpnds", "nsga2", "cnsga2", "optmpnds", "optmpnds2"):
            assert algorithms.with_fill(algorithms.get(other), fill) is algorithms.get(other)
    assert algorithms.get("mppn").rank is mppn.rank_by_nondomination  # SPEC rev 3's default
    assert Config().fill == "rank"
    own = algorithms.get("mppn")._replace(name="mine")  # a user's value keeps its own rank
    assert algorithms.with_fill(own, "level_sum") is own


def test_a_bad_fill_is_one_line_naming_the_field_and_values():
    with pytest.raises(ConfigError, match=r"^config\.fill: got 'sum'; allowed: rank \| level_sum \| crowding$"):
        Config(fill="sum")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--fill", "sum"])
    args = build_parser().parse_args(["run", "--fill", "crowding", "--env", "dtlz2"])
    assert config_from_args(args).fill == "crowding"


# test_scored_sets' shapes (its programs come from the persistent cache): two parties, so the
# level sum and the rank over all M differ (with one party they are the same key).
BASE = dict(env="dtlz2", population_size=8, generations=3, archive_size=8, metric_weights=(0.5, 0.5), progress=False,
            seed=4)


def _problem():
    return dtlz2(num_objectives=4, k=3, partition=((0, 1), (2, 3)))


def test_a_checkpoint_from_before_the_field_resumes_as_level_sum(tmp_path):
    """A run written before SPEC revision 3 ranked by the level sum; resuming its checkpoint must
    go on ranking so, and give the uninterrupted level-sum run bit for bit (while the default
    ``rank`` gives a different run from the same seed, so the field reaches the step)."""
    full = evolve(Config(**BASE, fill="level_sum"), problem=_problem())
    for fill in ("rank", "crowding"):
        assert not np.array_equal(evolve(Config(**BASE, fill=fill), problem=_problem()).population, full.population)
    evolve(Config(**{**BASE, "generations": 2}, fill="level_sum"), problem=_problem(), out_dir=str(tmp_path))
    path = tmp_path / "checkpoint.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    config = json.loads(str(arrays["config_json"]))
    assert config.pop("fill") == "level_sum"  # as an older version wrote it: no such field
    arrays["config_json"] = np.asarray(json.dumps(config))
    np.savez(path, **arrays)
    resumed = evolve(Config(**BASE, fill="level_sum"), problem=_problem(), resume=str(path))
    np.testing.assert_array_equal(resumed.population, full.population)
    from mppn_jax.runner.checkpoint import read_header

    assert read_header(str(path))["config"]["fill"] == "level_sum"
    with pytest.raises(ConfigError, match="fill"):  # the default would be a different run
        evolve(Config(**BASE), problem=_problem(), resume=str(path))
