"""Bounded archive of every MP-non-dominated solution evaluated so far (docs/method.md §6).

Fixed shape ``(A, D)`` parameters and ``(A, M)`` raw objectives with a ``valid`` mask. Each
generation the archive is merged with the candidate set; rows that are MP-non-dominated in the
union, valid and not duplicates survive; past ``A`` of them the most crowded go first (crowding
over all normalised objectives), so the archive keeps a spread of policies the user can pick.
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from mppn_jax.core import sorting
from mppn_jax.core.numerics import divide
from mppn_jax.core.obs_norm import Normaliser
from mppn_jax.core.sorting import crowding_distance


@struct.dataclass
class Archive:
    """Archive pytree.

    Attributes:
        params: ``(A, D)``.
        fitness: ``(A, M)`` raw objectives.
        valid: ``(A,)`` bool, which rows hold an archived solution.
        norm: each row's observation normaliser ``(A, obs_size)`` (docs/method.md §5), or ``None``.
    """

    params: jax.Array
    fitness: jax.Array
    valid: jax.Array
    norm: Optional[Normaliser] = None


def empty(size: int, num_params: int, num_objectives: int, observation_size: Optional[int] = None) -> Archive:
    """An empty archive of capacity ``size`` (with normalisers when ``observation_size`` is given)."""
    norm = None
    if observation_size is not None:
        norm = Normaliser(jnp.zeros((size, observation_size), jnp.float32), jnp.ones((size, observation_size), jnp.float32))
    return Archive(
        params=jnp.zeros((size, num_params), jnp.float32),
        fitness=jnp.zeros((size, num_objectives), jnp.float32),
        valid=jnp.zeros((size,), bool),
        norm=norm,
    )


def update(
    archive: Archive,
    params: jax.Array,
    fitness: jax.Array,
    valid: jax.Array,
    low: jax.Array,
    high: jax.Array,
    partition: Sequence[Sequence[int]],
    duplicate_tol: float,
    norm: Optional[Normaliser] = None,
) -> Archive:
    """Merge candidates into the archive.

    Args:
        archive: current archive.
        params: ``(n, D)`` candidates.
        fitness: ``(n, M)`` raw objectives.
        valid: ``(n,)`` bool, finite objectives.
        low, high: ``(M,)`` normalisation table.
        partition: objective indices per party (static).
        duplicate_tol: tolerance in normalised units for "same objective vector".
        norm: the candidates' normalisers (required when the archive keeps them).

    Returns:
        The new archive (same shapes).
    """
    size = archive.valid.shape[0]
    p = jnp.concatenate([archive.params, params])
    f = jnp.concatenate([archive.fitness, fitness])
    ok = jnp.concatenate([archive.valid, valid])
    g = jnp.where(ok[:, None], divide(f - low, high - low), 0.0)
    keep = sorting.mp_nondominated(g, partition, ok)
    keep = keep & ~sorting.duplicates(g, keep, duplicate_tol)
    crowd = crowding_distance(g, jnp.zeros(keep.shape, jnp.int32), keep)
    idx = jnp.arange(keep.shape[0])
    order = jnp.lexsort((idx, -crowd, (~keep).astype(jnp.int32)))[:size]
    merged = None
    if archive.norm is not None:
        merged = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b])[order], archive.norm, norm)
    return Archive(params=p[order], fitness=f[order], valid=keep[order], norm=merged)
