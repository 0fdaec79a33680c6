"""Train on an mppn env through MO-Gymnasium alone: linear scalarisation and hill climbing.

For each weight vector w, a linear policy ``a = tanh(W·o + b)`` is improved by a (1+1)
hill climber on the scalar return that MO-Gymnasium's ``LinearReward`` wrapper gives (w · the
vector reward), with one fixed reset seed (common random numbers). What it prints per w is the
vector return divided by the episode's length: the engine's objectives for that policy and
reset (docs/gym.md, "Reward terms"). A sketch of the interface, not a competitive MORL method.

    python docs/examples/mo_gymnasium_search.py --env mppn/MPHalfCheetah-v0 --horizon 200 --iterations 30

What it shows there (seeds 0-2, about 20 s): the efficiency weights (1, 0) give a running policy
(forward speed 2.0-2.3 m/s at energy about -0.6), the safety weights (0, 1) one that stands
nearly still at energy about 0; the even mix (0.5, 0.5) ends where (0, 1) does. On
MP-Swimmer a still swimmer often scores best for every weight (it drifts forward, and
swimming costs the efficiency party lateral speed), so the three lines can be equal there.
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


def hill_climb(env, iterations, seed, sigma=0.5):
    """The best ``(W, b)`` found by ``iterations`` Gaussian perturbations, and its score and means.

    The step adapts as in a (1+1)-ES's 1/5 success rule (×1.5 on a success, ×0.9 otherwise):
    from the zero policy a fixed small step can fail every try (a still swimmer drifts forward
    at no energy cost, which small perturbations rarely beat), and then every weight vector
    would print the same policy."""
    rng = np.random.default_rng(seed)
    n_act, n_obs = env.action_space.shape[0], env.observation_space.shape[0]
    best = (np.zeros((n_act, n_obs)), np.zeros(n_act))
    best_score, best_means = episode(env, best, seed)
    for _ in range(iterations):
        step = tuple(sigma * rng.standard_normal(p.shape) for p in best)
        # Mirrored sampling: the step and its opposite, the better of the two.
        tried = [(episode(env, c, seed), c) for c in (tuple(p + d for p, d in zip(best, step)),
                                                      tuple(p - d for p, d in zip(best, step)))]
        (score, means), cand = max(tried, key=lambda t: t[0][0])
        if score > best_score:
            best, best_score, best_means = cand, score, means
            sigma *= 1.5
        else:
            sigma *= 0.9
    return best, best_score, best_means


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="mppn/MPHalfCheetah-v0", help="a registered mppn/... id")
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
