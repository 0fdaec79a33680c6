"""Environmental selection (docs/method.md §4; paper Alg. 2 line 20).

An algorithm's ranking gives every candidate a primary key (lower = better);
``environmental_selection`` sorts the candidate set lexicographically by
``(invalid, duplicate, primary, −crowding, index)`` and the first N survive. Crowding is
NSGA-II's distance over all M normalised objectives, computed within each stratum of equal
primary key among the unique valid members.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mppn_jax.core.sorting import crowding_distance


class Selection(NamedTuple):
    """Outcome of environmental selection.

    Attributes:
        order: ``(n,)`` candidate indices, best first; survivors are ``order[:N]``.
        primary: ``(n,)`` the ranking's key.
        duplicate: ``(n,)`` bool.
        crowding: ``(n,)`` crowding distance.
    """

    order: jax.Array
    primary: jax.Array
    duplicate: jax.Array
    crowding: jax.Array


def environmental_selection(g: jax.Array, valid: jax.Array, primary: jax.Array, duplicate: jax.Array) -> Selection:
    """Sort C by ``(invalid, duplicate, primary, −crowding, index)``.

    Args:
        g: ``(n, M)`` normalised objectives of the candidates.
        valid: ``(n,)`` bool, finite objectives.
        primary: ``(n,)`` integer key from the algorithm's ``rank``.
        duplicate: ``(n,)`` bool from ``sorting.duplicates``.

    Returns:
        A ``Selection``.
    """
    n = valid.shape[0]
    unique = valid & ~duplicate
    crowd = crowding_distance(g, primary, unique)
    idx = jnp.arange(n)
    order = jnp.lexsort((idx, -crowd, primary, duplicate.astype(jnp.int32), (~valid).astype(jnp.int32)))
    return Selection(order=order, primary=primary, duplicate=duplicate, crowding=crowd)
