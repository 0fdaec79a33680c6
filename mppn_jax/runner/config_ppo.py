"""The PPO part of a ``Config``: the MOPPO hybrid's refinement (``algorithm="mppn_moppo"``,
docs/method.md §10) and variation ``ppo``'s learners (the ``ls_ppo`` baseline, §15); other
algorithms and variations ignore it, and it is checked all the same.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from mppn_jax.rl.moppo import PARTY_CHOICES, SUBSETS
from mppn_jax import fields as F_
from mppn_jax.fields import declare

# ``ppo.PPOParams``'s leaves -> the fields they are read from.
LEAVES = {"learning_rate": "ppo_learning_rate", "clip": "ppo_clip", "gamma": "ppo_gamma", "lam": "ppo_lambda",
          "max_grad_norm": "ppo_max_grad_norm", "value_coef": "ppo_value_coef", "entropy_coef": "ppo_entropy_coef",
          "init_log_std": "ppo_init_log_std"}


@dataclasses.dataclass(frozen=True)
class PPOSpec:
    """PPO: the MOPPO hybrid's (algorithm mppn_moppo, docs/method.md §10) and variation ppo's (ls_ppo, §15)."""

    moppo_members: int = declare(8, F_.integer(1), "mppn_moppo: S, offspring refined by PPO per generation "
                                 "(at most population_size)")
    moppo_subset: str = declare("consensus", F_.choice(SUBSETS), "mppn_moppo: consensus (the consensus's offspring "
                                "first, then the best-ranked parents') or best (the best-ranked parents' only)")
    moppo_party: str = declare("least_improved", F_.choice(PARTY_CHOICES), "mppn_moppo: least_improved (the party "
                               "whose HV rose least last generation) or round_robin")
    ppo_iterations: int = declare(2, F_.integer(1), "rollout + update rounds per generation")
    ppo_envs: int = declare(4, F_.integer(1), "episodes each learner runs side by side per round")
    ppo_horizon: Optional[int] = declare(None, F_.integer(1, none="None (= min(horizon, 128))"),
                                         "steps per round and episode, at most the run's horizon")
    ppo_epochs: int = declare(4, F_.integer(1), "passes over a round's data")
    ppo_minibatches: int = declare(4, F_.integer(1), "minibatches per epoch, a divisor of ppo_envs x ppo_horizon")
    ppo_learning_rate: float = declare(3e-4, F_.number(0, lo_open=True), "Adam's step size", "knob")
    ppo_clip: float = declare(0.2, F_.number(0, 1, lo_open=True, hi_open=True), "c of the clipped surrogate", "knob")
    ppo_gamma: float = declare(0.99, F_.number(0, 1, lo_open=True, hi_open=True), "discount γ", "knob")
    ppo_lambda: float = declare(0.95, F_.number(0, 1), "GAE λ", "knob")
    ppo_max_grad_norm: float = declare(0.5, F_.number(0, lo_open=True), "global-norm gradient clip", "knob")
    ppo_value_coef: float = declare(0.5, F_.number(0), "loss weight of the critic", "knob")
    ppo_entropy_coef: float = declare(0.0, F_.number(0), "loss weight of the entropy", "knob")
    ppo_init_log_std: float = declare(-1.0, F_.number(), "the Gaussian head's initial log σ", "knob")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)

    def params(self):
        """PPO's numeric knobs (``ppo.PPOParams``, pytree leaves: changing one never recompiles)."""
        from mppn_jax.rl.ppo import PPOParams

        return PPOParams(**{leaf: F_.leaf(self, name) for leaf, name in LEAVES.items()})
