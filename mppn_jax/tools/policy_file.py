"""Self-contained policy files and their replay (docs/policies.md).

A policy file (``.npz``) holds a picked member's flat θ, its observation normaliser (μ, σ) when
the run used obs_norm, and a JSON ``meta`` document: the architecture (policy kind,
hidden_sizes, activation, init_scale, the env's observation/action sizes), the env name and
options, horizon, episodes_per_member, the run's seed, objective names, the stored objectives,
the source run folder and the member's index. ``load_policy(path).act(obs)`` applies the
normaliser and then the policy network with the engine's own functions
(``obs_norm.apply``, ``Policy.apply_prepared``), as the rollout does.

Reproducing the stored objectives: every member of the population was evaluated once, in the
generation it was born, with that generation's evaluation key (``evaluation_key``); the run does
not record a member's birth generation, so ``find_generation`` tries the keys of generations
0, …, G in turn (at most G + 1 evaluations of one member) and returns the first that gives the
stored objectives bit for bit.
"""

from __future__ import annotations

import csv
import io
import json
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.runner import checkpoint as ckpt
from mppn_jax.core import obs_norm as obs_norm_lib
from mppn_jax.errors import ConfigError
from mppn_jax.rl.policy import make_policy
from mppn_jax.rl.rollout import make_rollout

FORMAT = "mppn-jax policy 1"


def save_policy(path: str, member, run) -> Dict[str, Any]:
    """Write ``member`` (a ``pick.Member``) of ``run`` (a ``pick.RunData``) to ``path`` atomically.

    Raises:
        ConfigError: the run optimised a test problem (a function, not a policy).
    """
    import envs
    from mppn_jax.runner.build import make_env
    from mppn_jax.runner.config import Config

    cfg = run.config
    if cfg["env"] not in envs.registered_names():
        raise ConfigError(f"policy file: the run's env {cfg['env']!r} is a test problem, not a policy; "
                          f"allowed: a run on one of {', '.join(envs.registered_names())}")
    env = make_env(Config.from_dict(cfg))
    meta = {
        "format": FORMAT,
        "policy": cfg["policy"], "hidden_sizes": list(cfg["hidden_sizes"]), "activation": cfg["activation"],
        "init_scale": cfg["init_scale"], "observation_size": int(env.observation_size),
        "action_size": int(env.action_size), "num_actions": env.num_actions,
        "obs_norm": member.obs_mean is not None,
        "env": cfg["env"], "env_options": cfg["env_options"], "horizon": int(run.problem["horizon"]),
        "episodes_per_member": int(cfg["episodes_per_member"]), "seed": int(cfg["seed"]),
        "generations": int(cfg["generations"]),
        "objective_names": run.names, "objectives": member.objectives,
        "run": run.path, "source": member.source, "index": member.index, "front_index": member.front_index,
        "consensus": member.consensus,
    }
    arrays = {"params": np.asarray(member.params, np.float32), "meta": np.array(json.dumps(meta))}
    if member.obs_mean is not None:
        arrays["obs_mean"], arrays["obs_std"] = np.asarray(member.obs_mean), np.asarray(member.obs_std)
    ckpt.atomic_savez(path, **arrays)
    return meta


class LoadedPolicy:
    """A policy file: ``act(obs) -> action`` (jittable), ``meta``, ``params``, ``norm``, ``policy``."""

    def __init__(self, params, norm, meta):
        self.meta = meta
        self.params = jnp.asarray(params, jnp.float32)
        self.norm = norm
        self.policy = make_policy(meta["observation_size"], meta["action_size"], meta["num_actions"],
                                  tuple(meta["hidden_sizes"]), meta["activation"], meta["policy"])

    def act(self, obs):
        """The action for one observation: the normaliser, then the network (as in the rollout)."""
        if self.norm is not None:
            obs = obs_norm_lib.apply(self.norm, obs)
        return self.policy.apply_prepared(self.policy.prepare(self.params), obs)

    def env(self):
        """The env the policy was evolved on: ``envs.make(name, **options)``."""
        import envs

        return envs.make(self.meta["env"], **self.meta["env_options"])

    def evaluate(self, env, key, episodes: Optional[int] = None):
        """Objectives ``(M,)`` of one evaluation with ``key``, by the engine's rollout
        (``episodes`` reset draws averaged; default: the run's ``episodes_per_member``)."""
        e = self.meta["episodes_per_member"] if episodes is None else episodes
        rollout = make_rollout(env, self.policy, self.meta["horizon"], e, shard=False, obs_norm=self.norm is not None)
        params = self.params[None]
        if self.norm is None:
            return rollout(key, params)[0]
        norm = obs_norm_lib.Normaliser(self.norm.mean[None], self.norm.std[None])
        return rollout(key, params, norm)[0][0]


