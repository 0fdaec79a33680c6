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
from mppn_jax import variation as variation_lib
from mppn_jax.errors import ConfigError
from mppn_jax.runner.config_parts import (REFERENCES, RELAXATIONS, NegotiationSpec, PerParty, PolicySpec, PPOSpec,
                                          Reference, RunSpec, VariationSpec, as_tuple, fail)


# Fields whose default depends on the env family (``None`` in ``Config``): an env's
# ``recommended`` dict fills them, then these global values do (they are the paper's settings:
# an MLP on raw observations, DE/rand/1/bin at F = 0.5, CR = 0.9).
PAPER_SETTINGS: Dict[str, Any] = {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9}
FAMILY_DEFAULTS: Dict[str, Any] = {**PAPER_SETTINGS, "sigma": 0.02}
# What a run written before ``Config.relaxation`` existed (SPEC revision 2) relaxed by.
LEGACY_RELAXATION = "ratchet"


_fail = fail  # the one-line error of a bad field (knobs.py raises it too)


PARTS = (("run_spec", RunSpec), ("policy_spec", PolicySpec), ("variation_spec", VariationSpec),
         ("negotiation_spec", NegotiationSpec), ("ppo_spec", PPOSpec))
# Each flat field name -> the part that holds it.
OWNER: Dict[str, str] = {f.name: part for part, cls in PARTS for f in dataclasses.fields(cls)}
# The flat fields in the order results.json and checkpoints have always listed them.
FIELDS: Tuple[str, ...] = (
    "env", "env_options", "algorithm", "population_size", "generations", "horizon",
    "episodes_per_member", "seed", "hidden_sizes", "activation", "init_scale", "policy", "obs_norm",
    "variation", "F", "CR", "sigma", "sbx_eta", "sbx_prob", "pm_eta", "pm_prob", "param_clip",
    "epsilon_init", "delta_epsilon", "epsilon_min", "epsilon_max", "tau", "reference", "fill",
    "relaxation", "relax_window", "metric_weights", "constraint_thresholds", "hard_constraints",
    "jain_alpha", "duplicate_tol", "archive_size", "checkpoint_every", "progress", "count_flops",
    "tensorboard", "moppo_members", "moppo_subset", "moppo_party", "ppo_iterations", "ppo_envs",
    "ppo_horizon", "ppo_epochs", "ppo_minibatches", "ppo_learning_rate", "ppo_clip", "ppo_gamma",
    "ppo_lambda", "ppo_max_grad_norm", "ppo_value_coef", "ppo_entropy_coef", "ppo_init_log_std",
)


