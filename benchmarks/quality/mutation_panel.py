"""Mutation panel: each hand-picked bug, applied alone, must make at least one test fail.

The suite is trimmed for time now and then (docs/performance.md, "Test-suite time"); this panel
is the check that a trim kept the suite's power to catch a bug. Each mutation below breaks one
rule of the method that a test is meant to hold: applied to a copy of the tree, alone, the
tests named beside it (or ``--all`` the whole suite) must fail. The unmutated copy must pass
the same selection first, so that a failure means the mutation was caught.

    python benchmarks/quality/mutation_panel.py                 # every mutation, its own test files
    python benchmarks/quality/mutation_panel.py --only de_forced_gene --all
    python benchmarks/quality/mutation_panel.py --tree /path/to/other/checkout --out panel.json

Prints one JSON object: per mutation, whether it was caught, the first failing test and the
seconds the selection ran. Exit status 1 when a mutation survives.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, NamedTuple, Tuple

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Mutation(NamedTuple):
    name: str
    what: str
    path: str
    old: str  # must occur exactly once in path
    new: str
    tests: Tuple[str, ...]  # the files whose tests should catch it (``--all``: the whole suite)


MUTATIONS = (
    Mutation("negotiation_prev_hv", "the ε update keeps the old party HVs instead of the new ones",
             "mppn_jax/core/negotiation.py", "state.replace(epsilon=new_eps, prev_hv=hv,",
             "state.replace(epsilon=new_eps, prev_hv=state.prev_hv,",
             ("tests/test_operators.py", "tests/test_negotiation_runs.py")),
    Mutation("selection_invalid_last", "selection drops its first key: invalid members may survive",
             "mppn_jax/core/selection.py", "(~valid).astype(jnp.int32)))", "jnp.zeros_like(idx)))",
             ("tests/test_operators.py", "tests/test_evolve.py")),
    Mutation("rollout_alive_times_reward", "the return sums alive * reward, so a NaN after termination leaks in",
             "mppn_jax/rl/rollout.py", "total = total + jnp.where(alive > 0, state.reward, 0.0)",
             "total = total + alive * state.reward",
             ("tests/test_rollout_termination.py",)),
    Mutation("rollout_no_alive_mask", "the return sums rewards after termination",
             "mppn_jax/rl/rollout.py", "total = total + jnp.where(alive > 0, state.reward, 0.0)",
             "total = total + state.reward",
             ("tests/test_rollout_termination.py",)),
    Mutation("selection_duplicate_rule", "selection drops its duplicate key: copies compete as equals",
             "mppn_jax/core/selection.py", "duplicate.astype(jnp.int32),", "jnp.zeros_like(idx),",
             ("tests/test_operators.py", "tests/test_duplicate_tolerance.py")),
    Mutation("crowding_boundary_zero", "a stratum's boundary members get crowding 0 instead of +inf",
             "mppn_jax/core/sorting.py", "d_sorted = jnp.where(first | last, jnp.inf, interior)",
             "d_sorted = jnp.where(first | last, 0.0, interior)",
             ("tests/test_operators.py",)),
    Mutation("de_forced_gene", "binomial crossover without the forced gene j_rand",
             "mppn_jax/variation/de.py", "return take | forced", "return take",
             ("tests/test_operators.py",)),
    Mutation("acceptance_direction", "acceptance tests g <= ref - ε instead of g >= ref - ε",
             "mppn_jax/core/negotiation.py", "ok = g[:, None, :] >= threshold[None, :, :]",
             "ok = g[:, None, :] <= threshold[None, :, :]",
             ("tests/test_operators.py", "tests/test_negotiation_runs.py")),
    Mutation("relaxation_never_expires", "relaxation \"expire\" counts every remembered relaxation, however old",
             "mppn_jax/core/negotiation.py", "young = (age < relax_window)[:, None]", "young = (age >= 0)[:, None]",
             ("tests/test_relaxation.py", "tests/test_negotiation_runs.py")),
    Mutation("relaxation_window_off_by_one", "a relaxation lasts W + 1 generations instead of W",
             "mppn_jax/core/negotiation.py", "young = (age < relax_window)[:, None]", "young = (age <= relax_window)[:, None]",
             ("tests/test_relaxation.py", "tests/test_negotiation_runs.py")),
    Mutation("relaxation_no_take_back", "rule 1 shrinks past a relaxation in force instead of taking it back",
             "mppn_jax/core/negotiation.py", "ring = jnp.where(large, ring & ~take_back,", "ring = jnp.where(large, ring,",
             ("tests/test_relaxation.py",)),
)


def copy_tree(src: str, dst: str) -> None:
    """The checkout's tracked and untracked-but-not-ignored files (no .venv, no caches)."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=src,
                           check=True, capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        if not os.path.isfile(os.path.join(src, rel)):
            continue  # deleted in the work tree
        os.makedirs(os.path.dirname(os.path.join(dst, rel)) or dst, exist_ok=True)
        shutil.copy2(os.path.join(src, rel), os.path.join(dst, rel))


def apply(tree: str, m: Mutation) -> None:
    path = os.path.join(tree, m.path)
    text = open(path).read()
    count = text.count(m.old)
    if count != 1:
        raise SystemExit(f"mutation {m.name}: {m.old!r} occurs {count} times in {m.path} (expected once); "
                         f"the panel must be updated with the code")
    open(path, "w").write(text.replace(m.old, m.new))


def run_tests(tree: str, tests: List[str], timeout: float) -> Dict:
    env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts=", *tests]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
        out, rc = p.stdout + p.stderr, p.returncode
    except subprocess.TimeoutExpired as e:
        out, rc = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), "timeout"
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    return {"rc": rc, "first_failure": failed[0] if failed else None, "seconds": round(time.perf_counter() - t0, 1),
            "tail": out[-1500:] if rc not in (0, 1) else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=ROOT, help="the checkout to mutate (default: this one); it is copied first")
    ap.add_argument("--only", action="append", choices=[m.name for m in MUTATIONS], help="run just these")
    ap.add_argument("--all", action="store_true", help="run the whole suite for each mutation, not its own files")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per pytest run")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]

    report = {"tree": os.path.abspath(args.tree), "commit": subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=args.tree, capture_output=True, text=True).stdout.strip(), "mutations": {}}
    with tempfile.TemporaryDirectory(prefix="mppn-mutation-") as tmp:
        clean = os.path.join(tmp, "clean")
        copy_tree(args.tree, clean)
        selections = sorted({t for m in chosen for t in (("tests",) if args.all else m.tests)})
        base = run_tests(clean, selections, args.timeout)
        report["unmutated"] = {"tests": selections, **base}
        if base["rc"] != 0:
            print(json.dumps(report, indent=1))
            print("the unmutated tree fails its own selection; fix that first", file=sys.stderr)
            return 2
        for m in chosen:
            tree = os.path.join(tmp, m.name)
            shutil.copytree(clean, tree)
            apply(tree, m)
            res = run_tests(tree, ["tests"] if args.all else list(m.tests), args.timeout)
            res["caught"] = res["rc"] == 1 and res["first_failure"] is not None
            report["mutations"][m.name] = {"what": m.what, "file": m.path, **res}
            print(f"{m.name}: {'caught by ' + str(res['first_failure']) if res['caught'] else 'SURVIVED'} "
                  f"({res['seconds']} s)", file=sys.stderr)
            shutil.rmtree(tree, ignore_errors=True)
    report["survived"] = [k for k, v in report["mutations"].items() if not v["caught"]]
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 1 if report["survived"] else 0


if __name__ == "__main__":
    sys.exit(main())
