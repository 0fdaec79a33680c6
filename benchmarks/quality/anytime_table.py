"""The anytime grid's table and figure (``python benchmarks/quality/anytime.py table``): each method's
re-scored values at every matched budget, mean over its seeds (``OUT/table.md``,
``OUT/table.json``), and the in-run curves against env steps and wall seconds
(``OUT/curves.png``).
"""

from __future__ import annotations

import json
import os

import numpy as np


def _cells(out):
    folder = os.path.join(out, "cells")
    for f in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        with open(os.path.join(folder, f)) as fh:
            yield json.load(fh)


def _label(steps: int) -> str:
    return f"{steps / 1e3:g} k" if steps < 1e6 else f"{steps / 1e6:.3g} M"


def table(args, budgets, methods) -> int:
    """The table and figure of the cells in ``args.out`` at ``budgets`` (env steps), rows in
    the order of ``methods`` (names; anytime.py's engine methods, then its peers)."""
    from mppn_jax.runner.checkpoint import atomic_write_json

    cells = list(_cells(args.out))
    envs_ = sorted({c["env"] for c in cells})
    order = list(methods)  # every method's colour, whichever have cells
    methods = [m for m in order if any(c["method"] == m for c in cells)]
    rows, out = [], {"budgets": list(budgets), "cells": len(cells), "rows": []}
    for env in envs_:
        for m in methods:
            mine = [c for c in cells if c["env"] == env and c["method"] == m]
            if not mine:
                continue
            row = {"env": env, "method": m, "seeds": sorted(c["seed"] for c in mine), "at": {}}
            for b in budgets:
                got = [c["budgets"][str(b)] for c in mine if str(b) in c["budgets"]]
                if got:  # the seeds that reached the budget (the table marks fewer than the row's)
                    row["at"][str(b)] = {k: float(np.mean([x[k] for x in got])) for k in ("mphv", "best_speed",
                                                                                       "consensus_share_min")}
                    row["at"][str(b)]["mphv_std"] = float(np.std([x["mphv"] for x in got]))
                    row["at"][str(b)]["n"] = len(got)
                    row["at"][str(b)]["per_seed"] = {str(c["seed"]): {k: c["budgets"][str(b)][k] for k in (
                        "mphv", "best_speed", "consensus_share_min")} for c in mine if str(b) in c["budgets"]}
            out["rows"].append(row)
            cols = []
            for b in budgets:
                v = row["at"].get(str(b))
                n = "" if v is None or v["n"] == len(mine) else f" (n={v['n']})"
                cols.append("" if v is None else f"{v['mphv']:.3f} ± {v['mphv_std']:.3f} / {v['best_speed']:.2f} / "
                                                 f"{v['consensus_share_min']:.2f}{n}")
            rows.append(f"| {env} | {m} | {len(mine)} | " + " | ".join(cols) + " |")
    head = ("| env | method | seeds | " + " | ".join(_label(b) for b in budgets) + " |\n|---|---|---|"
            + "---|" * len(budgets))
    text = ("MPHV ± its std / front's best forward speed (m/s) / worse party's consensus share, mean over seeds, each "
            "population re-evaluated on 5 fresh episodes; blank: no seed's run reached that budget (or its initial "
            "population alone cost more); (n=k): k of the row's seeds reached it.\n\n"
            + head + "\n" + "\n".join(rows) + "\n")
    with open(os.path.join(args.out, "table.md"), "w") as fh:
        fh.write(text)
    atomic_write_json(os.path.join(args.out, "table.json"), out)
    print(text)
    _plot(cells, envs_, methods, order, os.path.join(args.out, "curves.png"))
    return 0


def _plot(cells, envs_, methods, order, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    colours = dict(zip(order, ("tab:blue", "tab:orange", "tab:green", "tab:red",
                                                          "tab:purple", "tab:brown")))
    fig, axes = plt.subplots(len(envs_), 4, figsize=(16, 3.6 * len(envs_)), squeeze=False)
    for i, env in enumerate(envs_):
        for c in (c for c in cells if c["env"] == env):
            cv = c["curve"]
            x, wall = np.asarray(cv["env_steps"][1:], float), np.asarray(cv["wall_s"][1:], float)
            for j, (key, xs) in enumerate((("mphv", x), ("best_speed", x), ("mphv", wall), ("best_speed", wall))):
                ax = axes[i, j]
                ax.plot(xs, cv[key][1:], color=colours[c["method"]], alpha=0.8, lw=1,
                        label=c["method"] if c["seed"] == 0 else None)
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # a decade or less: no crowded labels
                ax.set_xlabel("env steps" if j < 2 else "wall seconds of the cell (beside other jobs)")
                ax.set_ylabel({"mphv": "front MPHV (in run; peers re-scored)",
                               "best_speed": "best forward speed (m/s)"}[key])
                ax.set_title(env)
        axes[i, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
