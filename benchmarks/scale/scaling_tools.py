"""The scaling benchmarks' shared helpers (``scaling.py``, ``scaling_ray.py``,
``scaling_projection.py``): the children a part runs, each a fresh process in the repository
root, and what is read from a compiled step (its all-gathers) and a profiler trace (the share of
collective ops).
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
import socket
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")
DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "u16": 2, "f32": 4, "s32": 4,
               "u32": 4, "f64": 8, "s64": 8, "u64": 8}
# A child: ``python -c CHILD SPEC`` in the repository root, running ``spec["fn"]`` of the module
# ``spec["module"]`` (default ``scaling``) of this folder; the distributed set-up comes first,
# before anything starts JAX.
CHILD = r"""
import json, sys
spec = json.loads(sys.argv[1])
from mppn_jax.runner import distributed
if spec.get("processes", 1) > 1:
    distributed.initialize(spec["coordinator"], spec["processes"], spec["rank"], initialization_timeout_s=300)
sys.path.insert(0, "benchmarks/scale")
import importlib
module = importlib.import_module(spec.get("module", "scaling"))
print("RESULT " + json.dumps(getattr(module, spec["fn"])(spec)), flush=True)
"""


def all_gathers(hlo: str):
    """The all-gathers of a compiled module's HLO text: ``[{"op", "shape", "bytes"}]`` (bytes of
    the gathered result, tuple elements summed)."""
    found = []
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?(\S+) = (.*?) all-gather(?:-start)?\(", line)
        if not m:
            continue
        shapes = re.findall(r"\b([a-z]+\d*)\[([\d,]*)\]", m.group(2))
        size = sum(DTYPE_BYTES.get(t, 4) * _prod(d) for t, d in shapes)
        found.append({"op": m.group(1), "shape": m.group(2).split("{")[0] if "(" not in m.group(2) else m.group(2),
                      "bytes": size})
    return found


def _prod(dims: str) -> int:
    n = 1
    for d in filter(None, dims.split(",")):
        n *= int(d)
    return n


def collective_share(trace_dir: str, wall_s: float, local_devices: int):
    """From a ``jax.profiler`` trace (perfetto JSON) of one call lasting ``wall_s``: the seconds in
    collective thunks per local device, their share of ``wall_s``, and the ops seen."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        return {"error": f"no perfetto_trace.json.gz under {trace_dir}"}
    with gzip.open(files[-1]) as fh:
        doc = json.load(fh)
    events = doc["traceEvents"] if isinstance(doc, dict) else doc
    spent, calls = collections.Counter(), collections.Counter()
    for e in events:
        kind = str(e.get("name", "")).split(".")[0]
        if e.get("ph") == "X" and kind in COLLECTIVES:
            spent[kind] += float(e.get("dur", 0)) / 1e6
            calls[kind] += 1
    per_device = sum(spent.values()) / max(1, local_devices)
    return {"collective_s_per_device": per_device, "share_of_step": per_device / wall_s if wall_s > 0 else None,
            "seconds_by_op": dict(spent), "calls_by_op": dict(calls), "wall_s": wall_s}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(specs, devices: int, timeout: float):
    """Run one child per spec at once (``devices`` CPU devices each); their RESULT dicts, in order."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPPN_JAX_CPU_DEVICES")}
    env["MPPN_JAX_CPU_DEVICES"] = str(devices)
    procs = []
    try:
        for spec in specs:
            procs.append(subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(spec)], cwd=ROOT, env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        results = []
        for p in procs:
            out, err = p.communicate(timeout=timeout)
            if p.returncode != 0:
                raise SystemExit(f"child failed (exit {p.returncode}):\n{err[-3000:]}")
            line = [x for x in out.splitlines() if x.startswith("RESULT ")][-1]
            results.append(json.loads(line[len("RESULT "):]))
        return results
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
