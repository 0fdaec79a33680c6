"""The peer glue of issue 31 (benchmarks/peers): a peer's saved policies are evaluated and scored
exactly as the engine's own.

Oracles: the engine's own evaluation of the same network as a policy of its own (``make_policy``,
``make_rollout``: bit for bit), a committed grid cell's in-run scores (the engine's front, MPHV,
MPSP and consensus at its final ε), a numpy forward pass stepped through ``envs.gym`` (the MO-
Gymnasium route a MORL library takes), and, with the ``[peers]`` extra, the PyTorch modules of
morl-baselines themselves. Horizons of 10 steps.
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import envs.gym as eg
from benchmarks.peers import policy_set, score
from mppn_jax.rl.policy import make_policy
from mppn_jax.rl.rollout import make_rollout

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = "mp_halfcheetah"
OPTIONS = {"backend": "mujoco", "solver_preset": "fast"}
T = 10


@pytest.fixture(scope="module")
def env():
    return envs.make(ENV, **OPTIONS)


def _meta(env, activation, output, norm=None, hidden=(8, 8)):
    return {"format": policy_set.FORMAT, "peer": "test", "env": ENV, "env_options": OPTIONS, "horizon": T,
            "layers": [env.observation_size, *hidden, env.action_size], "activation": activation, "output": output,
            "obs_norm": norm}


def _rows_from_flax(meta, thetas, policy):
    """Peer rows holding the same network as the engine's flat θ rows."""
    rows = []
    for theta in thetas:
        layers = policy.prepare(jnp.asarray(theta))["params"]
        arrays = {}
        for i in range(len(meta["layers"]) - 1):
            arrays[f"w{i}"] = np.asarray(layers[f"Dense_{i}"]["kernel"])
            arrays[f"b{i}"] = np.asarray(layers[f"Dense_{i}"]["bias"])
        rows.append(policy_set.pack(meta, arrays))
    return np.stack(rows)


def test_peer_rows_evaluate_bit_for_bit_as_the_engines_own_policies(env):
    policy = make_policy(env.observation_size, env.action_size, env.num_actions, (8, 8), "relu", "mlp")
    thetas = np.asarray(jax.vmap(policy.init)(jax.random.split(jax.random.PRNGKey(3), 3)))
    thetas = thetas + np.random.default_rng(0).normal(0, 0.05, thetas.shape).astype(np.float32)  # non-zero biases
    meta = _meta(env, "relu", "tanh")
    rows = _rows_from_flax(meta, thetas, policy)
    key = score.evaluation_key(0)
    ours = np.asarray(jax.jit(make_rollout(env, policy, T, 2, shard=False))(key, jnp.asarray(thetas)))
    peers = policy_set.evaluate(meta, rows, key, 2, env=env)
    assert ours.shape == peers.shape == (3, env.num_objectives)
    np.testing.assert_array_equal(peers, ours)
    assert len({tuple(r) for r in ours}) == 3  # three different policies, not one repeated


def test_weight_conditioned_first_layer_folds_into_the_bias():
    rng = np.random.default_rng(1)
    obs_size, r, out = 5, 3, 4
    W, b = rng.normal(size=(obs_size + r, out)).astype(np.float32), rng.normal(size=out).astype(np.float32)
    w = np.array([0.2, 0.3, 0.5])
    Wo, bo = policy_set.fold_weight(W, b, w, obs_size)
    obs = rng.normal(size=(7, obs_size))
    want = np.concatenate([obs, np.broadcast_to(w, (7, r))], axis=1) @ W.astype(np.float64) + b
    np.testing.assert_allclose(obs @ Wo.astype(np.float64) + bo, want, rtol=1e-5, atol=1e-5)


def _numpy_act(meta, row, obs):
    """The peer network in float64 numpy, written from the module docstring, not from policy_set."""
    sizes = meta["layers"]
    i, x = 0, np.asarray(obs, np.float64)
    if meta["obs_norm"]:
        n = sizes[0]
        mean, var = row[:n], row[n:2 * n]
        i = 2 * n
        x = np.clip((x - mean) / np.sqrt(var + meta["obs_norm"]["epsilon"]), -meta["obs_norm"]["clip"],
                    meta["obs_norm"]["clip"])
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        W = row[i:i + a * b].reshape(a, b)
        i += a * b
        x = x @ W + row[i:i + b]
        i += b
        if k < len(sizes) - 2:
            x = np.tanh(x) if meta["activation"] == "tanh" else np.maximum(x, 0)
    return np.tanh(x) if meta["output"] == "tanh" else np.clip(x, -1, 1)


