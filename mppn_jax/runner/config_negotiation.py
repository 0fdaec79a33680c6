"""The negotiation part of a ``Config`` (docs/method.md §2-§4, §6, §14): ε and its schedule, the
reference, the fill key, the relaxation, constraints, metric weights and the consensus rule;
``knobs`` turns it into the negotiation's numeric knobs and tables for a problem.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Tuple, Union

import jax.numpy as jnp
import numpy as np

from mppn_jax import algorithms
from mppn_jax.core.consensus import RULES as CONSENSUS_RULES
from mppn_jax.core.negotiation import RELAX_RING
from mppn_jax import fields as F_
from mppn_jax.fields import as_tuple, declare, fail, is_num

Reference = Union[str, Tuple[float, ...]]
PerParty = Union[float, Tuple[float, ...]]
# How a relaxed ε comes back (docs/method.md §3, D19; SPEC revision 3 §3, rule 3).
RELAXATIONS = ("expire", "ceiling", "ratchet")
REFERENCES = ("ideal", "initial")


def _reference_ok(v) -> bool:
    if isinstance(v, str):
        return v in REFERENCES
    return isinstance(v, tuple) and bool(v) and all(
        (isinstance(r, str) and r in REFERENCES) or (isinstance(r, tuple) and all(is_num(x) for x in r)) for r in v)


def _reference_value(v):
    if isinstance(v, (list, tuple)):
        return tuple(r if isinstance(r, str) else tuple(float(x) if is_num(x) else x for x in r)
                     if isinstance(r, (list, tuple)) else r for r in v)
    return v


@dataclasses.dataclass(frozen=True)
class NegotiationSpec:
    """ε-negotiation, the reference, the fill key, constraints and metrics (docs/method.md §2–§4, §7, §14)."""

    epsilon_init: PerParty = declare(0.5, F_.per_party(0.0, 1.0), "initial ε, one value or one per party", "knob")
    delta_epsilon: float = declare(0.9, F_.number(0, 1, lo_open=True, hi_open=True), "Δε, the shrink/relax factor",
                                   "knob")
    epsilon_min: PerParty = declare(0.01, F_.per_party(0.0), "floor ε_min, at most epsilon_init", "knob")
    epsilon_max: PerParty = declare(1.0, F_.per_party(0.0), "ceiling ε_max, at least epsilon_init", "knob")
    tau: Optional[float] = declare(None, F_.number(0, none="None (= population_size / 2)"),
                                   "joint-set threshold τ", "knob")
    reference: Union[str, Tuple[Reference, ...]] = declare("ideal", F_.custom(
        "'ideal' | 'initial' or one entry per party ('ideal', 'initial' or a target vector)", _reference_ok,
        "nowhere", lambda: {"choices": REFERENCES}, normalise=_reference_value),
        "per party: ideal (the best over C, each generation), initial (the initial population's ideal, fixed: "
        "Alg. 2 line 8) or a raw target vector (--config); one string applies to all", "knob")
    fill: str = declare("rank", F_.choice(algorithms.FILLS), "mppn's order inside each ε group: rank (NSGA-II's "
                        "rank over all objectives, then crowding), level_sum (revision 2) or crowding (§4)")
    relaxation: str = declare("expire", F_.choice(RELAXATIONS), "how a relaxed ε comes back: expire (undone "
                              "relax_window generations later unless a shrink took it back), ceiling (never above "
                              "ε_init) or ratchet (revision 2; §3)", "knob")
    relax_window: int = declare(10, F_.integer(1, RELAX_RING), "W of relaxation expire", "knob")
    metric_weights: Optional[Tuple[float, ...]] = declare(None, F_.numbers("None or one number >= 0 per party", 0),
                                                          "MPHV/MPSP weights per party; None = 1 − epsilon_init",
                                                          "knob")
    constraint_thresholds: Optional[Tuple[float, ...]] = declare(None, F_.numbers(
        "None or one finite number per safety objective"), "raw-units thresholds d_i of the safety objectives "
        "(cnsga2: f_i >= d_i; hard_constraints); None = each range's midpoint", "knob")
    hard_constraints: bool = declare(False, F_.boolean(), "mppn only: the safety parties are hard constraints at "
                                     "constraint_thresholds (reference fixed there, ε 0; §3, App. E.2)", "knob")
    jain_alpha: float = declare(0.1, F_.number(0, lo_open=True), "α of the adjusted Jain index (App. D.4)", "knob")
    consensus_rule: str = declare("maximin", F_.choice(CONSENSUS_RULES), "how the reported consensus is chosen "
                                  "(§14): maximin (the largest worst party share), nash (the largest product) or "
                                  "paper (the members every party accepts at the final ε)")
    consensus_size: Optional[int] = declare(None, F_.integer(1, none="None (= tau)"),
                                            "the most members nash and maximin may put in the consensus", "knob")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)

    def per_party(self, name: str, num_parties: int) -> np.ndarray:
        """Broadcast a per-party field to ``(K,)``, checking its length."""
        v = getattr(self, name)
        vals = as_tuple(v)
        if len(vals) == 1:
            vals = vals * num_parties
        if len(vals) != num_parties:
            fail(name, v, f"one number or exactly {num_parties} (one per party)")
        return np.asarray(vals, np.float32)

    def knobs(self, problem, population_size: int):
        """The negotiation's numeric knobs on ``problem``, in its normalised units.

        Returns:
            ``(params, tables, epsilon_init)``: the ``knobs.AlgorithmParams`` fields of ε's
            schedule, τ, the relaxation, the metric weights and α; the ``knobs.ProblemTables``
            fields of the thresholds and references; ``(K,)`` the initial ε (0 for the safety
            parties under ``hard_constraints``).

        Raises:
            ConfigError: a per-party field of the wrong length, a reference vector of the wrong
                size, ε bounds out of order, thresholds of the wrong count.
        """
        k = problem.num_parties
        m = problem.num_objectives
        eps_init = self.per_party("epsilon_init", k)
        eps_min = self.per_party("epsilon_min", k)
        eps_max = self.per_party("epsilon_max", k)
        if np.any(eps_min > eps_init):
            fail("epsilon_min", self.epsilon_min, f"values <= epsilon_init {eps_init.tolist()}")
        if np.any(eps_max < eps_init):
            fail("epsilon_max", self.epsilon_max, f"values >= epsilon_init {eps_init.tolist()}")
        refs = self.reference if isinstance(self.reference, tuple) else (self.reference,) * k
        if len(refs) == 1 and k > 1:
            refs = refs * k
        if len(refs) != k:
            fail("reference", self.reference, f"'ideal' or exactly {k} entries (one per party)")
        low = np.asarray(problem.low, np.float32)
        high = np.asarray(problem.high, np.float32)
        fixed = np.zeros((m,), bool)
        initial = np.zeros((m,), bool)
        values = np.zeros((m,), np.float32)
        for party, r in zip(problem.partition, refs):
            if isinstance(r, str):
                initial[list(party)] = r == "initial"
                continue
            if len(r) != len(party):
                fail("reference", self.reference, f"party with objectives {list(party)} needs {len(party)} values")
            idx = list(party)
            fixed[idx] = True
            values[idx] = (np.asarray(r, np.float32) - low[idx]) / (high[idx] - low[idx])
        weights = (
            np.asarray(self.metric_weights, np.float32)
            if self.metric_weights is not None
            else (1.0 - eps_init).astype(np.float32)
        )
        safety = [i for party in problem.partition[1:] for i in party]
        thresholds = np.full((m,), -np.inf, np.float32)
        if self.constraint_thresholds is None:
            thresholds[safety] = 0.5
        else:
            if len(self.constraint_thresholds) != len(safety):
                fail("constraint_thresholds", self.constraint_thresholds,
                     f"None or exactly {len(safety)} numbers (objectives {safety})")
            d = np.asarray(self.constraint_thresholds, np.float32)
            thresholds[safety] = (d - low[safety]) / (high[safety] - low[safety])
        if self.hard_constraints:
            # Weights stay 1 − the configured ε_init (the evaluation does not change with the mode).
            fixed[safety], values[safety], initial[safety] = True, thresholds[safety], False
            for p in range(1, k):
                eps_init[p] = eps_min[p] = eps_max[p] = 0.0
        if weights.shape != (k,):
            fail("metric_weights", self.metric_weights, f"None or exactly {k} numbers")
        tau = population_size / 2 if self.tau is None else self.tau
        size = max(1, int(round(tau))) if self.consensus_size is None else self.consensus_size
        leaf = lambda name, value: F_.leaf(self, name, value)  # noqa: E731 (each knob typed by its declaration)
        params = {
            "delta_epsilon": F_.leaf(self, "delta_epsilon"),
            "epsilon_min": leaf("epsilon_min", eps_min),
            "epsilon_max": leaf("epsilon_max", eps_max),
            "tau": leaf("tau", tau),
            "relax_window": F_.leaf(self, "relax_window", self.relax_window if self.relaxation == "expire" else 0),
            "relax_cap": leaf("relaxation", eps_init if self.relaxation == "ceiling" else eps_max),
            "weights": leaf("metric_weights", weights),
            "jain_alpha": F_.leaf(self, "jain_alpha"),
            "consensus_size": leaf("consensus_size", min(size, population_size)),
        }
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        tables = {"thresholds": f32(thresholds), "ref_fixed": jnp.asarray(fixed), "ref_values": f32(values),
                  "ref_initial": jnp.asarray(initial)}
        return params, tables, eps_init
