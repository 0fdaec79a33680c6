"""Bitwise digests of a matrix of small runs, to check that a refactor changes no result.

``PYTHONPATH=. python benchmarks/engine/bitwise.py --out before.json`` in a checkout of the old code
(``PYTHONPATH=.`` makes that checkout's package the one imported), the same with
``--out after.json`` on the new, then ``python benchmarks/engine/bitwise.py --compare before.json
after.json`` (exit 1 when a digest differs). Each run goes through the public API,
``evolve(Config(...))``: every algorithm on MP-CargoRobot and ZDT1, MP-FTN, hard constraints,
SBX, Gaussian steps with observation normalisation, DTLZ2, MP-HalfCheetah on MuJoCo C (the
``"fast"`` solver preset pinned: the default before issue 16, so older checkouts' digests stay
comparable) and a 40-generation demo. Digests cover the population, fitness, front, consensus,
archive and every history entry. Run it once with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
too (``--runs cargo_mppn zdt1_mppn hc_mujoco demo_short``) for the 2-device path.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

RUNS = {}
for _alg in ["mppn", "mpnds", "nsga2", "cnsga2", "optmpnds", "optmpnds2"]:
    RUNS[f"cargo_{_alg}"] = dict(env="mp_cargorobot", algorithm=_alg, population_size=8, generations=6, horizon=10)
    RUNS[f"zdt1_{_alg}"] = dict(env="zdt1", algorithm=_alg, population_size=16, generations=25)
RUNS["ftn5"] = dict(env="mp_ftn", env_options={"depth": 5}, population_size=16, generations=10)
RUNS["cargo_hard"] = dict(env="mp_cargorobot", hard_constraints=True, population_size=8, generations=6, horizon=10)
RUNS["cargo_sbx"] = dict(env="mp_cargorobot", variation="sbx", population_size=8, generations=6, horizon=10)
RUNS["cargo_gauss_norm"] = dict(env="mp_cargorobot", variation="gaussian", obs_norm=True, population_size=8,
                                generations=6, horizon=10)
RUNS["dtlz2"] = dict(env="dtlz2", population_size=12, generations=15)
# The "fast" solver preset, the MuJoCo default when the earlier digests were taken (issue 16 made
# "faithful" the default): pinned, so digests of older checkouts stay comparable.
RUNS["hc_mujoco"] = dict(env="mp_halfcheetah", env_options={"backend": "mujoco", "solver_preset": "fast"},
                         population_size=8, generations=4, horizon=20)
RUNS["demo_short"] = dict(env="mp_cargorobot", population_size=64, generations=40)


def _sha(*arrays) -> str:
    return hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)).hexdigest()[:12]


def digest(result) -> dict:
    """Short hashes of everything a run returns, plus a few readable numbers."""
    out = {name: _sha(getattr(result, name)) for name in
           ["population", "fitness", "front_params", "front_objectives", "archive_objectives", "consensus_indices"]}
    out["history"] = _sha(*(result.history[k] for k in sorted(result.history)))
    f = result.final
    out.update(mphv=float(f["mphv"]), front=int(f["front_size"]), consensus=int(f["consensus_size"]),
               eps=f["epsilon"])
    return out


def compare(before: str, after: str) -> int:
    a, b = (json.load(open(p)) for p in (before, after))
    differ = [k for k in sorted(set(a) & set(b)) if a[k] != b[k]]
    for k in sorted(set(a) & set(b)):
        print(f"{k}: {'DIFFERS' if k in differ else 'same'}")
    print(json.dumps({"compared": len(set(a) & set(b)), "differ": differ}))
    return 1 if differ else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the digests here (JSON)")
    ap.add_argument("--runs", nargs="+", choices=sorted(RUNS), default=list(RUNS))
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    from mppn_jax import Config, evolve
    from mppn_jax.runner.checkpoint import emit_json

    doc = {}
    for name in args.runs:
        doc[name] = digest(evolve(Config(progress=False, checkpoint_every=0, **RUNS[name])))
        print(name, doc[name], file=sys.stderr, flush=True)
    emit_json(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