def test_gym_loop_with_a_numpy_forward_agrees_with_the_engines_evaluation(env):
    """A PPO-style row (frozen gym normaliser, tanh MLP, clipped mean) run through envs.gym, the
    route a MORL library evaluates by, gives the objectives policy_set.evaluate computes."""
    meta = _meta(env, "tanh", "clip", norm={"epsilon": 1e-8, "clip": 10.0})
    rng = np.random.default_rng(2)
    n = env.observation_size
    arrays = {"obs_mean": rng.normal(0, 0.3, n), "obs_var": rng.uniform(0.5, 2.0, n)}
    for k, (a, b) in enumerate(zip(meta["layers"][:-1], meta["layers"][1:])):
        arrays[f"w{k}"], arrays[f"b{k}"] = rng.normal(0, 1.5 / np.sqrt(a), (a, b)), rng.normal(0, 0.3, b)
    row = policy_set.pack(meta, arrays)
    key = score.evaluation_key(5)
    engine = policy_set.evaluate(meta, row[None], key, 1, env=env)[0]
    g = eg.make(ENV, horizon=T, **OPTIONS)
    obs, _ = g.reset(options={"key": key})
    total, steps, clipped = np.zeros(env.num_objectives), 0, 0
    while True:
        action = _numpy_act(meta, row.astype(np.float64), obs)
        clipped += int(np.any(np.abs(action) == 1.0))
        obs, reward, terminated, truncated, _ = g.step(action.astype(np.float32))
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert steps == T and clipped > 0  # the clip branch was exercised
    np.testing.assert_allclose(total / steps, engine, rtol=2e-4, atol=2e-5)


def test_score_reproduces_a_committed_cells_in_run_scores():
    """The grid's MP-HalfCheetah mppn cell, seed 0: its final population's objectives scored
    here give the engine's own front size, MPHV, MPSP and consensus at the cell's final ε."""
    with open(os.path.join(ROOT, "benchmarks/results/grid_paper/cells/mp_halfcheetah__mppn__s0.json")) as fh:
        cell = json.load(fh)
    fit = np.asarray(cell["fitness"], float)
    fit[~np.asarray(cell["valid"], bool)] = np.nan
    # the scorer's defaults (duplicate_tol, jain_alpha) are the ones the grid ran with
    assert (cell["config"]["duplicate_tol"], cell["config"]["jain_alpha"]) == (score.DUPLICATE_TOL, score.JAIN_ALPHA)
    s = score.score(fit, cell["partition"], cell["low"], cell["high"], cell["epsilon"],
                    1.0 - np.asarray(cell["config"]["epsilon_init"], float))
    assert s["front_size"] == cell["front_size"] > 10
    np.testing.assert_allclose([s["mphv"], s["mpsp"], s["jain"]], [cell["mphv"], cell["mpsp"], cell["jain"]], rtol=1e-5)
    assert s["consensus_size"] == cell["consensus_size"] > 0
    np.testing.assert_allclose(s["consensus_mphv"], cell["consensus_mphv"], rtol=1e-5)
    front = fit[s["front_indices"]]
    np.testing.assert_allclose(np.sort(front, axis=0), np.sort(np.asarray(cell["front_objectives"]), axis=0), rtol=1e-6)


def test_score_never_selects_a_nan_row_and_a_looser_epsilon_accepts_more():
    part, low, high = ((0, 1), (2, 3)), np.zeros(4), np.ones(4)
    fit = np.array([[0.9, 0.1, 0.5, 0.5], [0.1, 0.9, 0.5, 0.5], [np.nan, 2.0, 2.0, 2.0], [0.5, 0.5, 0.9, 0.9]])
    tight = score.score(fit, part, low, high, [0.05, 0.05], 0.5)
    loose = score.score(fit, part, low, high, [1.0, 1.0], 0.5)
    assert 2 not in tight["front_indices"] and tight["valid"] == 3
    assert sorted(loose["front_indices"]) == [0, 1, 3]  # none MP-dominates another
    assert loose["consensus_size"] == 3 and tight["consensus_size"] < 3


