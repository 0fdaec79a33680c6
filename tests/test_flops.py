"""FLOPs from XLA's cost analysis (paper App. D.7, Table 6; ``mppn_jax.core.flops``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from mppn_jax.core import flops

X = jnp.ones((8, 64), jnp.float32)
W = jnp.ones((64, 64), jnp.float32)
MATMUL_FLOPS = 2 * 8 * 64 * 64  # multiply-add per output element


def _step(c, _):
    return c @ W, None


def _scan(T, unroll=1):
    return lambda x: jax.lax.scan(_step, x, None, length=T, unroll=unroll)[0]


def test_compiled_flops_matmul():
    compiled = jax.jit(lambda x, w: x @ w).lower(X, W).compile()
    assert flops.compiled_flops(compiled) == pytest.approx(MATMUL_FLOPS)


def test_compiled_flops_forms():
    class Fake:
        def __init__(self, cost):
            self.cost = cost

        def cost_analysis(self):
            return self.cost

    assert flops.compiled_flops(Fake({"flops": 3.0})) == 3.0
    assert flops.compiled_flops(Fake([{"flops": 3.0}, {"flops": 4.0}])) == 7.0
    assert flops.compiled_flops(Fake(None)) is None
    assert flops.compiled_flops(Fake([{"bytes accessed": 1.0}])) is None


def test_scan_body_counted_once():
    """The finding ``Problem.uncounted_flops`` corrects for (docs/performance.md, "Counting FLOPs")."""
    T = 10
    rolled = jax.jit(_scan(T)).lower(X).compile()
    rolled_100 = jax.jit(_scan(100)).lower(X).compile()
    unrolled = jax.jit(_scan(T, unroll=True)).lower(X).compile()
    body = jax.jit(lambda x: _step(x, None)[0]).lower(X).compile()
    f_rolled = flops.compiled_flops(rolled)
    f_body = flops.compiled_flops(body)
    # The finding documented in compiled_flops: trip count does not scale the count.
    assert flops.compiled_flops(rolled_100) == pytest.approx(f_rolled)
    assert f_rolled < 2 * MATMUL_FLOPS
    assert flops.compiled_flops(unrolled) == pytest.approx(T * MATMUL_FLOPS)
    corrected = f_rolled + (T - 1) * f_body  # what uncounted_flops adds: the T - 1 missing bodies
    assert corrected == pytest.approx(T * MATMUL_FLOPS, rel=1e-3)  # + loop-counter ops
    assert flops.run_flops(corrected, 50) == pytest.approx(50 * corrected)
