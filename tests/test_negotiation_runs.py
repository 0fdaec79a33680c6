"""The negotiation of ε (docs/method.md §3) followed through real ``evolve`` runs.

``test_operators`` checks ``negotiation.update`` on hand-made inputs; here the rule is checked
where it matters: inside the jitted generation step, fed by the step's own ``|F_joint|`` and
party HVs. The problems are built so that each party's HV behaviour is known by construction:

- party A's single objective is a constant, so its HV can never increase (it always "fails");
- party B's single objective is ``θ_0`` on ``θ ∈ [0, 1]^2`` (DE clips to the box), so its HV
  (1-D: the best ``θ_0`` of the selected population) is at most 1, and a hand-made initial
  population fixes its starting value: 0.5 (room to improve) or 1 (optimal from the start).

Expected ε sequences are computed by hand from the rule (docs/method.md §3):

1. ``|F_joint| ≥ τ``: every ``ε ← max(ε·Δε, ε_min)``;
2. otherwise every party k whose HV did not increase relaxes every other party j:
   ``ε_j ← min(ε_j / Δε, ε_max_j)``;
3. with ``relaxation="expire"`` a relaxation lasts W generations: ``ε = base / Δε^r`` (capped),
   ``r`` = the party's relaxations in the last W generations, ``base`` = ε_init shrunk by rule 1.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from mppn_jax import Config, evolve, function_problem

N = 8
GENERATIONS = 12
DELTA = 0.8
CONSTANT_A = 0.5  # party A's objective value, normalised (low 0, high 1)


def _two_party_problem(best_theta0: float):
    """Party A: the constant ``CONSTANT_A``; party B: ``θ_0``. The initial population is a grid
    whose best ``θ_0`` is ``best_theta0``, so party B's initial HV is exactly that value."""

    def fn(x):
        # 0 * x[1] keeps the output's dtype and shape tied to θ without changing the value.
        return jnp.stack([CONSTANT_A + 0.0 * x[1], x[0]])

    problem = function_problem(fn, 2, ((0,), (1,)), low=(0.0, 0.0), high=(1.0, 1.0), bounds=(0.0, 1.0),
                               name=f"stall_a_b{best_theta0}", party_names=("A", "B"))

    def init(key, n):
        del key  # deterministic grid: the initial HVs are known by construction
        i = jnp.arange(n, dtype=jnp.float32)
        return jnp.stack([best_theta0 * i / (n - 1), (i + 0.5) / n], axis=1)

    return dataclasses.replace(problem, init=init)


@pytest.fixture(scope="module")
def improvable():
    """A stalls forever; B starts at HV 0.5 and can improve up to 1."""
    return _two_party_problem(0.5)


def _run(problem, relaxation="ratchet", **knobs):
    cfg = Config(env="custom", algorithm="mppn", population_size=N, generations=GENERATIONS, seed=3,
                 progress=False, archive_size=16, delta_epsilon=DELTA, relaxation=relaxation, **knobs)
    return evolve(cfg, problem=problem)


def _check_epsilon_used(r, eps_init):
    # The ε a generation ranks with is the one the previous generation's update produced.
    used, eps = r.history["epsilon_used"], r.history["epsilon"]
    np.testing.assert_allclose(used[0], eps_init, rtol=1e-6)
    np.testing.assert_allclose(used[1:], eps[:-1], rtol=0)


def test_tau_zero_shrinks_geometrically_to_the_floor(improvable):
    # τ = 0: |F_joint| ≥ τ holds in every generation, whatever the HVs do.
    eps_init, eps_min = np.array([0.5, 0.3]), np.array([0.1, 0.05])
    r = _run(improvable, tau=0.0, epsilon_init=tuple(eps_init), epsilon_min=tuple(eps_min))
    eps = r.history["epsilon"]
    assert eps.shape == (GENERATIONS, 2)
    g = np.arange(1, GENERATIONS + 1)[:, None]
    want = np.maximum(eps_init[None, :] * DELTA**g, eps_min[None, :])
    np.testing.assert_allclose(eps, want, rtol=1e-6)
    # Both floors are reached within the run (0.5·0.8^8 < 0.1, 0.3·0.8^9 < 0.05) and then held.
    np.testing.assert_allclose(eps[-1], eps_min, rtol=1e-6)
    _check_epsilon_used(r, eps_init)


@pytest.fixture(scope="module")
def optimal():
    """B's initial grid already holds θ_0 = 1, the box maximum: neither HV can ever increase."""
    return _two_party_problem(1.0)


