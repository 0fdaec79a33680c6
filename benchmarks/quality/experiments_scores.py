"""The paper-grid report's numbers (``benchmarks/quality/experiments.py report``): the finished cells
read and re-scored under today's tables, MP-FTN in raw units at γ = 1, mean ± std cells,
``cells.csv`` and the Wilcoxon rows of ``mppn`` against every method.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

from benchmarks.quality.experiments_cells import env_config


def load_cells(out):
    d = os.path.join(out, "cells")
    cells = [json.load(open(os.path.join(d, f))) for f in sorted(os.listdir(d)) if f.endswith(".json")]
    if not cells:
        raise SystemExit(f"report: no cells in {d}; run `experiments.py run --out {out}` first")
    for c in cells:
        setting = c.get("setting", "recommended")
        c["method"] = c["algorithm"] if setting == "recommended" else f"{c['algorithm']} ({setting})"
    return cells


_TABLES: dict = {}


def current_table(env_name: str):
    """``(low, high)`` of an env as the installed code has them (a grid env name)."""
    if env_name not in _TABLES:
        import envs

        env, options = env_config(env_name, "mujoco")
        options.pop("backend", None)
        e = envs.make(env, **options)
        _TABLES[env_name] = (np.asarray(e.low, float), np.asarray(e.high, float))
    return _TABLES[env_name]


# The paper's Table 2 (MPHV), per depth: its values sit on the γ = 0.99 ceilings for Envelope and
# PD-MORL, while its MPPN-MORL row exceeds them at d = 5 and 6 (SPEC §7).
PAPER_TABLE2_METHODS = ("MPPN-MORL", "PD-MORL", "Envelope")
PAPER_TABLE2 = {5: (240.990, 219.150, 219.150), 6: (241.422, 213.200, 188.770), 7: (247.534, 250.960, 196.840)}


def gamma_one_factor(cell) -> float:
    """What a raw MP-FTN MPHV at the cell's γ becomes at γ = 1, for the same policies. A policy's
    return is its leaf's fruit times γ^(d−1) (envs/ftn.py, one reward per episode) and the
    reference is 0, so every objective of the front scales by 1/γ^(d−1), no dominance relation
    changes, and each party's HV scales by that to the power of its objective count (3 for every
    MP-FTN party), as MPHV does. A run at γ = 1 is a different draw: its table scales with γ too,
    so it negotiates on the same g up to float32 rounding, which selection ties amplify."""
    gamma = float(cell["config"]["env_options"].get("gamma", 0.99))
    depth = int(cell["config"]["env_options"]["depth"])
    sizes = {len(p) for p in cell["partition"]}
    assert len(sizes) == 1, sizes
    return (1.0 / gamma ** (depth - 1)) ** sizes.pop()


def ftn_gamma_rows(cells, ftn_envs, methods, pick) -> list:
    rows = []
    for e in ftn_envs:
        first = next(c for c in cells if c["env"] == e)
        factor, depth = gamma_one_factor(first), int(first["config"]["env_options"]["depth"])
        paper = [f"{v:.2f}" for v in PAPER_TABLE2.get(depth, (float("nan"),) * len(PAPER_TABLE2_METHODS))]
        true = first["true_front_mphv"]
        for gamma, k in (("0.99", 1.0), ("1", factor)):
            cols = []
            for a in methods:
                v = np.asarray(pick(e, a, "mphv"), float) * k
                cols.append("–" if v.size == 0 else f"{v.mean():.2f} ± {v.std():.2f}")
            rows.append([e, gamma, f"{true * k:.2f}"] + cols + paper)
    return rows


def rescore(cell) -> None:
    """Score the cell's final population again under the env's current normalisation table.

    The scored set is recomputed from the stored objectives (unique valid MP-non-dominated
    members, docs/method.md §6); the consensus keeps the members the run negotiated. When the table has
    not changed since the run, this reproduces the run's own numbers."""
    import jax.numpy as jnp

    from mppn_jax.core import metrics, sorting

    low, high = current_table(cell["env"])
    cell["table_changed"] = not (np.allclose(low, cell.get("low", low)) and np.allclose(high, cell.get("high", high)))
    if not cell["table_changed"]:
        return
    partition = tuple(tuple(p) for p in cell["partition"])
    weights = jnp.asarray(1.0 - np.broadcast_to(np.asarray(cell["config"]["epsilon_init"], float), (len(partition),)),
                          jnp.float32)
    fit = np.asarray(cell["fitness"], float)
    valid = np.asarray(cell["valid"], bool) & np.all(np.isfinite(fit), axis=1)
    g = jnp.asarray(np.where(valid[:, None], (fit - low) / (high - low), 0.0), jnp.float32)
    nd = sorting.mp_nondominated(g, partition, jnp.asarray(valid))
    front = nd & ~sorting.duplicates(g, nd, cell["config"]["duplicate_tol"])
    m = metrics.front_metrics(g, front, partition, weights)
    front_obj = np.asarray(cell["front_objectives"], float).reshape(-1, fit.shape[1])
    cg = jnp.asarray((front_obj[cell.get("consensus_indices", [])] - low) / (high - low), jnp.float32).reshape(-1, fit.shape[1])
    cm = metrics.front_metrics(cg, None, partition, weights)
    cell.update(mphv=float(m["mphv"]), mpsp=float(m["mpsp"]), hv=np.asarray(m["hv"]).tolist(),
                jain=float(metrics.adjusted_jain(m["hv"], cell["config"]["jain_alpha"])),
                front_size=int(jnp.sum(front)), consensus_mphv=float(cm["mphv"]) if len(cg) else 0.0)


def _ms(values, digits=3):
    v = np.asarray([x for x in values if x is not None], float)
    if v.size == 0:
        return "–"
    return f"{v.mean():.{digits}g} ± {v.std():.{digits}g}" if v.size > 1 else f"{v[0]:.{digits}g}"


def _table(title, rows, header):
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_csv(cells, path):
    cols = ["env", "algorithm", "setting", "seed", "preset", "mphv", "mpsp", "jain", "front_size", "consensus_size",
            "consensus_mphv", "front_fraction", "consensus_fraction", "archive_fraction", "env_steps",
            "flops_per_run", "compile_s", "run_s"]
    with open(path + ".tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols + ["hv", "epsilon", "front_max"])
        for c in cells:
            w.writerow([c.get(k) for k in cols] + [json.dumps(c["hv"]), json.dumps(c["epsilon"]),
                                                   json.dumps(c.get("front_max"))])
    os.replace(path + ".tmp", path)


def wilcoxon_rows(cells, envs_, methods, base_method="mppn"):
    from scipy.stats import wilcoxon

    rows = []
    for env in envs_:
        base = {c["seed"]: c for c in cells if c["env"] == env and c["method"] == base_method}
        for alg in methods:
            if alg == base_method:
                continue
            other = {c["seed"]: c for c in cells if c["env"] == env and c["method"] == alg}
            seeds = sorted(set(base) & set(other))
            if not seeds:
                continue
            for metric in ("mphv", "mpsp"):
                a = np.array([base[s][metric] for s in seeds])
                b = np.array([other[s][metric] for s in seeds])
                if len(seeds) < 2 or np.all(a == b):
                    p = "–"
                else:
                    p = f"{wilcoxon(a, b).pvalue:.3g}"
                wins = int(np.sum(a > b)) if metric == "mphv" else int(np.sum(a < b))
                rows.append([env, f"{base_method} vs {alg}", metric, len(seeds), wins, p])
    return rows
