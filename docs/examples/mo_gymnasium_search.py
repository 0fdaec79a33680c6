"""Train on an mppn env through MO-Gymnasium alone: linear scalarisation and hill climbing.

For each weight vector w, a linear policy ``a = tanh(W·o + b)`` is improved by a (1+1)
hill climber on the scalar return that MO-Gymnasium's ``LinearReward`` wrapper gives (w · the
vector reward), with one fixed reset seed (common random numbers). What it prints per w is the
vector return divided by the episode's length: the engine's objectives for that policy and
reset (docs/gym.md, "Reward terms"). A sketch of the interface, not a competitive MORL method.

    python docs/examples/mo_gymnasium_search.py --env mppn/MPSwimmer-v0 --horizon 200 --iterations 30
"""

from __future__ import annotations

import argparse
import json

import mo_gymnasium
import numpy as np

import envs.gym  # noqa: F401  (registers the mppn/... ids)


def episode(env, params, seed):
    """One episode of the linear policy ``params = (W, b)``: scalar return, vector return / n."""
    w_mat, bias = params
    obs, _ = env.reset(seed=seed)
    scalar, vector, n = 0.0, 0.0, 0
    while True:
        obs, r, terminated, truncated, info = env.step(np.tanh(w_mat @ obs + bias).astype(np.float32))
        scalar, vector, n = scalar + float(r), vector + info["vector_reward"].astype(np.float64), n + 1
        if terminated or truncated:
            return scalar, vector / n


def hill_climb(env, iterations, seed, sigma=0.1):
    """The best ``(W, b)`` found by ``iterations`` Gaussian perturbations, and its score and means."""
    rng = np.random.default_rng(seed)
    n_act, n_obs = env.action_space.shape[0], env.observation_space.shape[0]
    best = (np.zeros((n_act, n_obs)), np.zeros(n_act))
    best_score, best_means = episode(env, best, seed)
    for _ in range(iterations):
        cand = tuple(p + sigma * rng.standard_normal(p.shape) for p in best)
        score, means = episode(env, cand, seed)
        if score > best_score:
            best, best_score, best_means = cand, score, means
    return best, best_score, best_means


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="mppn/MPSwimmer-v0", help="a registered mppn/... id")
    parser.add_argument("--horizon", type=int, default=200, help="steps per episode (truncation)")
    parser.add_argument("--iterations", type=int, default=30, help="hill-climbing steps per weight vector")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    probe = mo_gymnasium.make(args.env, horizon=args.horizon)
    names, partition = probe.unwrapped.objective_names, probe.unwrapped.partition
    # One weight per party, spread over its objectives and scaled by each objective's range
    # (high − low), so that parties, not raw units, are traded off.
    span = probe.unwrapped.high - probe.unwrapped.low
    results = []
    for party_weights in ((1.0, 0.0), (0.5, 0.5), (0.0, 1.0)):
        w = np.zeros(len(names))
        for k, objectives in enumerate(partition):
            w[list(objectives)] = party_weights[k] / len(objectives) / span[list(objectives)]
        env = mo_gymnasium.wrappers.LinearReward(mo_gymnasium.make(args.env, horizon=args.horizon), weight=w)
        _, score, means = hill_climb(env, args.iterations, args.seed)
        results.append({"party_weights": party_weights, "scalar_return": score,
                        "objectives": dict(zip(names, means.round(6).tolist()))})
        print(json.dumps(results[-1]))
    return results


if __name__ == "__main__":
    main()