@pytest.mark.parametrize("relaxation", ["ratchet", "expire", "ceiling"])
def test_tau_above_2n_relaxes_to_the_ceiling_when_every_hv_stalls(optimal, relaxation):
    # Neither HV can increase, so each party relaxes the other in every generation;
    # |F_joint| <= 2N < τ, so rule 1 never fires. Under "expire" (W = 3) every relaxation still
    # in force counts, at most W of them; under "ceiling" none lifts ε above ε_init.
    eps_init, eps_max, window = np.array([0.1, 0.2]), np.array([0.5, 0.9]), 3
    r = _run(optimal, relaxation, tau=float(2 * N + 1), epsilon_init=tuple(eps_init), epsilon_min=0.0,
             epsilon_max=tuple(eps_max), relax_window=window)
    hv = r.history["population_hv"]
    np.testing.assert_allclose(hv, np.broadcast_to([CONSTANT_A, 1.0], hv.shape), rtol=1e-6)  # the premise
    assert np.all(r.history["joint_size"] < 2 * N + 1)
    g = np.arange(1, GENERATIONS + 1)[:, None]
    steps = {"ratchet": g, "expire": np.minimum(g, window), "ceiling": 0 * g}[relaxation]
    want = np.minimum(eps_init[None, :] / DELTA**steps, eps_max[None, :])
    np.testing.assert_allclose(r.history["epsilon"], want, rtol=1e-6)
    if relaxation == "ratchet":
        np.testing.assert_allclose(r.history["epsilon"][-1], eps_max, rtol=1e-6)  # 0.1/0.8^12 > 0.5
    _check_epsilon_used(r, eps_init)


def test_only_the_other_party_relaxes_when_one_party_alone_stalls(improvable):
    # A's HV is constant, so A relaxes B in every generation; B relaxes A only in the generations
    # where B's HV did not increase. This is what kills the mutation "compare prev_hv with
    # itself" (every party then counts as failed and A would relax every generation too).
    eps_init, eps_max = np.array([0.05, 0.05]), np.array([1.0, 0.3])
    r = _run(improvable, tau=100.0, epsilon_init=tuple(eps_init), epsilon_min=0.0, epsilon_max=tuple(eps_max))
    hv = r.history["population_hv"]
    np.testing.assert_allclose(hv[:, 0], CONSTANT_A, rtol=1e-6)
    # B's HV as the run recorded it, checked against what is known by construction: it starts
    # from the grid's 0.5, never decreases (the best θ_0 has group 0 and front 0 in both parties,
    # so it always survives), stays <= 1 (the box), and ends as the final population's best θ_0.
    hv_b = np.concatenate([[0.5], hv[:, 1]])
    assert np.all(np.diff(hv_b) >= 0) and hv_b[-1] <= 1.0
    np.testing.assert_allclose(hv_b[-1], np.max(r.fitness[:, 1]), rtol=1e-6)
    improved = np.diff(hv_b) > 0  # (G,) B's HV increased in generation g
    # The test needs both kinds of generation: B improving (A must then keep its ε) and B stalled.
    assert improved.any() and (~improved).any(), improved

    eps = r.history["epsilon"]
    g = np.arange(1, GENERATIONS + 1)
    np.testing.assert_allclose(eps[:, 1], np.minimum(eps_init[1] / DELTA**g, eps_max[1]), rtol=1e-6)
    want_a, e = [], eps_init[0]
    for ok in improved:
        e = e if ok else min(e / DELTA, eps_max[0])
        want_a.append(e)
    np.testing.assert_allclose(eps[:, 0], want_a, rtol=1e-6)
    _check_epsilon_used(r, eps_init)


def test_an_expired_relaxation_is_undone_in_a_real_run(improvable):
    """SPEC revision 3 §3, rule 3: under ``relaxation="expire"`` each relaxation of A (made in a
    generation where B's HV stalled) is undone W generations later, so A's ε rises and comes back
    to ε_init (τ is out of reach, so rule 1 never shrinks the base). Under the ratchet the same
    run's ε of A never comes down."""
    eps_init, eps_max, window = np.array([0.05, 0.05]), np.array([1.0, 0.3]), 2
    r = _run(improvable, "expire", tau=100.0, epsilon_init=tuple(eps_init), epsilon_min=0.0,
             epsilon_max=tuple(eps_max), relax_window=window)
    hv_b = np.concatenate([[0.5], r.history["population_hv"][:, 1]])
    stalled = ~(np.diff(hv_b) > 0)  # (G,) B's HV did not increase: B relaxes A
    eps = r.history["epsilon"]
    g = np.arange(1, GENERATIONS + 1)
    # A stalls in every generation: B's ε carries min(g, W) live relaxations.
    np.testing.assert_allclose(eps[:, 1], np.minimum(eps_init[1] / DELTA**np.minimum(g, window), eps_max[1]), rtol=1e-6)
    live = np.array([stalled[max(0, t - window + 1):t + 1].sum() for t in range(GENERATIONS)])
    np.testing.assert_allclose(eps[:, 0], np.minimum(eps_init[0] / DELTA**live, eps_max[0]), rtol=1e-6)
    # The premise and the point: A's ε was raised and, later, was back at ε_init.
    raised = np.flatnonzero(eps[:, 0] > eps_init[0] * (1 + 1e-6))
    assert raised.size and np.any(np.isclose(eps[raised[0]:, 0], eps_init[0], rtol=1e-6)), eps[:, 0]
    _check_epsilon_used(r, eps_init)
    ratchet = _run(improvable, "ratchet", tau=100.0, epsilon_init=tuple(eps_init), epsilon_min=0.0,
                   epsilon_max=tuple(eps_max))
    assert np.all(np.diff(ratchet.history["epsilon"][:, 0]) >= 0)
