"""ε-acceptance against a reference and the negotiation update (docs/method.md §2–§3).

Paper: Alg. 1 (multi-party ε-dominance sorting), §3.2 ("If one party fails to improve, ε for
the other party is temporarily relaxed"), App. E Def. E.1–E.2 and Lemma 1, App. E.2 (hard
constraints). Everything works on *normalised* objectives ``g`` (docs/method.md §1), maximised.

Party k accepts x when ``g_i(x) >= ref_i - ε_k`` for all of its objectives i (additive form).
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mppn_jax.numerics import divide


@struct.dataclass
class NegotiationState:
    """Negotiation state carried across generations.

    Attributes:
        epsilon: ``(K,)`` current tolerances.
        prev_hv: ``(K,)`` each party's HV over the previously selected population.
    """

    epsilon: jax.Array
    prev_hv: jax.Array


def membership(partition: Sequence[Sequence[int]], num_objectives: int) -> np.ndarray:
    """Static ``(K, M)`` bool matrix: ``[k, i]`` True when objective i belongs to party k."""
    mem = np.zeros((len(partition), num_objectives), dtype=bool)
    for k, party in enumerate(partition):
        mem[k, list(party)] = True
    return mem


def reference_point(
    g: jax.Array, valid: jax.Array, fixed_mask: jax.Array, fixed_values: jax.Array
) -> jax.Array:
    """Per-objective reference in normalised units (docs/method.md §2).

    Objectives whose party uses ``"ideal"`` take the best valid value in ``g``; the others take
    the fixed (already normalised) value.

    Args:
        g: ``(n, M)`` normalised objectives of the candidate set.
        valid: ``(n,)`` bool.
        fixed_mask: ``(M,)`` bool, True where the reference is fixed.
        fixed_values: ``(M,)`` fixed reference in normalised units.

    Returns:
        ``(M,)`` reference point.
    """
    ideal = jnp.max(jnp.where(valid[:, None], g, -jnp.inf), axis=0)  # (M,)
    # With no valid member the ideal is -inf; 0 keeps later arithmetic finite.
    ideal = jnp.where(jnp.isfinite(ideal), ideal, 0.0)
    return jnp.where(fixed_mask, fixed_values, ideal)


def acceptance(
    g: jax.Array, valid: jax.Array, ref: jax.Array, epsilon: jax.Array, member: np.ndarray
) -> jax.Array:
    """``A[x, k]``: party k accepts x, i.e. ``g_i(x) >= ref_i - ε_k`` for all i of party k.

    Args:
        g: ``(n, M)``.
        valid: ``(n,)`` bool; invalid rows are accepted by nobody.
        ref: ``(M,)``.
        epsilon: ``(K,)``.
        member: static ``(K, M)``.

    Returns:
        ``(n, K)`` bool.
    """
    mem = jnp.asarray(member)
    threshold = ref[None, :] - epsilon[:, None]  # (K, M)
    ok = g[:, None, :] >= threshold[None, :, :]  # (n, K, M)
    accepted = jnp.all(ok | ~mem[None, :, :], axis=-1)  # (n, K)
    return accepted & valid[:, None]


def update(
    state: NegotiationState,
    joint_size: jax.Array,
    hv: jax.Array,
    tau: jax.Array,
    delta_epsilon: jax.Array,
    epsilon_min: jax.Array,
    epsilon_max: jax.Array,
) -> NegotiationState:
    """One negotiation update (docs/method.md §3).

    1. ``|F_joint| >= τ``: every party shrinks, ``ε ← max(ε·Δε, ε_min)``.
    2. otherwise each party k whose HV did not increase relaxes every *other* party j:
       ``ε_j ← min(ε_j / Δε, ε_max_j)``.

    A hard-constraint party (``ε_init = ε_min = ε_max = 0``) stays at 0 under both rules.

    Args:
        state: current state.
        joint_size: scalar, ``|F_joint|`` over the candidate set.
        hv: ``(K,)`` party HVs over the newly selected population.
        tau: joint threshold τ.
        delta_epsilon: Δε in (0, 1).
        epsilon_min: ``(K,)`` floor.
        epsilon_max: ``(K,)`` ceiling.

    Returns:
        The updated state (``prev_hv`` becomes ``hv``).
    """
    eps = state.epsilon
    shrunk = jnp.maximum(eps * delta_epsilon, epsilon_min)
    failed = ~(hv > state.prev_hv)  # (K,)
    num_parties = eps.shape[0]
    others = ~jnp.eye(num_parties, dtype=bool)  # [k, j]: j != k
    relax = jnp.any(failed[:, None] & others, axis=0)  # (K,) j relaxed by some failing k != j
    relaxed = jnp.where(relax, jnp.minimum(divide(eps, delta_epsilon), epsilon_max), eps)
    new_eps = jnp.where(joint_size >= tau, shrunk, relaxed)
    return NegotiationState(epsilon=new_eps, prev_hv=hv)