def test_bad_meta_names_the_field():
    with pytest.raises(ValueError, match="output 'softmax'; allowed: tanh, clip"):
        policy_set.check_meta({"format": policy_set.FORMAT, "activation": "relu", "output": "softmax", "layers": [3, 2]})
    with pytest.raises(ValueError, match="activation"):
        policy_set.check_meta({"format": policy_set.FORMAT, "activation": "sigmoid", "output": "tanh", "layers": [3, 2]})
    meta = {"format": policy_set.FORMAT, "activation": "relu", "output": "tanh", "layers": [3, 2], "obs_norm": None}
    with pytest.raises(ValueError, match=r"w0 has shape \(2, 3\); allowed: \(3, 2\)"):
        policy_set.pack(meta, {"w0": np.zeros((2, 3)), "b0": np.zeros(2)})


# ---- with the [peers] extra: the PyTorch modules themselves ------------------------------------

def _need_peers():
    pytest.importorskip("torch", reason="the [peers] extra (PyTorch) is not installed: pip install -e \".[peers]\"")
    pytest.importorskip("morl_baselines", reason="the [peers] extra (morl-baselines) is not installed")


def test_capql_actor_read_out_acts_as_the_torch_module(env):
    _need_peers()
    import mo_gymnasium as mo_gym
    import torch
    from morl_baselines.multi_policy.capql.capql import CAPQL

    from benchmarks.peers import morl

    torch.manual_seed(0)
    agent = CAPQL(mo_gym.wrappers.MORecordEpisodeStatistics(eg.make(ENV, horizon=T, **OPTIONS), gamma=0.99),
                  log=False, seed=0, device="cpu", net_arch=[32, 32])
    weights = np.array([[1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3, 0.4]], np.float32)
    meta, rows = morl.capql_set(agent, weights, {"peer": "capql", "env": ENV, "env_options": OPTIONS, "horizon": T})
    obs = np.random.default_rng(0).normal(size=(16, env.observation_size)).astype(np.float32)
    pol = policy_set.make_peer_policy(meta)
    for w, row in zip(weights, rows):
        want = agent.eval(obs, np.broadcast_to(w, (16, 4)).copy())
        got = np.asarray(jax.vmap(lambda o: pol.apply(jnp.asarray(row), o))(jnp.asarray(obs)))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_ppo_agent_read_out_acts_as_the_torch_module(env):
    _need_peers()
    import types

    import gymnasium
    import torch
    from morl_baselines.single_policy.ser.mo_ppo import MOPPONet

    from benchmarks.peers import morl

    torch.manual_seed(0)
    net = MOPPONet((env.observation_size,), (env.action_size,), 2, [16, 16])
    with torch.no_grad():  # a trained-looking mean head, so that clipping matters
        list(net.actor_mean.modules())[-1].weight.mul_(300.0)
    wrapped = gymnasium.wrappers.NormalizeObservation(eg.make(ENV, horizon=T, **OPTIONS))
    obs0, _ = wrapped.reset(seed=0)
    for _ in range(5):
        wrapped.step(wrapped.action_space.sample())
    wrapped.update_running_mean = False
    agent = types.SimpleNamespace(networks=net, envs=types.SimpleNamespace(envs=[wrapped]), np_weights=np.array([0.5, 0.5]))
    meta, rows, _ = morl.pgmorl_set([agent], {"peer": "pgmorl", "env": ENV, "env_options": OPTIONS, "horizon": T})
    raw = np.random.default_rng(0).normal(size=(16, env.observation_size)).astype(np.float32)
    with torch.no_grad():
        normed = np.stack([np.clip(wrapped.observation(o), -10, 10) for o in raw])
        want = np.clip(net.actor_mean(torch.as_tensor(normed, dtype=torch.float32)).numpy(), -1, 1)
    pol = policy_set.make_peer_policy(meta)
    got = np.asarray(jax.vmap(lambda o: pol.apply(jnp.asarray(rows[0]), o))(jnp.asarray(raw)))
    assert np.any(np.abs(want) == 1.0) and np.any(np.abs(want) < 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
