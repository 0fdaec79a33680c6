"""One evaluator and one scorer for every method of the peer table (issue 31).

Every method's final policies (an ``mppn`` / ``nsga2`` cell's front, a peer's policy set) are
evaluated again here with the same key, episodes and T (``evaluation_key``, ``EPISODES``), and
scored with the engine's own functions: normalisation by the env's table, the unique valid
MP-non-dominated set (docs/method.md §6), MPHV / MPSP with weights 1 − ε_init, the adjusted Jain
index, and the consensus, the front members every party accepts (``negotiation.acceptance``, the
reference being the ideal of the evaluated set) at a stated ε: the final ε of the ``mppn`` cell of
the same env and seed.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Dict, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.core import metrics, negotiation, sorting
from mppn_jax.core.sorting import DUPLICATE_TOL

# Reset draws per policy in the re-evaluation (the grid's cells used episodes_per_member = 1).
EPISODES = 5
JAIN_ALPHA = 0.1  # Config's default jain_alpha (App. D.4), as every grid cell ran


def evaluation_key(seed: int):
    """The key every method's final set of seed ``seed`` is re-evaluated with: not one of the keys a
    run evaluated its members with (those are ``split`` descendants of ``PRNGKey(seed)``)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), 31_031)


def score(objectives: np.ndarray, partition: Sequence[Sequence[int]], low: np.ndarray, high: np.ndarray,
          epsilon: Optional[Sequence[float]], weights: Sequence[float], duplicate_tol: float = DUPLICATE_TOL,
          jain_alpha: float = JAIN_ALPHA) -> Dict[str, Any]:
    """Scores of a set of raw objective vectors ``(n, M)`` (NaN rows: invalid, never counted).

    Returns a dict with ``mphv``, ``mpsp``, ``hv`` (per party), ``jain``, ``front_size``,
    ``front_indices``, ``consensus_indices`` (rows of the front accepted by every party at
    ``epsilon``; empty without one), ``consensus_size`` and ``consensus_mphv``.
    """
    fit = np.asarray(objectives, np.float64)
    n = fit.shape[0]
    partition = tuple(tuple(int(i) for i in p) for p in partition)
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    valid = np.all(np.isfinite(fit), axis=1)
    g = jnp.asarray(np.where(valid[:, None], (fit - low) / (high - low), 0.0), jnp.float32)  # (n, M)
    w = jnp.asarray(np.broadcast_to(np.asarray(weights, float), (len(partition),)), jnp.float32)
    eps = jnp.asarray(np.zeros(len(partition)) if epsilon is None else epsilon, jnp.float32)
    front, agreed, fm, cm = _front(g, jnp.asarray(valid), w, eps, partition, float(duplicate_tol))
    front, agreed = np.asarray(front), np.asarray(agreed)
    idx = np.flatnonzero(front)
    cons = np.flatnonzero(agreed[idx]) if epsilon is not None else np.zeros((0,), np.int64)
    cm = cm if len(cons) else None
    return {"mphv": float(fm["mphv"]), "mpsp": float(fm["mpsp"]), "hv": np.asarray(fm["hv"]).tolist(),
            "jain": float(metrics.adjusted_jain(fm["hv"], jain_alpha)), "front_size": int(front.sum()),
            "front_indices": idx.tolist(), "consensus_indices": cons.tolist(), "consensus_size": int(len(cons)),
            "consensus_mphv": float(cm["mphv"]) if cm is not None else 0.0,
            "valid": int(valid.sum()), "evaluated": int(n)}


@partial(jax.jit, static_argnums=(4, 5))
def _front(g, valid, weights, epsilon, partition, duplicate_tol):
    """The unique valid MP-non-dominated mask ``(n,)``, whether every party accepts each row at
    ``epsilon`` ``(n,)`` (reference: the ideal of the valid rows), the front's metrics and the
    consensus' (the front rows every party accepts): one program."""
    nd = sorting.mp_nondominated(g, partition, valid)
    front = nd & ~sorting.duplicates(g, nd, duplicate_tol)
    member = negotiation.membership(partition, g.shape[1])
    accept = negotiation.acceptance(g, valid, negotiation.ideal(g, valid), epsilon, member)
    agreed = jnp.all(accept, axis=1)
    return (front, agreed, metrics.front_metrics(g, front, partition, weights),
            metrics.front_metrics(g, front & agreed, partition, weights))


def evaluate_front(cell: Dict[str, Any], arrays: Dict[str, np.ndarray], key, episodes: int = EPISODES) -> np.ndarray:
    """Objectives ``(P, M)`` of an ``experiments.py`` cell's front policies (its npz ``arrays``),
    re-evaluated by the engine's rollout with ``key`` (``episodes`` reset draws shared by all)."""
    import envs
    from mppn_jax.core import obs_norm as obs_norm_lib
    from mppn_jax.rl.policy import make_policy
    from mppn_jax.rl.rollout import make_rollout

    cfg = cell["config"]
    env = envs.make(cfg["env"], **cfg["env_options"])
    policy = make_policy(env.observation_size, env.action_size, env.num_actions, tuple(cfg["hidden_sizes"]),
                         cfg["activation"], cfg["policy"])
    horizon = int(cfg["horizon"] or env.default_horizon)
    params = jnp.asarray(arrays["params"], jnp.float32)
    if "obs_mean" in arrays:
        rollout = make_rollout(env, policy, horizon, episodes, shard=False, obs_norm=True)
        norm = obs_norm_lib.Normaliser(jnp.asarray(arrays["obs_mean"]), jnp.asarray(arrays["obs_std"]))
        return np.asarray(jax.jit(rollout)(key, params, norm)[0])
    rollout = make_rollout(env, policy, horizon, episodes, shard=False)
    return np.asarray(jax.jit(rollout)(key, params))
