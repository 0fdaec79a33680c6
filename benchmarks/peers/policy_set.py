"""A peer's final policies as plain arrays, evaluated by this project's evaluator (issue 31).

A MORL library's policy is a PyTorch module; what its final set *does* is a fixed function of the
observation: an optional frozen observation normaliser, an MLP, and an output map onto the action
box. ``benchmarks/peers/morl.py`` (needs the ``[peers]`` extra) reads those numbers out of the
modules into a *peer policy set*: one ``.npz`` with a ``params (P, D)`` row per policy and a JSON
``meta``. This module, which needs no PyTorch, turns that meta back into a flat-parameter
``mppn_jax.rl.policy.Policy`` in JAX, so a peer's policies are evaluated by ``make_rollout``
exactly as the engine evaluates its own population: the same env and options, T, episodes, reset
draws (one key shared by every member) and per-step terms.

Row layout (float32): ``[obs_mean (n), obs_var (n)]`` when ``meta["obs_norm"]`` is set, then for
each layer its kernel ``(in, out)`` row-major and its bias ``(out,)``. The network is

    x = clip((obs − mean) / sqrt(var + eps), −clip, clip)      (gymnasium's NormalizeObservation
                                                                 then a clip, as PGMORL wraps)
    x = act(x @ W_l + b_l) for the hidden layers, y = x @ W_L + b_L
    action = tanh(y) (CAPQL's deterministic action, the engine's own map) or clip(y, −1, 1) (PPO's
    mean under gymnasium's ClipAction)

A weight-conditioned policy (CAPQL: the weight vector w is concatenated to the observation) is
stored at one w with ``W_1[obs rows]`` as the kernel and ``b_1 + w @ W_1[w rows]`` as the bias, the
same affine map.
"""

from __future__ import annotations

import json
from typing import Any, Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.rl.policy import ACTIVATIONS, Policy

FORMAT = "mppn-jax peer policies 1"
OUTPUTS = ("tanh", "clip")


def layout(meta: Dict[str, Any]) -> List[tuple]:
    """``[(name, shape), ...]`` of one row, in order."""
    sizes = [int(s) for s in meta["layers"]]
    parts = []
    if meta.get("obs_norm"):
        parts += [("obs_mean", (sizes[0],)), ("obs_var", (sizes[0],))]
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        parts += [(f"w{i}", (a, b)), (f"b{i}", (b,))]
    return parts


def unpack(meta: Dict[str, Any], row) -> Dict[str, Any]:
    """Named arrays of one row (numpy or JAX): the inverse of ``pack``."""
    out, i = {}, 0
    for name, shape in layout(meta):
        size = int(np.prod(shape))
        out[name] = row[i:i + size].reshape(shape)
        i += size
    return out


def num_params(meta: Dict[str, Any]) -> int:
    return int(sum(np.prod(s) for _, s in layout(meta)))


def check_meta(meta: Dict[str, Any]) -> None:
    """Raise ``ValueError`` naming the field when ``meta`` cannot describe a policy."""
    if meta.get("format") != FORMAT:
        raise ValueError(f"peer policy set: format {meta.get('format')!r}; allowed: {FORMAT!r}")
    if meta.get("activation") not in ACTIVATIONS:
        raise ValueError(f"peer policy set: activation {meta.get('activation')!r}; allowed: {', '.join(ACTIVATIONS)}")
    if meta.get("output") not in OUTPUTS:
        raise ValueError(f"peer policy set: output {meta.get('output')!r}; allowed: {', '.join(OUTPUTS)}")
    layers = meta.get("layers")
    if not isinstance(layers, (list, tuple)) or len(layers) < 2 or any(int(s) < 1 for s in layers):
        raise ValueError(f"peer policy set: layers {layers!r}; allowed: a list of at least two sizes >= 1")
    norm = meta.get("obs_norm")
    if norm is not None and not {"epsilon", "clip"} <= set(norm):
        raise ValueError(f"peer policy set: obs_norm {norm!r}; allowed: null or {{'epsilon': e, 'clip': c}}")


