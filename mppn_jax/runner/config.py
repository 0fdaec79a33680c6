"""Run configuration: one frozen, JSON-serialisable ``Config`` of five self-validating parts
(``config_parts``), validated before anything compiles.

``Config`` is what users write (Python, CLI, ``--config FILE``), by flat field names;
``knobs.resolve`` checks it against the problem and splits it into static structure and
numeric knobs.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Dict, Optional, Tuple

import numpy as np

from mppn_jax import algorithms
from mppn_jax import fields as fields_lib
from mppn_jax import variation as variation_lib
from mppn_jax.errors import ConfigError
from mppn_jax.runner.config_negotiation import REFERENCES, RELAXATIONS, NegotiationSpec  # noqa: F401 (the CLI's choices)
from mppn_jax.runner.config_parts import PolicySpec, RunSpec, VariationSpec, fail
from mppn_jax.runner.config_pg import PGSpec
from mppn_jax.runner.config_ppo import PPOSpec


# Fields whose default depends on the env family (``None`` in ``Config``): an env's
# ``recommended`` dict fills them, then these global values do (they are the paper's settings:
# an MLP on raw observations, DE/rand/1/bin at F = 0.5, CR = 0.9).
PAPER_SETTINGS: Dict[str, Any] = {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9}
FAMILY_DEFAULTS: Dict[str, Any] = {**PAPER_SETTINGS, "sigma": 0.02}
# What a run written before ``Config.relaxation`` existed (SPEC revision 2) relaxed by.
LEGACY_RELAXATION = "ratchet"
# How a run written before ``Config.consensus_rule`` existed (SPEC revision 4) chose its consensus.
LEGACY_CONSENSUS = "paper"


PARTS = (("run_spec", RunSpec), ("policy_spec", PolicySpec), ("variation_spec", VariationSpec),
         ("negotiation_spec", NegotiationSpec), ("ppo_spec", PPOSpec), ("pg_spec", PGSpec))
# Each flat field name -> the part that holds it, and its declared kind (``mppn_jax.fields``).
OWNER: Dict[str, str] = {f.name: part for part, cls in PARTS for f in dataclasses.fields(cls)}
KIND: Dict[str, str] = {name: d.kind for _, cls in PARTS for name, d, _ in fields_lib.declarations(cls)}
# The order results.json and checkpoints listed the fields in up to issue 43, kept so that files
# keep their key order (frozen: a field added since goes after these, in its part's order, with
# nothing to write here).
_HISTORIC_ORDER: Tuple[str, ...] = (
    "env", "env_options", "algorithm", "population_size", "generations", "horizon",
    "episodes_per_member", "seed", "hidden_sizes", "activation", "init_scale", "policy", "obs_norm",
    "variation", "F", "CR", "sigma", "sbx_eta", "sbx_prob", "pm_eta", "pm_prob", "param_clip",
    "epsilon_init", "delta_epsilon", "epsilon_min", "epsilon_max", "tau", "reference", "fill",
    "relaxation", "relax_window", "metric_weights", "constraint_thresholds", "hard_constraints",
    "jain_alpha", "duplicate_tol", "archive_size", "checkpoint_every", "progress", "count_flops",
    "tensorboard", "moppo_members", "moppo_subset", "moppo_party", "ppo_iterations", "ppo_envs",
    "ppo_horizon", "ppo_epochs", "ppo_minibatches", "ppo_learning_rate", "ppo_clip", "ppo_gamma",
    "ppo_lambda", "ppo_max_grad_norm", "ppo_value_coef", "ppo_entropy_coef", "ppo_init_log_std",
    "pg_base", "pg_share", "pg_steps", "pg_lr", "pg_weights", "pg_buffer", "pg_batch", "pg_critic_hidden",
    "pg_critic_updates", "pg_critic_lr", "pg_actor_lr", "pg_gamma", "pg_tau", "pg_policy_noise", "pg_noise_clip",
    "pg_policy_delay", "consensus_rule", "consensus_size",
)
# The flat fields in the order results.json and checkpoints list them.
FIELDS: Tuple[str, ...] = _HISTORIC_ORDER + tuple(n for n in OWNER if n not in _HISTORIC_ORDER)


@dataclasses.dataclass(frozen=True, init=False)
class Config:
    """Everything that defines an MPPN-MORL run. Defaults follow docs/method.md §3 and §5.

    A ``Config`` is six frozen parts (``config_parts``, ``config_negotiation``, ``config_ppo``,
    ``config_pg``), each validating and
    documenting its own fields: ``run_spec`` (``RunSpec``: env, algorithm, sizes, seed, files),
    ``policy_spec`` (``PolicySpec``: network and observation normalisation), ``variation_spec``
    (``VariationSpec``: the operator and F, CR, σ, SBX/PM), ``negotiation_spec``
    (``NegotiationSpec``: ε, τ, reference, fill, relaxation, constraints, metric weights),
    ``ppo_spec`` (``PPOSpec``: the MOPPO hybrid) and ``pg_spec`` (``PGSpec``: the
    policy-gradient variation). It is built and read by the parts' flat field
    names, as results.json, checkpoints and the CLI name them: ``Config(env="mp_ftn", F=0.3)``,
    ``config.F``, ``config.replace(F=0.4)``; ``Config(variation_spec=VariationSpec(...))``
    sets a whole part.
    """

    run_spec: RunSpec
    policy_spec: PolicySpec
    variation_spec: VariationSpec
    negotiation_spec: NegotiationSpec
    ppo_spec: PPOSpec
    pg_spec: PGSpec

    def __init__(self, run_spec: Optional[RunSpec] = None, policy_spec: Optional[PolicySpec] = None,
                 variation_spec: Optional[VariationSpec] = None, negotiation_spec: Optional[NegotiationSpec] = None,
                 ppo_spec: Optional[PPOSpec] = None, pg_spec: Optional[PGSpec] = None, **fields):
        unknown = sorted(set(fields) - set(OWNER))
        if unknown:
            raise ConfigError(f"config: unknown field(s) {unknown}; allowed: {sorted(OWNER)}")
        given = {"run_spec": run_spec, "policy_spec": policy_spec, "variation_spec": variation_spec,
                 "negotiation_spec": negotiation_spec, "ppo_spec": ppo_spec, "pg_spec": pg_spec}
        for part, cls in PARTS:
            mine = {k: v for k, v in fields.items() if OWNER[k] == part}
            base = given[part]
            if base is not None and not isinstance(base, cls):
                raise ConfigError(f"config.{part}: got {type(base).__name__}; allowed: a {cls.__name__}")
            value = (cls(**mine) if base is None else dataclasses.replace(base, **mine)) if mine or base is None else base
            object.__setattr__(self, part, value)
        self.validate_fields()

    def __getattr__(self, name: str):
        # Only for names that are not attributes: the flat fields live in the parts.
        part = OWNER.get(name)
        if part is None or part not in self.__dict__:
            raise AttributeError(f"'Config' object has no attribute {name!r}")
        return getattr(self.__dict__[part], name)

    def part_of(self, name: str):
        """The part holding the flat field ``name`` (its declaration is that part's)."""
        return getattr(self, OWNER[name])

    # ---- validation that needs no problem --------------------------------------------------
    def validate_fields(self) -> None:
        """The checks that span two parts (each part checked its own fields when it was built)."""
        algorithm = algorithms.get(self.algorithm)
        if self.hard_constraints and algorithm.negotiate is not algorithms.negotiate_epsilon:
            fail("hard_constraints", self.hard_constraints,
                 f"false with algorithm {algorithm.name!r} (true needs one that negotiates ε, e.g. 'mppn')")
        if self.consensus_size is not None and self.consensus_size > self.population_size:
            fail("consensus_size", self.consensus_size, f"None (= tau) or an integer in [1, population_size = "
                 f"{self.population_size}]")
        if algorithm.variation is not None and self.variation is not None and \
                variation_lib.name_of(self.variation) != algorithm.variation:
            fail("variation", variation_lib.name_of(self.variation),
                 f"{algorithm.variation!r} or None with algorithm {algorithm.name!r} (its population is that operator's)")
        if algorithm.policy_gradient and self.moppo_members > self.population_size:
            fail("moppo_members", self.moppo_members, f"an integer in [1, population_size = {self.population_size}]")
        if self.variation is not None and variation_lib.get(self.variation).make is not None and self.count_flops:
            # The same for a learning variation's loops (critic updates, gradient steps).
            fail("count_flops", self.count_flops, f"false with variation {variation_lib.name_of(self.variation)!r} "
                 "(its learning loops are not counted)")
        if algorithm.policy_gradient and self.count_flops:
            # XLA's cost analysis counts a loop body once, and PPO's loops (rounds, epochs,
            # minibatches, segment steps) have no correction: the count would be far too low.
            fail("count_flops", self.count_flops, f"false with algorithm {algorithm.name!r} (its PPO loops are not counted)")

    # ---- validation against the problem ----------------------------------------------------
    def per_party(self, name: str, num_parties: int) -> np.ndarray:
        """Broadcast a per-party field to ``(K,)``, checking its length (``NegotiationSpec``)."""
        return self.negotiation_spec.per_party(name, num_parties)

    def to_dict(self) -> Dict[str, Any]:
        """JSON-ready dict of the flat fields (tuples become lists)."""
        d = {name: getattr(self, name) for name in FIELDS}
        d["algorithm"] = algorithms.name_of(self.algorithm)
        d["variation"] = None if self.variation is None else variation_lib.name_of(self.variation)
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "Config":
        """Build from a dict of flat fields (a JSON file, results.json's ``config``); unknown
        keys are an error."""
        return cls(**d)

    def replace(self, **changes) -> "Config":
        """This config with the given flat fields (or whole parts) changed."""
        parts = {part: getattr(self, part) for part, _ in PARTS}
        parts.update({k: changes.pop(k) for k in list(changes) if k in parts})
        return Config(**parts, **changes)

    def with_defaults(self, recommended: Optional[Dict[str, Any]] = None) -> "Config":
        """This config with every env-family field that is ``None`` filled in: first from
        ``recommended`` (an env's ``recommended`` dict), then from ``FAMILY_DEFAULTS``.

        Raises:
            ConfigError: a recommendation names an unknown field or a bad value.
        """
        rec = dict(recommended or {})
        unknown = sorted(set(rec) - set(FAMILY_DEFAULTS))
        if unknown:
            raise ConfigError(f"recommended settings: unknown field(s) {unknown}; allowed: {sorted(FAMILY_DEFAULTS)}")
        own = algorithms.get(self.algorithm).variation  # an algorithm defined with its variation (ls_ppo)
        if own is not None:
            rec["variation"] = own
        fill = {k: rec.get(k, FAMILY_DEFAULTS[k]) for k in FAMILY_DEFAULTS if getattr(self, k) is None}
        return self.replace(**fill) if fill else self

    @property
    def is_resolved(self) -> bool:
        return all(getattr(self, k) is not None for k in FAMILY_DEFAULTS)

