"""``mppn``'s fill keys side by side on one config (SPEC revision 3 §4; docs/method.md §4): the
front's final MPHV, its best over the run and their ratio (the "no decay" target of issue 28:
final ≥ 0.97 × best), the consensus' size and MPHV and the final ε, per key and seed.

    python benchmarks/quality/fill_keys.py                                   # the demo (MP-CargoRobot, N 64, G 300)
    python benchmarks/quality/fill_keys.py --seeds 0 1 2 --fills rank level_sum
    python benchmarks/quality/fill_keys.py --relaxation ratchet --out benchmarks/results/fill_keys_demo.json
    python benchmarks/quality/fill_keys.py --config run.json                 # any Config fields (JSON) instead of the demo

A short budget for choosing between keys, not the paper-budget grid (``experiments.py``).
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from mppn_jax import Config, algorithms, evolve  # noqa: E402
from mppn_jax.cli import DEMO  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402


def run_record(r) -> dict:
    """What both short-budget benchmarks (this one, relaxation.py) report of a run: the front's
    final and best MPHV over the run (``final``'s peak fields), sizes, the consensus, the final ε."""
    f = r.final
    return {"final_mphv": float(r.history["mphv"][-1]), "best_mphv": f["mphv_peak"],
            "best_generation": f["mphv_peak_generation"], "final_over_best": f["mphv_final_over_peak"],
            "front_size": int(f["front_size"]), "consensus_size": int(len(r.consensus_indices)),
            "consensus_mphv": float(f["consensus_mphv"]),
            "final_epsilon": [float(x) for x in np.asarray(r.history["epsilon"])[-1]]}


def emit(doc: dict, out) -> dict:
    """Print ``doc`` as JSON and, with ``out``, write it there too."""
    text = json.dumps(doc, indent=1)
    print(text)
    if out:
        with open(out, "w") as fh:
            fh.write(text + "\n")
    return doc


def one(fields: dict, fill: str, seed: int) -> dict:
    r = evolve(Config(**{**fields, "seed": seed, "fill": fill, "progress": False}))  # fields may set relaxation
    return {"fill": fill, "seed": seed, **run_record(r)}


def base_fields(config_path) -> dict:
    """The Config fields a run starts from: the JSON file ``config_path``, else the demo's."""
    if not config_path:
        return dict(DEMO)
    with open(config_path) as fh:
        return json.load(fh)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fills", nargs="+", choices=algorithms.FILLS, default=list(algorithms.FILLS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--config", help="a JSON file of Config fields (default: the demo's)")
    ap.add_argument("--relaxation", help="Config.relaxation (default: the config's; docs/results.md §7 ran ratchet)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    fields = base_fields(args.config)
    if args.relaxation:
        fields["relaxation"] = args.relaxation
    cells = [one(fields, fill, seed) for fill in args.fills for seed in args.seeds]
    summary = {}
    for fill in args.fills:
        mine = [c for c in cells if c["fill"] == fill]
        final = [c["final_mphv"] for c in mine]
        summary[fill] = {"final_mphv_mean": statistics.mean(final),
                         "final_mphv_std": statistics.pstdev(final),
                         "min_final_over_best": min(c["final_over_best"] for c in mine)}
    return emit({"config": dict(fields), "seeds": args.seeds, "summary": summary, "cells": cells,
                 "versions": versions()}, args.out)


if __name__ == "__main__":
    main()