@dataclasses.dataclass(frozen=True, init=False)
class Config:
    """Everything that defines an MPPN-MORL run. Defaults follow docs/method.md §3 and §5.

    A ``Config`` is five frozen parts (``config_parts``): ``run_spec``, ``policy_spec``,
    ``variation_spec``, ``negotiation_spec`` and ``ppo_spec``, each validating its own fields.
    It is built and read by the flat field names below, as results.json, checkpoints and the
    CLI name them: ``Config(env="mp_ftn", F=0.3)``, ``config.F``, ``config.replace(F=0.4)``;
    ``Config(variation_spec=VariationSpec(...))`` sets a whole part.

    Attributes:
        env: env name (``envs.registered_names()``) or a test problem (``zdt1``, ``dtlz2``).
        env_options: options passed to ``envs.make`` (e.g. ``{"depth": 5}``).
        algorithm: a registered name (``algorithms.names()``: ``mppn``, the paper's; ``mpnds``,
            its ablation; the baselines of docs/method.md §8) or an ``algorithms.Algorithm``
            value of the user's own (results and checkpoints record its name).
        population_size: N (>= 4: DE/rand/1 needs three donors besides the target).
        generations: number of generations G (>= 1).
        horizon: control steps T per episode; ``None`` = the env's default.
        episodes_per_member: reset draws averaged per member.
        seed: run seed; same config + seed gives identical results.
        hidden_sizes: MLP hidden widths.
        activation: MLP activation.
        init_scale: multiplier on the policy initialiser's draws.
        policy: ``"mlp"`` (``hidden_sizes``, ``activation``) or ``"linear"``; ``None`` = the env
            family's recommendation (README, "Defaults per env family").
        obs_norm: observation normalisation (docs/method.md §5): running mean and variance of the policies'
            inputs, merged once per generation; ``None`` = the env family's recommendation.
        variation: ``"de"`` (DE/rand/1/bin, the paper's), ``"sbx"`` (SBX + polynomial
            mutation, pymoo's NSGA-II operators), ``"gaussian"`` (θ + σ·N(0, I)), another
            registered name (``variation.names()``) or a ``variation.Variation`` value of the
            user's own (results and checkpoints record its name); ``None`` = the env family's
            recommendation.
        F: DE mutation factor, in (0, 2]; ``None`` = recommended (0.5 by default).
        CR: DE crossover rate, in [0, 1]; ``None`` = recommended (0.9 by default).
        sigma: step σ of ``variation="gaussian"``, > 0; ``None`` = recommended (0.02).
        sbx_eta, sbx_prob: SBX distribution index (> 0) and per-mating probability ([0, 1]).
        pm_eta, pm_prob: polynomial mutation's index (> 0) and per-gene probability ([0, 1];
            ``None`` = min(0.5, 1/D), pymoo's default).
        param_clip: optional |θ| bound applied to every offspring (policies only); with
            ``variation="sbx"`` it is the box of pymoo's bounds convention (default 1.0).
        epsilon_init: initial ε, one value or one per party, in [0, 1].
        delta_epsilon: Δε, in (0, 1).
        epsilon_min: floor ε_min, in [0, epsilon_init].
        epsilon_max: ceiling ε_max, in [epsilon_init, inf).
        tau: joint threshold τ; ``None`` = N / 2.
        reference: per party ``"ideal"`` (the best of each objective over C, every generation),
            ``"initial"`` (the initial population's ideal, fixed for the run: Alg. 2 line 8) or a
            raw-units target vector of that party's objectives; a single string applies to all parties.
        fill: how ``mppn`` (and ``mppn_moppo``) order the members inside each ε group
            (docs/method.md §4; SPEC revision 3): ``"rank"`` (NSGA-II's non-domination rank over
            all M normalised objectives, then crowding: Alg. 2 line 20's crowded comparison),
            ``"level_sum"`` (``Σ_k L_k``, then crowding: revision 2's key, which earlier results
            used) or ``"crowding"`` (crowding alone). Other algorithms ignore it.
        relaxation: how a relaxed ε comes back (docs/method.md §3, D19): ``"expire"`` (the
            ratchet, except that a relaxation no shrink has taken back is undone
            ``relax_window`` generations after it was made), ``"ceiling"``
            (a relaxation never raises ε above ε_init) or ``"ratchet"`` (revision 2: a relaxation
            lasts until the joint set is large enough again; earlier results used it).
        relax_window: W of ``relaxation="expire"``, an integer in [1, 64] (default 10).
        metric_weights: MPHV/MPSP weights per party; ``None`` = 1 − epsilon_init.
        constraint_thresholds: raw-units thresholds ``d_i`` for the safety objectives (those of
            parties 2..K, in objective order), used by ``cnsga2`` (``f_i ≥ d_i``) and by
            ``hard_constraints``; ``None`` = the midpoint ``(low + high) / 2`` of each one's
            normalisation range (the per-env tables in ``envs/``).
        hard_constraints: ``mppn`` only: the safety parties are hard constraints (docs/method.md §3,
            App. E.2): their reference is fixed at the thresholds and their ε is 0.
        jain_alpha: α of the adjusted Jain index (App. D.4).
        duplicate_tol: two objective vectors within this of each other (normalised, per
            objective) are duplicates (docs/method.md §4), for selection, the front, the archive and the
            front's metrics alike; default ``sorting.DUPLICATE_TOL``.
        archive_size: capacity of the MP-non-dominated archive.
        checkpoint_every: write a checkpoint every k generations (0 = only at the end).
        progress: show a progress bar.
        tensorboard: also log each generation's metrics as TensorBoard scalars under
            ``out_dir/tensorboard`` (``mppn_jax.runner.runlog``; needs ``out_dir``).
        count_flops: count the generation step's FLOPs (XLA cost analysis) into
            ``Result.flops``; it compiles the step once more on its own (cached per problem and
            structure), and that compile time is reported as ``timing["flops_compile_s"]``.
        moppo_members: S, offspring refined by PPO per generation (1..population_size). This
            field and those below configure the MOPPO hybrid (``algorithm="mppn_moppo"``,
            docs/method.md §10); other algorithms ignore them, and they are checked all the same.
        moppo_subset: ``"consensus"`` (the offspring of the current consensus first, then of
            the best-ranked parents) or ``"best"`` (the best-ranked parents' only).
        moppo_party: ``"least_improved"`` (the party whose HV rose least last generation) or
            ``"round_robin"``.
        ppo_iterations: rollout + update rounds per generation (>= 1).
        ppo_envs: episodes each refined member runs side by side per round (>= 1).
        ppo_horizon: steps per round and episode; ``None`` = min(horizon, 128); at most the
            run's horizon.
        ppo_epochs: passes over a round's data (>= 1).
        ppo_minibatches: minibatches per epoch, a divisor of ``ppo_envs × ppo_horizon``.
        ppo_learning_rate: Adam's step size (> 0).
        ppo_clip: c of the clipped surrogate, in (0, 1).
        ppo_gamma: discount γ, in (0, 1).
        ppo_lambda: GAE λ, in [0, 1].
        ppo_max_grad_norm: global-norm gradient clip (> 0).
        ppo_value_coef, ppo_entropy_coef: loss weights of the critic and the entropy (>= 0).
        ppo_init_log_std: the Gaussian head's initial log σ (a number; continuous actions).

    PPO's env steps, ``moppo_members × ppo_iterations × ppo_envs × ppo_horizon`` per
    generation, count towards ``final["env_steps"]`` (``ppo_env_steps`` beside
    ``de_env_steps``).
    """

    run_spec: RunSpec
    policy_spec: PolicySpec
    variation_spec: VariationSpec
    negotiation_spec: NegotiationSpec
    ppo_spec: PPOSpec

    def __init__(self, run_spec: Optional[RunSpec] = None, policy_spec: Optional[PolicySpec] = None,
                 variation_spec: Optional[VariationSpec] = None, negotiation_spec: Optional[NegotiationSpec] = None,
                 ppo_spec: Optional[PPOSpec] = None, **fields):
        unknown = sorted(set(fields) - set(OWNER))
        if unknown:
            raise ConfigError(f"config: unknown field(s) {unknown}; allowed: {sorted(OWNER)}")
        given = {"run_spec": run_spec, "policy_spec": policy_spec, "variation_spec": variation_spec,
                 "negotiation_spec": negotiation_spec, "ppo_spec": ppo_spec}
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

    # ---- validation that needs no problem --------------------------------------------------
    def validate_fields(self) -> None:
        """The checks that span two parts (each part checked its own fields when it was built)."""
        algorithm = algorithms.get(self.algorithm)
        if self.hard_constraints and algorithm.negotiate is not algorithms.negotiate_epsilon:
            fail("hard_constraints", self.hard_constraints,
                 f"false with algorithm {algorithm.name!r} (true needs one that negotiates ε, e.g. 'mppn')")
        if algorithm.policy_gradient and self.moppo_members > self.population_size:
            fail("moppo_members", self.moppo_members, f"an integer in [1, population_size = {self.population_size}]")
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
        fill = {k: rec.get(k, FAMILY_DEFAULTS[k]) for k in FAMILY_DEFAULTS if getattr(self, k) is None}
        return self.replace(**fill) if fill else self

    @property
    def is_resolved(self) -> bool:
        return all(getattr(self, k) is not None for k in FAMILY_DEFAULTS)



_as_tuple = as_tuple
