"""The parts of a ``Config``: frozen groups of fields, each field declared once (``fields.declare``:
default, allowed values, one-line doc, kind), from which come its check, CLI flag, JSON form,
docs row and knob leaf.

``RunSpec`` (what runs, how long, its files), ``PolicySpec`` (the network and its observation
normaliser) and ``VariationSpec`` (the operator and its knobs) are here; ``NegotiationSpec`` (ε,
the reference, the fill key, constraints, metric weights, the consensus rule) is
``config_negotiation.py``, ``PPOSpec`` (the MOPPO hybrid's and variation ``ppo``'s PPO)
``config_ppo.py``, ``PGSpec`` ``config_pg.py``. A ``Config`` holds one of each; its flat field
names (``config.F``, ``Config(F=0.5)``, the JSON of results.json and checkpoints, the CLI flags)
are those of the parts' fields.

Each part checks its own fields when it is built, before anything compiles (a one-line
``ConfigError`` naming the flat field); ``Config`` adds the checks that span two parts. The
field table with every default and allowed range is docs/usage.md's.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Optional, Tuple, Union

from mppn_jax import algorithms
from mppn_jax import variation as variation_lib
from mppn_jax.algorithms import Algorithm
from mppn_jax.core.sorting import DUPLICATE_TOL
from mppn_jax.rl.policy import ACTIVATIONS, POLICIES
from mppn_jax import fields as F_
from mppn_jax.fields import as_tuple, declare, fail, is_int, is_num  # noqa: F401 (the parts' checks)
from mppn_jax.variation import Variation

RECOMMENDED = "None (the env's recommendation)"


def _env_names() -> str:
    import envs
    from mppn_jax.core.problems import TEST_PROBLEMS

    return "env or test problem: " + ", ".join(sorted(envs.registered_names()) + sorted(TEST_PROBLEMS))


def _registered(get):
    def ok(v):
        get(v)  # ConfigError naming the registered ones
        return True
    return ok


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What is run, how long, and the files around it."""

    env: str = declare("mp_cargorobot", F_.custom(
        "a registered env or test-problem name", lambda v: isinstance(v, str) and bool(v), "",
        lambda: {"metavar": "NAME"}, hint=_env_names), "env name (envs.registered_names()) or a test problem "
        "(zdt1, dtlz2, ...)", "problem")
    env_options: Dict[str, Any] = declare(allowed=F_.custom(
        "a dict of the env's options", lambda v: isinstance(v, dict), [1],
        normalise=lambda v: dict(v or {}) if v is None or isinstance(v, dict) else v),
        doc="options passed to envs.make (e.g. depth=5, backend=mujoco); KEY=VALUE, repeatable", kind="problem",
        factory=dict, flag="--env-option")
    algorithm: Union[str, Algorithm] = declare("mppn", F_.custom(
        "a registered name (algorithms.names()) or an algorithms.Algorithm value", _registered(algorithms.get),
        "no_such_algorithm", lambda: {"choices": algorithms.names()}),
        "the ranking: mppn (the paper's), mpnds (its ablation), a baseline (docs/method.md §8) or your own", "static")
    population_size: int = declare(32, F_.integer(4), "N (>= 4: DE/rand/1 needs three donors besides the target)")
    generations: int = declare(50, F_.integer(1), "number of generations G", "run")
    horizon: Optional[int] = declare(None, F_.integer(1, none="None"), "control steps T per episode; None = "
                                     "the env's default (the knob for a quick run: cost is N · G · T)", "problem")
    episodes_per_member: int = declare(1, F_.integer(1), "reset draws averaged per member", "problem")
    seed: int = declare(0, F_.integer(0, 2**32, hi_open=True, hi_text="2**32"),
                        "run seed: same config + seed gives identical results", "run")
    archive_size: int = declare(256, F_.integer(1), "capacity of the MP-non-dominated archive")
    duplicate_tol: float = declare(DUPLICATE_TOL, F_.number(0), "objective vectors this close (normalised, per "
                                   "objective) are duplicates, for selection, front, archive and metrics (§4)")
    checkpoint_every: int = declare(10, F_.integer(0, note=" (0 = only at the end)"),
                                    "write a checkpoint every k generations", "run")
    progress: bool = declare(True, F_.boolean(), "show a progress bar", "run")
    tensorboard: bool = declare(False, F_.boolean(), "also log each generation's metrics as TensorBoard "
                                "scalars under out_dir/tensorboard (needs out_dir)", "run")
    count_flops: bool = declare(False, F_.boolean(), "count the step's FLOPs (XLA cost analysis) into "
                                "Result.flops; compiles the step once more", "run")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """The policy network and its observation normalisation (docs/method.md §5)."""

    hidden_sizes: Tuple[int, ...] = declare((64, 64), F_.integers(1), "MLP hidden widths", "problem")
    activation: str = declare("tanh", F_.choice(lambda: tuple(sorted(ACTIVATIONS))), "MLP activation", "problem")
    init_scale: float = declare(1.0, F_.number(0, lo_open=True), "multiplier on the policy initialiser's draws",
                                "problem")
    policy: Optional[str] = declare(None, F_.choice(POLICIES, none=RECOMMENDED),
                                    "mlp (hidden_sizes, activation) or linear", "problem")
    obs_norm: Optional[bool] = declare(None, F_.boolean(none=RECOMMENDED), "observation normalisation: running "
                                       "mean and variance of the policies' inputs, merged once per generation")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)


@dataclasses.dataclass(frozen=True)
class VariationSpec:
    """The variation operator and its knobs (docs/method.md §5)."""

    variation: Union[None, str, Variation] = declare(None, F_.custom(
        f"{RECOMMENDED} | a registered name (variation.names()) or a variation.Variation value",
        lambda v: v is None or _registered(variation_lib.get)(v), "no_such_variation",
        lambda: {"choices": variation_lib.names()}),
        "de (DE/rand/1/bin, the paper's), sbx (SBX + polynomial mutation), gaussian, pg (§13), ppo (§15) or your own")
    F: Optional[float] = declare(None, F_.number(0, 2, lo_open=True, none="None"),
                                 "DE mutation factor; None = recommended (0.5)", "knob")
    CR: Optional[float] = declare(None, F_.number(0, 1, none="None"), "DE crossover rate; None = recommended (0.9)",
                                  "knob")
    sigma: Optional[float] = declare(None, F_.number(0, lo_open=True, none="None"),
                                     "step σ of variation gaussian; None = recommended (0.02)", "knob")
    sbx_eta: float = declare(15.0, F_.number(0, lo_open=True), "SBX distribution index", "knob")
    sbx_prob: float = declare(0.9, F_.number(0, 1), "SBX per-mating probability", "knob")
    pm_eta: float = declare(20.0, F_.number(0, lo_open=True), "polynomial mutation's index", "knob")
    pm_prob: Optional[float] = declare(None, F_.number(0, 1, none="None (= min(0.5, 1/D))"),
                                       "polynomial mutation's per-gene probability (pymoo's default)", "knob")
    param_clip: Optional[float] = declare(None, F_.number(0, lo_open=True, none="None"),
                                          "|θ| bound on every offspring (policies); with sbx the box of pymoo's "
                                          "bounds (default 1.0)", "knob")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)

    def operator(self) -> Variation:
        """The ``Variation`` value this part names (``variation`` must be resolved)."""
        return variation_lib.get(self.variation)
