"""``mppn``'s relaxation rules and references side by side (SPEC revision 3 §2-§3; docs/method.md
§2-§3, D2 and D19): per variant and seed, the front's final MPHV, its best over the run and their ratio
(issue 28's "no decay" target: final ≥ 0.97 × best), the consensus' size, MPHV and each party's
HV of the consensus over its HV of the front (the "consensus worth its name" target: ≥ 0.7), the
final ε, the largest ε over the run and the share of generations any party's ε sat at ε_max.

    python benchmarks/quality/relaxation.py                                    # the demo (MP-CargoRobot, N 64, G 300)
    python benchmarks/quality/relaxation.py --env mp_ftn --env-option depth=7 --seeds 0 1 2
    python benchmarks/quality/relaxation.py --env mp_halfcheetah --generations 50 --horizon 1000 --seeds 0 1
    python benchmarks/quality/relaxation.py --variants ratchet expire:5 expire:20 ceiling expire/initial

A variant is ``RULE[:W][/REFERENCE]``: ``expire:5`` is ``relaxation="expire", relax_window=5``;
``/initial`` adds ``reference="initial"``. A short budget for choosing the rule, not the
paper-budget grid (``experiments.py``). Prints one JSON object (``--out`` also writes it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from mppn_jax import Config, evolve  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fill_keys import base_fields, emit, run_record  # noqa: E402

DEFAULT_VARIANTS = ("ratchet", "ceiling", "expire:5", "expire:10", "expire:20", "expire:10/initial", "ratchet/initial")


def variant_fields(variant: str) -> dict:
    """``"expire:10/initial"`` -> the Config fields it sets."""
    rule, _, reference = variant.partition("/")
    rule, _, window = rule.partition(":")
    fields = {"relaxation": rule}
    if window:
        fields["relax_window"] = int(window)
    if reference:
        fields["reference"] = reference
    return fields


def one(fields: dict, variant: str, seed: int) -> dict:
    cfg = Config(**{**fields, **variant_fields(variant), "seed": seed, "progress": False})
    r = evolve(cfg)
    h = r.history
    eps = np.asarray(h["epsilon"], np.float64)  # (G, K)
    eps_max = np.broadcast_to(np.asarray(cfg.epsilon_max, np.float64), eps.shape[1:])
    hv_front = np.asarray(r.final["hv"], np.float64)
    hv_cons = np.asarray(r.final["consensus_hv"], np.float64)
    ratio = np.where(hv_front > 0, hv_cons / np.where(hv_front > 0, hv_front, 1), 1.0)
    return {"variant": variant, "seed": seed, **run_record(r), "consensus_over_front_hv": ratio.tolist(),
            "max_epsilon": eps.max(axis=0).tolist(),
            "share_at_epsilon_max": float(np.mean(np.any(eps >= eps_max - 1e-6, axis=1))),
            "mean_joint_size": float(np.mean(np.asarray(h["joint_size"], np.float64)))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--env", help="instead of the demo's env (its other fields stay)")
    ap.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--generations", type=int)
    ap.add_argument("--population-size", type=int)
    ap.add_argument("--horizon", type=int)
    ap.add_argument("--config", help="a JSON file of Config fields (default: the demo's)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    fields = base_fields(args.config)
    if args.env:
        fields["env"] = args.env
    if args.env_option:
        fields["env_options"] = {k: json.loads(v) if v.replace(".", "", 1).isdigit() else v
                                 for k, v in (o.split("=", 1) for o in args.env_option)}
    for name in ("generations", "population_size", "horizon"):
        if getattr(args, name) is not None:
            fields[name] = getattr(args, name)
    for v in args.variants:
        Config(**{**fields, **variant_fields(v)}).validate_fields()  # a bad variant fails before any run
    cells = []
    for variant in args.variants:
        for seed in args.seeds:
            cells.append(one(fields, variant, seed))
            print(json.dumps(cells[-1]), file=sys.stderr, flush=True)
    summary = {}
    for variant in args.variants:
        mine = [c for c in cells if c["variant"] == variant]
        final = [c["final_mphv"] for c in mine]
        summary[variant] = {
            "final_mphv_mean": statistics.mean(final), "final_mphv_std": statistics.pstdev(final),
            "min_final_over_best": min(c["final_over_best"] for c in mine),
            "consensus_mphv_mean": statistics.mean(c["consensus_mphv"] for c in mine),
            "min_consensus_size": min(c["consensus_size"] for c in mine),
            "min_consensus_over_front_hv": min(min(c["consensus_over_front_hv"]) for c in mine),
            "mean_share_at_epsilon_max": statistics.mean(c["share_at_epsilon_max"] for c in mine),
        }
    return emit({"config": dict(fields), "seeds": args.seeds, "summary": summary, "cells": cells,
                 "versions": versions()}, args.out)


if __name__ == "__main__":
    main()
