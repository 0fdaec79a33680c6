"""Our PPO (mppn_jax/rl/ppo.py: the code behind ``ls_ppo`` and the MOPPO hybrid) against brax's
PPO trainer, on forward speed alone, on our MP-HalfCheetah (``mujoco`` backend), at equal env
steps (issue 42).

Both train on the same env through one weight (forward speed: objective 0) and are scored the
same way: the deterministic policy on 5 fresh episodes of T = 1000, the mean forward speed
(m/s, the objective's per-step mean, as the engine scores it), every ``--eval-every`` steps
(the curve) and at the end.

- **brax** (``brax.training.agents.ppo.train``) runs with its published halfcheetah settings
  (brax's training notebook: unroll 20, 32 minibatches, 8 updates a batch, γ 0.95, lr 3e-4,
  entropy 1e-3, observation normalisation, 2048 envs, batch 512) scaled to this CPU: 64 envs,
  batch 64, 8 minibatches (10 240 steps a training step); its own networks. brax 0.14.2 calls
  ``jax.device_put_replicated``, which jax 0.10 removed; :func:`_shim` puts it back (one device).
  Our env reaches it through a small adapter (:class:`BraxAdapter`).
- **ours** (``ppo.make_ppo``'s ``start``/``train``: persistent learners) with the same data and
  update shapes (512 envs x 20 steps = 10 240 steps a round, 8 epochs of 8 minibatches) and the
  hyperparameters the two share (γ, λ, lr, clip 0.3, entropy), our policy (the evolved MLP
  64-64 tanh, μ = tanh, state-independent log σ) and critic (64-64 tanh); the observation
  normaliser is a running one over the training steps, frozen within a round, as brax's.

    python benchmarks/peers/ppo_vs_brax.py run --methods ours brax --seeds 0 1 2 --steps 5000000
    python benchmarks/peers/ppo_vs_brax.py table   # OUT/result.json: per seed, means, ratio = ours / brax

A cell's JSON (OUT/cells/<method>__s<seed>.json) is written when it finishes; a finished cell is
skipped, so the command resumes cell by cell.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import mppn_jax  # noqa: E402,F401  (JAX's CPU devices before any array)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mppn_jax.runner.checkpoint import atomic_write_json  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402

ENV, T, EPISODES = "mp_halfcheetah", 1000, 5
SHARED = dict(gamma=0.95, lam=0.95, learning_rate=3e-4, clip=0.3, entropy_coef=1e-3)
BRAX = dict(num_envs=64, batch_size=64, num_minibatches=8, unroll_length=20, num_updates_per_batch=8,
            discounting=SHARED["gamma"], gae_lambda=SHARED["lam"], learning_rate=SHARED["learning_rate"],
            entropy_cost=SHARED["entropy_coef"], clipping_epsilon=SHARED["clip"], reward_scaling=1.0,
            normalize_observations=True, episode_length=T, action_repeat=1)
OURS = dict(envs=512, horizon=20, epochs=8, minibatches=8)


def _shim():
    """``jax.device_put_replicated`` (removed in jax 0.10), as brax 0.14.2 uses it: the tree with
    a leading axis of one entry per device."""
    if not hasattr(jax, "device_put_replicated"):
        def device_put_replicated(x, devices):
            return jax.tree_util.tree_map(lambda a: jax.device_put(jnp.stack([a] * len(devices)), devices[0]), x)

        jax.device_put_replicated = device_put_replicated


def make_env(nthread=None):
    """The env; ``nthread=1`` for the unsplit programs (the evaluations, brax's vmapped steps): a
    MuJoCo batch of its own, stepped on the calling thread."""
    import envs

    return envs.make(ENV, backend="mujoco", nthread=nthread)


def make_speed(env, act, episodes: int = EPISODES):
    """``speed(params, key) -> (mean, std)``: the mean forward speed (objective 0's per-step mean
    over T steps, or to the episode's end) of the deterministic ``act(params, obs) -> action``
    over ``episodes`` fresh episodes, and its spread; compiled once for every ``params``."""

    def one(params, k):
        s = env.reset(k)

        def body(carry, _):
            s, total, steps = carry
            alive = 1.0 - s.done
            new = env.step(s, act(params, s.obs))
            return (new, total + alive * new.reward[0], steps + alive), None

        (_, total, steps), _ = jax.lax.scan(body, (s, 0.0, 0.0), None, length=T)
        return total / jnp.maximum(steps, 1.0)

    run = jax.jit(jax.vmap(one, (None, 0)))

    def speed(params, key):
        v = np.asarray(run(params, jax.random.split(key, episodes)))
        return float(v.mean()), float(v.std())

    return speed


def run_ours(seed: int, steps: int, eval_every: int, log):
    from mppn_jax.core import obs_norm
    from mppn_jax.rl import ppo
    from mppn_jax.rl.policy import make_policy
    from mppn_jax.runner.compile import compiler_options

    env = make_env()
    pol = make_policy(env.observation_size, env.action_size, None, (64, 64), "tanh", "mlp")
    per_round = OURS["envs"] * OURS["horizon"]
    static = ppo.PPOStatic(members=1, envs=OURS["envs"], horizon=OURS["horizon"], iterations=1,
                           epochs=OURS["epochs"], minibatches=OURS["minibatches"], episode_horizon=T,
                           value_hidden=(64, 64))
    learner = ppo.make_ppo(env, pol, static)
    hp = ppo.PPOParams(learning_rate=jnp.float32(SHARED["learning_rate"]), clip=jnp.float32(SHARED["clip"]),
                       gamma=jnp.float32(SHARED["gamma"]), lam=jnp.float32(SHARED["lam"]),
                       max_grad_norm=jnp.float32(1e6), value_coef=jnp.float32(0.5),
                       entropy_coef=jnp.float32(SHARED["entropy_coef"]), init_log_std=jnp.float32(-1.0))
    key = jax.random.PRNGKey(seed)
    k_pol, k_start, k_train, k_eval = jax.random.split(key, 4)
    theta = pol.init(k_pol)[None]
    weights = jnp.zeros((1, len(env.objectives)), jnp.float32).at[0, 0].set(1.0 / float(env.high[0] - env.low[0]))
    carry = learner.start(k_start, theta, hp)
    stats = obs_norm.empty(env.observation_size)

    def one_round(carry, stats, key):
        # One program a round, as the engine's generation step: the normaliser the round acts
        # under, the round, and the statistics merged with its observations.
        carry, info = learner.train(carry, key, weights, obs_norm.normaliser(stats), hp)
        return carry, obs_norm.merge(stats, info["obs_stats"])

    speed = make_speed(make_env(nthread=1), lambda p, o: learner.head.out(p[0], obs_norm.apply(p[1], o)))

    def evaluate(carry, stats, k):
        return speed((carry.ts.learner.theta[0], obs_norm.normaliser(stats)), k)

    t0 = time.perf_counter()
    # The engine's XLA options (runner/compile.py: Eigen on the calling thread, ...).
    step = jax.jit(one_round).lower(carry, stats, k_train).compile(compiler_options=compiler_options())
    compile_s = time.perf_counter() - t0
    curve, done, rounds = [], 0, -(-steps // per_round)  # at least ``steps``: brax too rounds up
    t0 = time.perf_counter()
    for r in range(rounds):
        carry, stats = step(carry, stats, jax.random.fold_in(k_train, r))
        done += per_round
        if done % eval_every < per_round or r == rounds - 1:
            jax.block_until_ready(carry)
            wall = time.perf_counter() - t0
            mean, sd = evaluate(carry, stats, jax.random.fold_in(k_eval, r))
            curve.append({"steps": done, "speed": mean, "speed_sd": sd, "wall_s": wall})
            log(f"ours s{seed}: {done} steps, {mean:.3f} m/s, {wall:.0f} s")
    wall = time.perf_counter() - t0
    final, sd = evaluate(carry, stats, jax.random.PRNGKey(10_000 + seed))
    return {"speed": final, "speed_sd": sd, "steps": done, "train_s": wall, "compile_s": compile_s, "curve": curve,
            "settings": {**SHARED, **OURS, "policy": "mlp 64-64 tanh, mu = tanh, state-independent log std (init -1)",
                         "critic": "mlp 64-64 tanh", "max_grad_norm": 1e6, "value_coef": 0.5}}


class BraxAdapter:
    """Our env as a ``brax.envs.base.Env``: brax's ``State`` holds ours as its
    ``pipeline_state``; the reward is forward speed (objective 0)."""

    def __new__(cls, env):
        from brax.envs.base import Env, State

        class _Adapter(Env):
            def __init__(self):
                self._env = env

            def reset(self, rng):
                s = self._env.reset(rng)
                return State(pipeline_state=s, obs=s.obs, reward=jnp.float32(0.0), done=jnp.float32(0.0), metrics={},
                             info={})

            def step(self, state, action):
                s = self._env.step(state.pipeline_state, action)
                return state.replace(pipeline_state=s, obs=s.obs, reward=s.reward[0], done=s.done)

            @property
            def observation_size(self):
                return int(env.observation_size)

            @property
            def action_size(self):
                return int(env.action_size)

            @property
            def backend(self):
                return "mujoco"

        return _Adapter()


def run_brax(seed: int, steps: int, eval_every: int, log):
    _shim()
    from brax.training.agents.ppo import train as brax_ppo

    env = make_env(nthread=1)
    curve, t0 = [], [time.perf_counter()]
    holder = {}

    def progress(n, metrics):
        if "eval/episode_reward" in metrics:
            wall = time.perf_counter() - t0[0]
            curve.append({"steps": int(n), "brax_eval_speed": float(metrics["eval/episode_reward"]) / T, "wall_s": wall})
            log(f"brax s{seed}: {int(n)} steps, brax eval {float(metrics['eval/episode_reward']) / T:.3f} m/s, {wall:.0f} s")

    def params_fn(step, make_policy, params):
        holder["make_policy"], holder["params"] = make_policy, params

    num_evals = max(2, steps // eval_every + 1)
    make_policy, params, _ = brax_ppo.train(
        environment=BraxAdapter(env), eval_env=BraxAdapter(make_env(nthread=1)), num_timesteps=steps, num_evals=num_evals, seed=seed, max_devices_per_host=1,
        num_eval_envs=EPISODES, deterministic_eval=True, progress_fn=progress, policy_params_fn=params_fn, **BRAX)
    train_s = time.perf_counter() - t0[0]
    policy = make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(10_000 + seed)
    final, sd = make_speed(make_env(nthread=1), lambda p, o: policy(o, key)[0])(None, key)
    return {"speed": final, "speed_sd": sd, "steps": int(curve[-1]["steps"]) if curve else steps, "train_s": train_s,
            "curve": curve, "settings": {**BRAX, "networks": "brax defaults (policy 4 x 32 swish, value 5 x 256 swish)"}}


def cmd_run(args) -> int:
    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    for method in args.methods:
        for seed in args.seeds:
            path = os.path.join(args.out, "cells", f"{method}__s{seed}.json")
            if os.path.exists(path):
                print(f"{method} s{seed}: done, skipped", flush=True)
                continue
            fn = run_ours if method == "ours" else run_brax
            doc = fn(seed, args.steps, args.eval_every, lambda m: print(m, flush=True))
            doc.update(method=method, seed=seed, env=ENV, budget=args.steps, episodes=EPISODES, horizon=T,
                       versions=versions())
            atomic_write_json(path, doc)
            print(json.dumps({"cell": f"{method}__s{seed}", "speed": doc["speed"], "train_s": doc["train_s"]}), flush=True)
    return 0


def cmd_table(args) -> int:
    cells = {}
    for name in sorted(os.listdir(os.path.join(args.out, "cells"))):
        d = json.load(open(os.path.join(args.out, "cells", name)))
        cells.setdefault(d["method"], {})[d["seed"]] = d
    out = {"env": ENV, "measure": f"deterministic policy, {EPISODES} fresh episodes of T = {T}, mean forward speed (m/s)"}
    for m, by_seed in cells.items():
        out[m] = {"per_seed": {s: by_seed[s]["speed"] for s in sorted(by_seed)},
                  "mean": float(np.mean([d["speed"] for d in by_seed.values()])),
                  "train_s": {s: by_seed[s]["train_s"] for s in sorted(by_seed)},
                  "steps": {s: by_seed[s]["steps"] for s in sorted(by_seed)}}
    if "ours" in out and "brax" in out:
        out["ratio"] = out["ours"]["mean"] / out["brax"]["mean"] if out["brax"]["mean"] else None
        common = sorted(set(out["ours"]["per_seed"]) & set(out["brax"]["per_seed"]))
        out["seeds"] = common
    atomic_write_json(os.path.join(args.out, "result.json"), out)
    print(json.dumps(out, indent=1))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--methods", nargs="+", default=["ours", "brax"], choices=["ours", "brax"])
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    r.add_argument("--steps", type=int, default=5_000_000)
    r.add_argument("--eval-every", type=int, default=500_000)
    r.add_argument("--out", default="benchmarks/results/ppo_brax")
    t = sub.add_parser("table")
    t.add_argument("--out", default="benchmarks/results/ppo_brax")
    args = p.parse_args(argv)
    return cmd_run(args) if args.cmd == "run" else cmd_table(args)


if __name__ == "__main__":
    sys.exit(main())