def pack(meta: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> np.ndarray:
    """One row ``(D,)`` from named arrays (``obs_mean``, ``obs_var``, ``w0``, ``b0``, ...)."""
    out = []
    for name, shape in layout(meta):
        a = np.asarray(arrays[name], np.float32)
        if a.shape != shape:
            raise ValueError(f"peer policy set: {name} has shape {a.shape}; allowed: {shape}")
        out.append(a.reshape(-1))
    return np.concatenate(out)


def fold_weight(w_first: np.ndarray, b_first: np.ndarray, weight: Sequence[float], obs_size: int):
    """``(W_obs, b')`` of a first layer that reads ``concat(obs, weight)``: the same affine map of obs.

    ``w_first`` is ``(obs_size + len(weight), out)`` (``x @ W``). The fold is computed in float64
    and rounded once, so it differs from the library's float32 sum by at most an ulp of ``b'``.
    """
    w = np.asarray(w_first, np.float64)
    bias = np.asarray(b_first, np.float64) + np.asarray(weight, np.float64) @ w[obs_size:]
    return w[:obs_size].astype(np.float32), bias.astype(np.float32)


def make_peer_policy(meta: Dict[str, Any]) -> Policy:
    """The flat-parameter ``Policy`` of a peer set's rows (continuous actions in [-1, 1])."""
    check_meta(meta)
    act = ACTIVATIONS[meta["activation"]]
    norm = meta.get("obs_norm")
    n_layers = len(meta["layers"]) - 1

    def prepare(theta):
        return unpack(meta, theta)

    def apply_raw(p, obs):
        x = obs
        if norm is not None:
            x = (obs - p["obs_mean"]) / jnp.sqrt(p["obs_var"] + jnp.float32(norm["epsilon"]))
            x = jnp.clip(x, -norm["clip"], norm["clip"])
        for i in range(n_layers):
            x = x @ p[f"w{i}"] + p[f"b{i}"]
            if i < n_layers - 1:
                x = act(x)
        return x

    def apply_prepared(p, obs):
        y = apply_raw(p, obs)
        return jnp.tanh(y) if meta["output"] == "tanh" else jnp.clip(y, -1.0, 1.0)

    d = num_params(meta)
    return Policy(num_params=d, init=lambda key: jnp.zeros((d,), jnp.float32),
                  apply=lambda theta, obs: apply_prepared(prepare(theta), obs), prepare=prepare,
                  apply_prepared=apply_prepared, apply_raw=apply_raw)


def save(path: str, meta: Dict[str, Any], params: np.ndarray, weights: Optional[np.ndarray] = None) -> None:
    """Write a peer set atomically: ``params (P, D)``; ``weights (P, R)`` the scalarisation weight
    each policy was trained (or conditioned) at, for the record."""
    from mppn_jax.runner.checkpoint import atomic_savez

    check_meta(meta)
    params = np.asarray(params, np.float32)
    if params.ndim != 2 or params.shape[1] != num_params(meta):
        raise ValueError(f"peer policy set: params has shape {params.shape}; allowed: (P, {num_params(meta)})")
    arrays = {"params": params, "meta": np.array(json.dumps(meta))}
    if weights is not None:
        arrays["weights"] = np.asarray(weights, np.float32)
    atomic_savez(path, **arrays)


def load(path: str):
    """``(meta, params (P, D), weights or None)`` of a peer set file."""
    z = np.load(path)
    meta = json.loads(str(z["meta"]))
    check_meta(meta)
    return meta, np.asarray(z["params"], np.float32), (np.asarray(z["weights"]) if "weights" in z else None)


def make_env(meta: Dict[str, Any]):
    import envs

    return envs.make(meta["env"], **meta.get("env_options", {}))


def evaluate(meta: Dict[str, Any], params: np.ndarray, key, episodes: int, env=None) -> np.ndarray:
    """Objectives ``(P, M)`` of every row, by the engine's rollout: ``episodes`` reset draws of
    ``split(key, episodes)``, shared by every row, each T = ``meta["horizon"]`` steps."""
    from mppn_jax.rl.rollout import make_rollout

    env = make_env(meta) if env is None else env
    rollout = make_rollout(env, make_peer_policy(meta), int(meta["horizon"]), int(episodes), shard=False)
    return np.asarray(jax.jit(rollout)(key, jnp.asarray(params, jnp.float32)))
