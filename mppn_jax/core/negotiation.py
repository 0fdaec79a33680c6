"""ε-acceptance against a reference and the negotiation update (docs/method.md §2–§3).

Paper: Alg. 1 (multi-party ε-dominance sorting), §3.2 ("If one party fails to improve, ε for
the other party is temporarily relaxed"), App. E Def. E.1–E.2 and Lemma 1, App. E.2 (hard
constraints). Everything works on *normalised* objectives ``g`` (docs/method.md §1), maximised.

Party k accepts x when ``g_i(x) >= ref_i - ε_k`` for all of its objectives i (additive form).

The relaxation of rule 2 is temporary (SPEC revision 3, §3): two numeric knobs choose how it
comes back (``Config.relaxation``, docs/method.md §3 and D19). With ``relax_window`` W > 0 a
relaxation that no shrink has taken back lapses W generations after it was made (a ring of the
last ``RELAX_RING`` generations' relaxations is carried in the state); ``relax_cap`` bounds a
relaxed ε (ε_max, or ε_init for a ceiling). W = 0 with the cap at ε_max is revision 2's rule,
bit for bit.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mppn_jax.core.numerics import divide


# The longest ``relax_window``: how many generations of relaxations the state remembers.
RELAX_RING = 64


@struct.dataclass
class NegotiationState:
    """Negotiation state carried across generations (build it with :func:`initial_state`; an
    algorithm's ``negotiate`` changes it with ``state.replace(...)``).

    Attributes:
        epsilon: ``(K,)`` current tolerances (what the acceptance test uses).
        prev_hv: ``(K,)`` each party's HV over the previously selected population.
        base: ``(K,)`` the tolerances without the relaxations still in force: ε_init, shrunk by
            every rule-1 step (read only when relaxations expire).
        relaxed: ``(RELAX_RING, K)`` bool ring: which parties were relaxed in each of the last
            ``RELAX_RING`` generations (slot ``clock % RELAX_RING`` is the newest).
        clock: scalar int32, the number of updates so far (the ring's write position).
        initial_ref: ``(M,)`` the initial population's ideal, normalised (``reference="initial"``).
    """

    epsilon: jax.Array
    prev_hv: jax.Array
    base: jax.Array
    relaxed: jax.Array
    clock: jax.Array
    initial_ref: jax.Array


def initial_state(epsilon_init, prev_hv: jax.Array, initial_ref: jax.Array) -> NegotiationState:
    """The state before the first generation.

    Args:
        epsilon_init: ``(K,)`` ε_init.
        prev_hv: ``(K,)`` the party HVs of the initial population.
        initial_ref: ``(M,)`` the initial population's ideal (normalised).
    """
    eps = jnp.asarray(epsilon_init, jnp.float32)
    return NegotiationState(epsilon=eps, prev_hv=jnp.asarray(prev_hv, jnp.float32), base=eps,
                            relaxed=jnp.zeros((RELAX_RING,) + eps.shape, bool), clock=jnp.int32(0),
                            initial_ref=jnp.asarray(initial_ref, jnp.float32))


def ideal(g: jax.Array, valid: jax.Array) -> jax.Array:
    """``(M,)`` the best valid value of each objective in ``g`` (0 where no member is valid)."""
    best = jnp.max(jnp.where(valid[:, None], g, -jnp.inf), axis=0)  # (M,)
    # With no valid member the ideal is -inf; 0 keeps later arithmetic finite.
    return jnp.where(jnp.isfinite(best), best, 0.0)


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
    the fixed (already normalised) value. ``reference="initial"`` is a fixed value too: the
    engine passes the initial population's ideal as ``fixed_values`` there.

    Args:
        g: ``(n, M)`` normalised objectives of the candidate set.
        valid: ``(n,)`` bool.
        fixed_mask: ``(M,)`` bool, True where the reference is fixed.
        fixed_values: ``(M,)`` fixed reference in normalised units.

    Returns:
        ``(M,)`` reference point.
    """
    return jnp.where(fixed_mask, fixed_values, ideal(g, valid))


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
    relax_window: jax.Array = 0,
    relax_cap: jax.Array | None = None,
) -> NegotiationState:
    """One negotiation update (docs/method.md §3).

    1. ``|F_joint| >= τ``: every party shrinks, ``ε ← max(ε·Δε, ε_min)``.
    2. otherwise each party k whose HV did not increase relaxes every *other* party j:
       ``ε_j ← min(ε_j / Δε, cap_j)``.
    3. with ``relax_window`` W > 0 a relaxation is temporary: ``ε = min(base / Δε^r, cap)``,
       where ``r`` counts the party's relaxations in force. A rule-1 step takes back the newest
       one in force (or, with none, shrinks ``base``, which starts at ε_init); one that no
       rule-1 step took back lapses W generations after it was made, so ε is back at ``base``
       at most W generations after the stall ends. Without lapses this is the ratchet.

    A hard-constraint party (``ε_init = ε_min = ε_max = 0``) stays at 0 under every rule.

    Args:
        state: current state.
        joint_size: scalar, ``|F_joint|`` over the candidate set.
        hv: ``(K,)`` party HVs over the newly selected population.
        tau: joint threshold τ.
        delta_epsilon: Δε in (0, 1).
        epsilon_min: ``(K,)`` floor.
        epsilon_max: ``(K,)`` ceiling of ε.
        relax_window: scalar int, W in [0, ``RELAX_RING``]; 0 = a relaxation lasts until rule 1
            shrinks it (revision 2).
        relax_cap: ``(K,)`` the most a relaxation may raise ε to (≤ ε_max); ``None`` = ε_max.

    Returns:
        The updated state (``prev_hv`` becomes ``hv``).
    """
    eps = state.epsilon
    cap = epsilon_max if relax_cap is None else relax_cap
    large = joint_size >= tau
    shrunk = jnp.maximum(eps * delta_epsilon, epsilon_min)
    failed = ~(hv > state.prev_hv)  # (K,)
    num_parties = eps.shape[0]
    others = ~jnp.eye(num_parties, dtype=bool)  # [k, j]: j != k
    relax = jnp.any(failed[:, None] & others, axis=0)  # (K,) j relaxed by some failing k != j
    relaxed = jnp.where(relax, jnp.minimum(divide(eps, delta_epsilon), cap), eps)
    lasting = jnp.where(large, shrunk, relaxed)  # rules 1-2 alone (W = 0)

    # Rule 3 (W > 0): the relaxations in force are the ring's entries younger than W. Rule 1 takes
    # back the newest one in force before it shrinks the base, as the ratchet's ε·Δε undoes its
    # last ε/Δε; a relaxation rule 1 never took back lapses W generations after it was made.
    slot = state.clock % RELAX_RING
    age = (state.clock - jnp.arange(RELAX_RING)) % RELAX_RING  # (RELAX_RING,) 0 = this generation
    young = (age < relax_window)[:, None]  # (RELAX_RING, 1)
    ring = state.relaxed.at[slot].set(False)  # the slot written RELAX_RING generations ago is reused
    in_force = ring & young  # (RELAX_RING, K)
    held = jnp.any(in_force, axis=0)  # (K,)
    newest = jnp.argmin(jnp.where(in_force, age[:, None], RELAX_RING + 1), axis=0)  # (K,)
    take_back = (jnp.arange(RELAX_RING)[:, None] == newest[None, :]) & held[None, :]
    # A relaxation at the cap changes nothing, so it is not recorded (nothing to take back later).
    ring = jnp.where(large, ring & ~take_back, ring.at[slot].set(relax & (eps < cap)))
    base = jnp.where(large & ~held, jnp.maximum(state.base * delta_epsilon, epsilon_min), state.base)  # (K,)
    live = jnp.sum(ring & young, axis=0)  # (K,) relaxations in force
    expiring = jnp.minimum(divide(base, delta_epsilon ** live.astype(eps.dtype)), cap)

    new_eps = jnp.where(jnp.asarray(relax_window) > 0, expiring, lasting)
    return state.replace(epsilon=new_eps, prev_hv=hv, base=base, relaxed=ring, clock=state.clock + 1)
