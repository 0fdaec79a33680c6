"""The sixth part of a ``Config``: the policy-gradient variation's fields (``variation="pg"``,
docs/method.md §13); other variations ignore them, and they are checked all the same.

Static structure (shapes: buffer, batch, critic widths; the weight rule and the base operator)
and numeric knobs (every other field: leaves of the jitted step, so sweeping one never
recompiles) are each field's declared kind.
"""

from __future__ import annotations

import dataclasses
from typing import Tuple

from mppn_jax import fields as F_
from mppn_jax.fields import declare
from mppn_jax.variation.pg import WEIGHT_RULES


def _stateless():
    from mppn_jax import variation as variation_lib

    return tuple(n for n in variation_lib.names() if variation_lib.get(n).make is None)


@dataclasses.dataclass(frozen=True)
class PGSpec:
    """The policy-gradient variation (variation pg, docs/method.md §13): a share of the offspring by gradient steps on TD3 critics."""

    pg_base: str = declare("de", F_.choice(_stateless), "the operator making the other offspring (one without state)")
    pg_share: float = declare(0.5, F_.number(0, 1), "fraction of the N offspring made by gradient steps", "knob")
    pg_steps: int = declare(10, F_.integer(0), "Adam steps up w · Q per gradient offspring", "knob")
    pg_lr: float = declare(1e-3, F_.number(0, lo_open=True), "their learning rate", "knob")
    pg_weights: str = declare("party", F_.choice(WEIGHT_RULES), "each gradient offspring's weight w: party (one "
                              "party's objectives, in turn), simplex (uniform) or position (the parent's objectives)")
    pg_buffer: int = declare(1_000_000, F_.integer(1), "replay capacity in transitions (4 bytes x (2 obs + action + "
                             "objectives + 1) each, on every device)")
    pg_batch: int = declare(256, F_.integer(1), "transitions per critic update and per gradient step")
    pg_critic_hidden: Tuple[int, ...] = declare((256, 256), F_.integers(1), "the critics' and greedy actor's hidden "
                                                "widths")
    pg_critic_updates: int = declare(100, F_.integer(0), "TD3 updates per generation", "knob")
    pg_critic_lr: float = declare(3e-4, F_.number(0, lo_open=True), "Adam step size of the critics", "knob")
    pg_actor_lr: float = declare(3e-4, F_.number(0, lo_open=True), "Adam step size of the greedy actor", "knob")
    pg_gamma: float = declare(0.99, F_.number(0, 1, hi_open=True), "discount", "knob")
    pg_tau: float = declare(0.005, F_.number(0, 1, lo_open=True), "Polyak factor of the target networks", "knob")
    pg_policy_noise: float = declare(0.2, F_.number(0), "TD3's target smoothing noise σ", "knob")
    pg_noise_clip: float = declare(0.5, F_.number(0), "its clip", "knob")
    pg_policy_delay: int = declare(2, F_.integer(1), "critic updates per actor and target update", "knob")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every field of this part (one-line ``ConfigError``)."""
        F_.validate(self)
