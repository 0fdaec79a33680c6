"""Compute cost as FLOPs (paper App. D.7, Table 6): XLA's cost analysis of the generation step.

Counting is optional (``Config.count_flops``) because it costs compiles of its own: the run
itself executes a chunk of generations as one ``while`` loop, whose cost analysis counts the
loop body once, so the step is compiled again on its own here, and a rollout's missing
``T - 1`` env steps come from ``Problem.uncounted_flops`` (a vmapped env step compiled on its
own; 70 s for MP-HalfCheetah on MJX).

XLA's cost analysis counts a ``while`` body once, whatever its trip count (the measurement
is in docs/performance.md, "Counting FLOPs"), hence both corrections.

Host (Python) helpers only.
"""

from __future__ import annotations

from typing import Any, Optional

__all__ = ["compiled_flops", "run_flops", "step_flops"]


def compiled_flops(compiled: Any) -> Optional[float]:
    """FLOPs that XLA's cost analysis reports for a compiled (or lowered) computation.

    Accepts ``jax.jit(f).lower(*args).compile()`` (or ``.lower(*args)``). ``cost_analysis()``
    returns a dict in recent JAX and a list of per-module dicts in older releases; both forms
    are handled (list entries are summed). A ``while`` body is counted once (module docstring).

    Args:
        compiled: object with a ``cost_analysis()`` method.

    Returns:
        Total FLOPs as a float, or ``None`` when the backend reports no ``"flops"`` entry or
        cost analysis is unavailable.
    """
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - some backends raise instead of returning None
        return None
    if cost is None:
        return None
    entries = [cost] if isinstance(cost, dict) else list(cost)
    flops = [float(e["flops"]) for e in entries if isinstance(e, dict) and "flops" in e]
    return float(sum(flops)) if flops else None


def step_flops(compiled_step: Any, problem, population_size: int) -> Optional[float]:
    """FLOPs of one generation: the step's cost analysis plus the env steps it misses.

    Args:
        compiled_step: the single-generation step, compiled on its own (not inside a loop).
        problem: the problem it optimises; its ``uncounted_flops(N)`` adds the ``T - 1`` env
            steps a rollout's ``lax.scan`` body stands for.
        population_size: N, the members evaluated per generation.

    Returns:
        FLOPs per generation, or ``None`` where the backend reports none.
    """
    flops = compiled_flops(compiled_step)
    if flops is not None and problem.uncounted_flops is not None:
        flops += problem.uncounted_flops(population_size)
    return flops


def run_flops(flops_per_generation: Optional[float], num_generations: int) -> Optional[float]:
    """Whole-run FLOPs (Table 6): per-generation FLOPs x number of generations (``None`` in,
    ``None`` out)."""
    if flops_per_generation is None:
        return None
    return float(flops_per_generation) * int(num_generations)
