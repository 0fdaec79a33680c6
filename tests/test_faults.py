"""Fault injection: members whose evaluation diverges (NaN, +inf, −inf objectives).

Two problems built with ``function_problem``:

- *scattered faults*: a fixed rule on θ makes some members NaN, +inf or −inf. Every batch the
  problem evaluates is recorded on the host (a ``jax.debug.callback``), so the number of faults
  in each generation's offspring is counted independently, in numpy, from the rule;
- *whole-generation faults*: a host-side call counter makes *every* member of chosen
  evaluations NaN: the initial population, then the first generation's offspring (so the whole
  candidate set C = P ∪ Q is invalid), then a later generation's offspring.

The run must complete, never select an invalid member while a valid one is available, keep
non-finite rows out of the front and the archive, and report the invalid members of C in
``history["num_invalid"]`` (docs/method.md §6). Selection sorts invalid members last, so the parents of a
generation hold invalid members only when its predecessor's C had fewer than N valid ones:

    num_invalid[g] = invalid parents[g] + faults(Q_g),
    invalid parents[g + 1] = max(0, N − (2N − num_invalid[g])),  invalid parents[1] = faults(P_0).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import io_callback

from mppn_jax import Config, evolve, function_problem

N = 8


def _objectives(x):
    return jnp.stack([x[0], 1.0 - jnp.sqrt(x[0]) + 0.5 * x[2]])


def _fault_kind(x):
    """The rule, in one place for JAX and numpy: 1 = NaN, 2 = +inf, 3 = −inf, 0 = fine.

    Comparisons only (no arithmetic), so JAX's float32 and numpy's give the same verdict.
    """
    nan = x[..., 1] > 0.75
    pinf = ~nan & (x[..., 2] > 0.8)
    ninf = ~nan & ~pinf & (x[..., 1] < 0.25)
    return 1 * nan + 2 * pinf + 3 * ninf


def _scattered_problem():
    def fn(x):
        kind = _fault_kind(x)
        f = _objectives(x)
        f = jnp.where(kind == 1, jnp.nan, f)
        f = jnp.where(kind == 2, f.at[0].set(jnp.inf), f)  # +inf would dominate if it counted
        return jnp.where(kind == 3, f.at[1].set(-jnp.inf), f)

    base = function_problem(fn, 3, ((0,), (1,)), low=(0.0, 0.0), high=(1.0, 1.5), name="scattered_faults")
    log = []

    def evaluate(key, params):
        jax.debug.callback(lambda p: log.append(np.array(p)), params, ordered=True)
        return base.evaluate(key, params)

    return dataclasses.replace(base, evaluate=evaluate), log


def _whole_generation_problem(bad_calls):
    base = function_problem(_objectives, 3, ((0,), (1,)), low=(0.0, 0.0), high=(1.0, 1.5),
                            name="whole_generation_faults")
    calls = []

    def next_call_is_bad():
        calls.append(len(calls))
        return np.bool_(calls[-1] in bad_calls)

    def evaluate(key, params):
        bad = io_callback(next_call_is_bad, jax.ShapeDtypeStruct((), jnp.bool_), ordered=True)
        return jnp.where(bad, jnp.nan, base.evaluate(key, params))

    return dataclasses.replace(base, evaluate=evaluate), calls


def _expected_num_invalid(faults_per_batch):
    """The docstring's recursion; ``faults_per_batch[0]`` is the initial population's."""
    invalid_parents, out = faults_per_batch[0], []
    for q in faults_per_batch[1:]:
        out.append(invalid_parents + q)
        invalid_parents = max(0, N - (2 * N - out[-1]))
    return np.array(out)


def _check_outputs_finite(r):
    assert np.all(np.isfinite(r.front_objectives)) and np.all(np.isfinite(r.archive_objectives))
    assert len(r.front_objectives) > 0 and len(r.archive_objectives) > 0
    for k in ("mphv", "mpsp", "hv", "sp", "epsilon", "population_hv", "consensus_mphv"):
        assert np.all(np.isfinite(r.history[k])), k
    assert np.isfinite(r.final["mphv"]) and np.all(np.isfinite(r.final["hv"]))


# cnsga2 as well: there the ranking alone does not put invalid members last (an invalid member
# and an infeasible valid one can share a key), so selection's own "invalid last" key is tested.
@pytest.mark.parametrize("algorithm", ["mppn", "cnsga2"])
def test_scattered_nan_and_inf_members_are_counted_and_never_selected(algorithm):
    generations = 8
    problem, log = _scattered_problem()
    r = evolve(Config(env="custom", algorithm=algorithm, population_size=N, generations=generations, seed=1,
                      progress=False, archive_size=16), problem=problem)
    assert len(log) == generations + 1  # the initial population, then N offspring per generation
    kinds = [_fault_kind(batch) for batch in log]
    faults = [int(np.sum(k > 0)) for k in kinds]
    # The injection really happened, in all three forms, and past the first generation.
    assert sum(faults[1:]) > 0 and {1, 2, 3} <= set(np.concatenate(kinds).tolist()), faults
    # The count follows the recursion exactly: invalid members survive only into the places
    # that valid ones could not fill. Both cases occur here: early on C has fewer than N valid
    # members (faults are common at first), later enough of them.
    np.testing.assert_array_equal(r.history["num_invalid"], _expected_num_invalid(faults))
    valid_c = 2 * N - r.history["num_invalid"]
    assert np.any(valid_c < N) and np.any(valid_c >= N), valid_c
    assert valid_c[-1] >= N and np.all(r.valid) and np.all(np.isfinite(r.fitness))
    # The survivors are evaluated members that the rule leaves alone.
    evaluated = np.concatenate(log)
    for theta in r.population:
        assert np.any(np.all(evaluated == theta, axis=1))
    assert np.all(_fault_kind(r.population) == 0)
    _check_outputs_finite(r)


def test_whole_generations_of_nan_members():
    # Evaluation 0 = the initial population, evaluation g = generation g's offspring.
    bad = {0, 1, 4}
    problem, calls = _whole_generation_problem(bad)
    generations = 6
    r = evolve(Config(env="custom", population_size=N, generations=generations, seed=2, progress=False,
                      archive_size=16), problem=problem)
    assert len(calls) == generations + 1
    faults = [N if c in bad else 0 for c in range(generations + 1)]
    want = _expected_num_invalid(faults)
    # By hand: gen 1: all of C; gen 2: the N invalid parents; gen 4: the N offspring.
    np.testing.assert_array_equal(want, [2 * N, N, 0, N, 0, 0])
    np.testing.assert_array_equal(r.history["num_invalid"], want)
    # In generation 1 there is nothing valid to score; the run goes on and recovers.
    assert r.history["front_size"][0] == 0 and r.history["mphv"][0] == 0
    assert np.all(r.history["front_size"][1:] > 0)
    assert np.all(r.valid) and np.all(np.isfinite(r.fitness))
    _check_outputs_finite(r)
