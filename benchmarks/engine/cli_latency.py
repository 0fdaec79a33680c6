"""Start-up latency of the command line: ``python -m mppn_jax --version`` and a bad value's
one-line error (``run --population-size 2``), each in a fresh interpreter, against the bare
interpreter (``python -c pass``) and ``import jax`` in the same repetition (the machine is
noisy: the figures are wall seconds and ratios to those references). The import cache is warmed
by one untimed round first. Issue 43's budget: each under 1 s.

    python benchmarks/engine/cli_latency.py --reps 5
    python benchmarks/engine/cli_latency.py --reps 5 --out benchmarks/results/cli_latency.json
    git worktree add /tmp/before bdef853   # the commit before issue 43's declarations
    python benchmarks/engine/cli_latency.py --reps 7 --against /tmp/before --out benchmarks/results/cli_latency.json

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
COMMANDS = {
    "python": [sys.executable, "-c", "pass"],
    "import_jax": [sys.executable, "-c", "import jax"],
    "version": [sys.executable, "-m", "mppn_jax", "--version"],
    "bad_value": [sys.executable, "-m", "mppn_jax", "run", "--env", "dtlz2", "--population-size", "2", "--out", "x"],
    "import_fields": [sys.executable, "-c", "import mppn_jax.fields"],
}
EXPECTED = {"bad_value": 2}


def timed(cmd, cwd=ROOT) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    name = next(k for k, v in COMMANDS.items() if v == cmd)
    if p.returncode != EXPECTED.get(name, 0):
        raise SystemExit(f"{name} exited {p.returncode}:\n{p.stderr[-2000:]}")
    return wall


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--out", help="also write the JSON here")
    parser.add_argument("--against", metavar="DIR",
                        help="another checkout (e.g. a git worktree of an earlier commit): its --version and "
                             "bad value timed in the same repetitions (python -m runs the package in the cwd)")
    args = parser.parse_args(argv)
    against = {f"{k}@against": COMMANDS[k] for k in ("version", "bad_value")} if args.against else {}
    for cmd in COMMANDS.values():  # warm the import cache (.pyc files, the OS's file cache)
        timed(cmd)
    for cmd in against.values():
        timed(cmd, args.against)
    walls = {k: [] for k in [*COMMANDS, *against]}
    for _ in range(args.reps):
        for k, cmd in COMMANDS.items():
            walls[k].append(timed(cmd))
        for k, cmd in against.items():
            walls[k].append(timed(cmd, args.against))
    import jax
    import mujoco

    med = {k: statistics.median(v) for k, v in walls.items()}
    doc = {
        "median_s": med,
        "walls_s": walls,
        "ratio_to_import_jax": {k: med[k] / med["import_jax"] for k in ("version", "bad_value")},
        "ratio_to_against": {k: med[k] / med[f"{k}@against"] for k in ("version", "bad_value")} if against else None,
        "against": args.against,
        "under_1s": {k: med[k] < 1.0 for k in ("version", "bad_value")},
        "versions": {"python": sys.version.split()[0], "jax": jax.__version__, "mujoco": mujoco.__version__},
        "reps": args.reps,
    }
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    return doc


if __name__ == "__main__":
    main()
