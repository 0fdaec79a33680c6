"""Episode objectives when an env keeps stepping after termination (docs/method.md §9).

The rollout runs a fixed horizon T and masks the steps after ``done``. An env is free to return
garbage there (a physics state that has blown up, a division by a zero remaining distance): here
a tiny fake env whose reward and observation become NaN once the episode has ended. The episode
objective must still be the mean (or sum) over the steps before termination: ``alive * reward``
would give ``0 * NaN = NaN`` and poison the whole member.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import Env, ObjectiveSpec, State
from mppn_jax.core import obs_norm
from mppn_jax.rl.policy import make_policy
from mppn_jax.rl.rollout import env_problem, make_rollout

HORIZON = 10
END = 4  # the episode terminates after this many steps


class NaNAfterDoneEnv(Env):
    """Counts steps; terminates after ``END``; afterwards reward and observation are NaN.

    Step ``t`` (0-based) of a live episode rewards ``(t + 1, action)``, so the per-step values are
    known: the episode mean over the ``END`` live steps is ``((END + 1) / 2, action)``.
    """

    name = "nan_after_done"
    objectives = (ObjectiveSpec("count", 0, 0.0, 10.0), ObjectiveSpec("action", 1, -1.0, 1.0))
    action_size = 1
    default_horizon = HORIZON

    def reset(self, key):
        del key
        return State(data=jnp.float32(0.0), obs=jnp.ones((2,), jnp.float32), reward=jnp.zeros((2,), jnp.float32),
                     done=jnp.float32(0.0), metrics={"count": jnp.float32(0.0), "action": jnp.float32(0.0)})

    def step(self, state, action):
        t = state.data
        ended = t >= END  # this step comes after termination
        reward = jnp.where(ended, jnp.nan, jnp.stack([t + 1.0, action[0]]))
        obs = jnp.where(ended, jnp.nan, jnp.stack([jnp.float32(1.0), t + 1.0]))
        done = jnp.maximum(state.done, (t + 1 >= END).astype(jnp.float32))
        return State(data=t + 1.0, obs=obs, reward=reward, done=done,
                     metrics={"count": reward[0], "action": reward[1]})


class NaNAfterDoneSumEnv(NaNAfterDoneEnv):
    """The same env with episode sums (MP-FTN's aggregation)."""

    aggregation = "sum"


def _thetas(policy, n=3):
    return 0.3 * jax.random.normal(jax.random.PRNGKey(0), (n, policy.num_params))


def _first_actions(policy, thetas):
    # The policy sees the reset observation at step 0 and (1, t) at step t: the action changes
    # with t, so the expected mean averages the actions of the live steps only.
    obs = [jnp.array([1.0, 1.0])] + [jnp.array([1.0, t + 1.0]) for t in range(END - 1)]
    return np.array([[float(policy.apply(th, o)[0]) for o in obs] for th in thetas])  # (n, END)


@pytest.mark.parametrize("env_cls", [NaNAfterDoneEnv, NaNAfterDoneSumEnv])
def test_reward_after_termination_is_masked_not_multiplied(env_cls):
    env = env_cls()
    policy = make_policy(env.observation_size, env.action_size, None, (), kind="linear")
    evaluate = make_rollout(env, policy, HORIZON, shard=False)
    thetas = _thetas(policy)
    f = np.asarray(jax.jit(evaluate)(jax.random.PRNGKey(1), thetas))
    assert np.all(np.isfinite(f)), f
    actions = _first_actions(policy, thetas)
    steps = np.arange(1, END + 1, dtype=np.float64)
    if env.aggregation == "mean":
        want = np.stack([np.full(len(thetas), steps.mean()), actions.mean(axis=1)], axis=1)
    else:
        want = np.stack([np.full(len(thetas), steps.sum()), actions.sum(axis=1)], axis=1)
    np.testing.assert_allclose(f, want, rtol=1e-5, atol=1e-6)


def test_env_problem_and_normalised_rollout_stay_finite_after_termination():
    env = NaNAfterDoneEnv()
    problem = env_problem(env, horizon=HORIZON, policy="linear")
    thetas = _thetas(make_policy(env.observation_size, env.action_size, None, (), kind="linear"), n=4)
    f = np.asarray(problem.evaluate(jax.random.PRNGKey(2), thetas))
    assert np.all(np.isfinite(f)), f
    np.testing.assert_allclose(f[:, 0], (END + 1) / 2, rtol=1e-6)
    # With observation normalisation the observations of the live steps are counted, and the NaN
    # observations after termination (weight 0) must not turn the statistics into NaN: a member
    # whose statistics are non-finite is dropped from the running statistics altogether.
    norm = obs_norm.identity(env.observation_size, len(thetas))
    f_n, stats = problem.evaluate_normalised(jax.random.PRNGKey(2), thetas, norm)
    np.testing.assert_allclose(np.asarray(f_n), f, rtol=1e-6)
    assert np.all(np.isfinite(np.asarray(stats.mean))) and np.all(np.isfinite(np.asarray(stats.m2)))
    np.testing.assert_array_equal(np.asarray(stats.count), END)  # one observation per live step
    seen = np.array([[1.0, 1.0]] + [[1.0, t + 1.0] for t in range(END - 1)])
    np.testing.assert_allclose(np.asarray(stats.mean), np.broadcast_to(seen.mean(0), (len(thetas), 2)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(stats.m2), np.broadcast_to(((seen - seen.mean(0)) ** 2).sum(0), (len(thetas), 2)),
                               rtol=1e-5, atol=1e-6)
