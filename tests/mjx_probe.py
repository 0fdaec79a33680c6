"""Tests of MJX programs held to an oracle within a tolerance: their compile options, and the
one-compile probe of hand-made states the objective-term tests share.

The options halve the compile of such programs on XLA:CPU (MP-Hopper's MJX rollout 16 s -> 7 s,
MP-Humanoid's 51 s -> 27 s on the 2-core machine) and run them a little slower. They also round
differently from the default compile, so they serve checks against MuJoCo C or hand arithmetic
within a tolerance, never a bitwise check: programs compared bit for bit with each other or with
stored digests compile as users' runs do.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.runner.prepare import compiler_options

KEY = jax.random.PRNGKey(0)
FAST_COMPILE = {**(compiler_options() or {}), "xla_backend_optimization_level": 0,
                "xla_llvm_disable_expensive_passes": True}


def primitive_names(jaxpr) -> set:
    """Every primitive's name in ``jaxpr`` (a ``Jaxpr`` or ``ClosedJaxpr``), sub-jaxprs of
    control flow and calls included."""
    names = set()

    def walk(j):
        for e in j.eqns:
            names.add(e.primitive.name)
            for p in e.params.values():
                for q in p if isinstance(p, (tuple, list)) else (p,):
                    if hasattr(q, "eqns"):
                        walk(q)
                    elif hasattr(q, "jaxpr") and hasattr(q.jaxpr, "eqns"):
                        walk(q.jaxpr)

    walk(getattr(jaxpr, "jaxpr", jaxpr))
    return names


def run_cases(env, cases):
    """cases: {name: (qpos offsets {index: value}, qvel {index: value}, action (nu,))}.

    Each case: reset with ``KEY``, add the offsets to ``qpos``, set ``qvel``, refresh the
    kinematics (MuJoCo C's ``mj_forward``, through the env's own reset), one ``env.step``. Returns per case the reset / edited / stepped
    ``qpos``, the stepped ``qvel``, the terms by objective name and the metrics.

    The objective terms are one function of a ``Physics`` view on either backend
    (``envs.mujoco_base``), and tests/test_mujoco_envs.py holds MJX's terms to MuJoCo C's, so the
    term tests take ``backend="mujoco"``: their probe then compiles in a second or two, where an
    MJX probe traced and compiled MJX for 20-80 s per env.
    """
    if env.native is None:
        raise ValueError(f"run_cases probes MuJoCo C states: make {env.name} with backend='mujoco'")
    nq, nv = env.mj_model.nq, env.mj_model.nv

    def probe(dq, qv, a):
        s0 = env.reset(KEY)
        q_reset = env.physics(s0.data).qpos
        data = env.native.reset(q_reset + dq, qv)  # the reset's mj_forward at the edited state
        s1 = env.step(s0.replace(data=data), a)
        p0, p1 = env.physics(data), env.physics(s1.data)
        return q_reset, p0.qpos, p1.qpos, p1.qvel, s1.reward, s1.metrics

    args = (jnp.zeros(nq), jnp.zeros(nv), jnp.zeros(env.action_size))
    compiled = jax.jit(probe).lower(*args).compile(compiler_options=FAST_COMPILE)
    res = {}
    for name, (q, v, a) in cases.items():
        dq, qv = np.zeros(nq, np.float32), np.zeros(nv, np.float32)
        for j, x in q.items():
            dq[j] = x
        for j, x in v.items():
            qv[j] = x
        a = np.asarray(a, np.float32)
        out = compiled(jnp.asarray(dq), jnp.asarray(qv), jnp.asarray(a))
        q_reset, q0, q1, v1, reward, metrics = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), out)
        res[name] = dict(
            q_reset=q_reset, q0=q0, q1=q1, v1=v1, action=a,
            terms={o.name: reward[k] for k, o in enumerate(env.objectives)},
            metrics=metrics,
        )
    return res
