"""Every committed paper-budget cell re-scored under each consensus rule (issue 41; docs/results.md
§11): the rules are post hoc (they choose a subset of the final front), so no cell is re-run.

For each cell (its final population's objectives, as stored): the front (the stored one), the
reference (the valid population's ideal, the engine's default), each party's shares under the
paper's rule (the stored consensus, at the cell's final ε), ``nash`` and ``maximin`` (at most
``--size`` members, default τ = N / 2) and NSGA-II's knee set of the size of the default
rule's (``maximin``) consensus: the front members nearest the ideal point, in normalised units
over every objective, the obvious alternative a user would try.

    python benchmarks/quality/consensus_rules.py --out benchmarks/results/consensus

Writes ``OUT/rescore.json`` (every cell, every rule's shares and sizes) and ``OUT/table.md``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

# The cells the issue names: the 35 of revision 3 (``mppn``, fill rank, relaxation expire) and the
# peers table's (benchmarks/results/peers).
SOURCES = {"grid": "benchmarks/results/grid_paper/cells/*__mppn__*s*.json",
           "peers": "benchmarks/results/peers/cells/*.json"}
RULES = ("paper", "nash", "maximin", "knee")


def _cells():
    for source, pattern in SOURCES.items():
        for path in sorted(glob.glob(pattern)):
            with open(path, encoding="utf-8") as fh:
                doc = json.load(fh)
            if source == "grid" and doc.get("setting") not in ("recommended", "mlp_sbx_raw"):
                continue
            yield source, os.path.basename(path)[:-5], doc


def rescore(doc, size=None) -> dict:
    """Every rule's shares and size on one cell."""
    import jax
    import jax.numpy as jnp

    from mppn_jax.core import consensus

    low, high = np.asarray(doc["low"], np.float64), np.asarray(doc["high"], np.float64)
    partition = tuple(tuple(p) for p in doc["partition"])
    fit = np.asarray(doc["fitness"], np.float64)
    valid = np.asarray(doc["valid"], bool) & np.all(np.isfinite(fit), axis=1)
    front_f = np.asarray(doc["front_objectives"], np.float64).reshape(-1, fit.shape[1])
    # The stored front's rows in the population (each once, in population order).
    rows, used = [], set()
    for f in front_f:
        hit = [i for i in np.flatnonzero(np.all(fit == f, axis=1) & valid) if i not in used]
        rows.append(hit[0])
        used.add(hit[0])
    g = np.where(valid[:, None], (fit - low) / (high - low), 0.0).astype(np.float32)
    front = np.zeros(len(fit), bool)
    front[rows] = True
    ref = g[valid].max(axis=0)
    slacks = np.asarray(consensus.slack(jnp.asarray(g), jnp.asarray(ref), partition))
    n = len(fit)
    cap = int(size or max(1, round(n / 2)))
    out = {"front_size": int(front.sum()), "cap": cap}
    paper = np.zeros(n, bool)
    paper[np.asarray(rows, int)[np.asarray(doc.get("consensus_indices", []), int)]] = True
    chosen = {"paper": paper}
    bargain = jax.jit(consensus.bargain, static_argnums=(0, 4))
    for rule in ("nash", "maximin"):
        chosen[rule] = np.asarray(bargain(rule, jnp.asarray(g), jnp.asarray(front), jnp.asarray(slacks), partition,
                                          jnp.int32(cap)))
    ideal = g[front].max(axis=0)
    dist = np.where(front, np.linalg.norm(g - ideal, axis=1), np.inf)
    knee = np.zeros(n, bool)
    knee[np.argsort(dist, kind="stable")[:int(chosen["maximin"].sum())]] = True
    chosen["knee"] = knee & front
    for rule, mask in chosen.items():
        share = np.asarray(consensus.shares(jnp.asarray(g), jnp.asarray(mask), jnp.asarray(front), partition))
        out[rule] = {"size": int(mask.sum()), "share": share.tolist(), "min": float(share.min()),
                     "nash": float(np.prod(share))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/consensus")
    ap.add_argument("--size", type=int, default=None, help="the bargained rules' size bound (default N / 2)")
    args = ap.parse_args(argv)
    from mppn_jax.runner.checkpoint import atomic_write_json
    from mppn_jax.runner.runfiles import versions

    os.makedirs(args.out, exist_ok=True)
    cells = []
    for source, name, doc in _cells():
        r = rescore(doc, args.size)
        cells.append({"source": source, "cell": name, "env": doc["env"], "algorithm": doc["algorithm"],
                      "party_names": doc.get("party_names"), **r})
        print(name, {k: round(r[k]["min"], 3) for k in RULES}, flush=True)
    counts = {rule: {"cells": len(cells), "every_party_0.7": sum(c[rule]["min"] >= 0.7 for c in cells),
                     "empty": sum(c[rule]["size"] == 0 for c in cells),
                     "beats_knee_on_worse_share": sum(c[rule]["min"] > c["knee"]["min"] + 1e-9 for c in cells)}
              for rule in RULES}
    atomic_write_json(os.path.join(args.out, "rescore.json"), {"cells": cells, "counts": counts, "versions": versions()})
    lines = ["| cell | front | paper (size: shares) | nash | maximin | knee (maximin's size) |", "|---|---|---|---|---|---|"]
    for c in cells:
        cols = [f"{c[r]['size']}: {' / '.join(f'{s:.2f}' for s in c[r]['share'])}" for r in RULES]
        lines.append(f"| {c['cell']} | {c['front_size']} | " + " | ".join(cols) + " |")
    lines += ["", "| rule | cells | every party ≥ 0.7 | empty | worse share above the knee set's |", "|---|---|---|---|---|"]
    lines += [f"| {r} | {v['cells']} | {v['every_party_0.7']} | {v['empty']} | {v['beats_knee_on_worse_share']} |"
              for r, v in counts.items()]
    with open(os.path.join(args.out, "table.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines[-6:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