def load_policy(path: str) -> LoadedPolicy:
    """Read a policy file written by ``save_policy`` (``pick --out``)."""
    try:
        z = np.load(path)
        meta = json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError) as e:
        raise ConfigError(f"--policy {path}: not a readable policy file ({e}); allowed: a policy_*.npz "
                          "written by `python -m mppn_jax pick`") from None
    if meta.get("format") != FORMAT:
        raise ConfigError(f"--policy {path}: format {meta.get('format')!r}; allowed: {FORMAT!r}")
    norm = None
    if "obs_mean" in z:
        norm = obs_norm_lib.Normaliser(jnp.asarray(z["obs_mean"]), jnp.asarray(z["obs_std"]))
    return LoadedPolicy(z["params"], norm, meta)


def evaluation_key(seed: int, generation: int, obs_norm: bool):
    """The key the engine evaluated generation ``generation``'s new members with (0: the
    initial population). Mirrors ``evolve`` (``key_init, loop_key = split(PRNGKey(seed))``),
    ``engine.init`` (``key_pop, key_eval``; with obs_norm ``key_stats, key_eval`` again) and
    ``compile.make_chunk`` + ``engine.step`` (``loop_key, key = split(loop_key)``;
    ``key_var, key_eval = split(key)``)."""
    key_init, loop_key = jax.random.split(jax.random.PRNGKey(seed))
    if generation == 0:
        key = jax.random.split(key_init)[1]
        return jax.random.split(key)[1] if obs_norm else key
    for _ in range(generation):
        loop_key, key = jax.random.split(loop_key)
    return jax.random.split(key)[1]


def find_generation(pol: LoadedPolicy, env=None) -> Optional[int]:
    """The generation whose evaluation key reproduces the stored objectives exactly, or ``None``."""
    env = pol.env() if env is None else env
    stored = np.array([pol.meta["objectives"][n] for n in pol.meta["objective_names"]], np.float32)
    fn = jax.jit(lambda k: pol.evaluate(env, k))
    for g in range(pol.meta["generations"] + 1):
        if np.array_equal(np.asarray(fn(evaluation_key(pol.meta["seed"], g, pol.meta["obs_norm"]))), stored):
            return g
    return None


def _episode_keys(seed: int, start: int, episodes: int):
    """Keys of episodes ``start, …, start + max(episodes, 2) − 1`` of seed ``seed``.

    Episode k's key is ``split(PRNGKey(seed), n)[k]``, the same for every n > k (JAX's default
    threefry is partitionable). At least two: XLA computes the policy of a batch of one episode
    with matrix-vector products, whose sums round differently from the matrix-matrix products of
    two or more, and a chaotic rollout turns that last-bit difference into another trajectory
    within tens of steps (MP-HalfCheetah: 1e-7 at step 10, 1 by step 50). With two or more,
    episode k is the same whatever the batch.
    """
    return jax.random.split(jax.random.PRNGKey(seed), start + max(episodes, 2))[start:]


def replay(pol: LoadedPolicy, episodes: int, seed: int = 0, env=None) -> np.ndarray:
    """Objectives ``(episodes, M)`` of ``episodes`` fresh reset draws (episode k's key:
    ``split(PRNGKey(seed), episodes)[k]``, one reset draw each)."""
    env = pol.env() if env is None else env
    keys = _episode_keys(seed, 0, episodes)
    return np.asarray(jax.jit(jax.vmap(lambda k: pol.evaluate(env, k, episodes=1)))(keys))[:episodes]


def trace(pol: LoadedPolicy, episodes: int, seed: int = 0, env=None, start: int = 0, states: bool = False):
    """Per-step terms of the episodes ``replay`` runs: ``rewards (K, T, M)``, ``alive (K, T)``
    (1 until the step after termination), ``actions (K, T, ...)``; with ``states`` also
    ``qpos (K, T + 1, nq)`` and ``qvel (K, T + 1, nv)`` of an MP-MuJoCo env: the reset state,
    then the state after each step (what ``render`` draws). Episodes ``start, …, start + K − 1``.
    """
    env = pol.env() if env is None else env

    def qs(state):
        p = env.physics(state.data)
        return p.qpos, p.qvel

    def episode(key):
        state = env.reset(jax.random.split(key, 1)[0])  # the reset key make_rollout gives episode 0

        def body(state, _):
            alive = 1.0 - state.done
            action = pol.act(state.obs)
            state = env.step(state, action)
            return state, (state.reward, alive, action) + (qs(state) if states else ())

        _, out = jax.lax.scan(body, state, None, length=pol.meta["horizon"])
        if states:  # prepend the reset state: (T + 1, ...)
            out = out[:3] + tuple(jnp.concatenate([q[None], qt]) for q, qt in zip(qs(state), out[3:]))
        return out

    out = jax.jit(jax.vmap(episode))(_episode_keys(seed, start, episodes))
    return tuple(np.asarray(x)[:episodes] for x in out)


def write_trace(path: str, pol: LoadedPolicy, rewards, alive) -> None:
    """``rewards``/``alive`` of ``trace`` as CSV (episode, step, alive, one column per objective)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["episode", "step", "alive"] + pol.meta["objective_names"])
    for k in range(rewards.shape[0]):
        for t in range(rewards.shape[1]):
            w.writerow([k, t, int(alive[k, t])] + [repr(float(x)) for x in rewards[k, t]])
    ckpt.atomic_write_bytes(path, lambda fh: fh.write(buf.getvalue().encode()))
