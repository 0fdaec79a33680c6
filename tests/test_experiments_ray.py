"""``experiments.py run --ray`` on a local ``ray.init(num_cpus=2)``: the cells are the serial
runner's, bit for bit (the oracle is a serial run of the same grid in this process, on two JAX
devices, against one device per Ray task); finished cells are skipped; a cell that fails once
(its worker dies) is retried and finishes, one that always raises is reported while the others
finish, and no half-written file is left behind."""

from __future__ import annotations

import contextlib
import faulthandler
import io
import json
import os
import re
import sys
import time
import uuid

import numpy as np
import pytest

# Ray's switch for single-machine use (read when ray is imported): its servers then listen on
# 127.0.0.1 only. Checked after ray.init below.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
import ray  # noqa: E402

# Child processes end to end: runs in CI; `-m "not slow"` skips it locally (docs/performance.md).
pytestmark = pytest.mark.slow

GRID = ["run", "--preset", "smoke", "--envs", "mp_cargorobot", "--algorithms", "mppn"]
# What may differ between two runs of one cell: timings, the machine's record, and XLA's FLOP
# count of the compiled step, which counts the program as split over the run's devices.
UNSCORED = {"compile_s", "run_s", "wall_s", "versions", "flops_per_run"}


@pytest.fixture(scope="module")
def experiments(load_benchmark):
    return load_benchmark("experiments")


@pytest.fixture(scope="module")
def local_ray():
    faulthandler.dump_traceback_later(540, exit=True)  # never hang CI (Ray's processes die with us)
    try:
        # address="local": our own Ray, even where another cluster left /tmp/ray/ray_current_cluster.
        ctx = ray.init(address="local", num_cpus=2, include_dashboard=False)
        assert ctx.address_info["node_ip_address"] == "127.0.0.1"
        yield ctx
    finally:
        ray.shutdown()
        faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def serial(experiments, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("serial"))
    experiments.main(GRID + ["--seeds", "0", "1", "--out", out])
    return out


@pytest.fixture(scope="module")
def on_ray(experiments, local_ray, tmp_path_factory):
    """The grid plus a cell s2 on Ray, one task per CPU; s1's first attempt kills its worker
    (as a crash in MuJoCo C would), every attempt of s2 raises. Returns ``(out, exit status,
    log, attempts per cell)``."""
    out = str(tmp_path_factory.mktemp("ray"))
    marks = str(tmp_path_factory.mktemp("attempts"))
    real = experiments.compute_cell

    def flaky(job, threads):  # runs in a Ray worker (pickled by value, with ``real``)
        mark = os.path.join(marks, f"{job.name}.{uuid.uuid4().hex}")
        with open(mark, "w") as f:
            f.write(repr(time.time()))  # when the attempt began, and (below) ended, on the worker
        attempt = sum(f.startswith(job.name + ".") for f in os.listdir(marks))
        if job.name.endswith("__s1") and attempt == 1:
            os._exit(3)
        if job.name.endswith("__s2"):
            raise RuntimeError("injected: s2 always fails")
        assert threads == 1
        try:
            return real(job, threads)
        finally:
            with open(mark, "a") as f:
                f.write(" " + repr(time.time()))

    log = io.StringIO()  # capsys is function-scoped: the module's fixture captures by hand
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(log):
        mp.setattr(experiments, "compute_cell", flaky)
        with pytest.raises(SystemExit) as exit_info:
            experiments.main(GRID + ["--seeds", "0", "1", "2", "--out", out, "--ray", "--cpus-per-cell", "1"])
    attempts, spans = {}, []
    for f in os.listdir(marks):
        name = f.rsplit(".", 1)[0]
        attempts[name] = attempts.get(name, 0) + 1
        times = [float(t) for t in open(os.path.join(marks, f)).read().split()]
        spans.append((times[0], times[-1]))  # a crashed or raising attempt ends where it began
    return out, exit_info.value.code, log.getvalue(), attempts, spans


def test_ray_cells_equal_the_serial_runners(on_ray, serial):  # Ray starts before JAX runs here
    out, *_ = on_ray
    for seed in (0, 1):
        name = f"mp_cargorobot__mppn__s{seed}"
        a = json.load(open(os.path.join(serial, "cells", name + ".json")))
        b = json.load(open(os.path.join(out, "cells", name + ".json")))
        assert set(a) == set(b)
        assert {k: a[k] for k in a if k not in UNSCORED} == {k: b[k] for k in b if k not in UNSCORED}, name
        assert a["versions"]["devices"].count("CpuDevice") >= 2 and b["versions"]["devices"].count("CpuDevice") == 1
        na, nb = np.load(os.path.join(serial, "cells", name + ".npz")), np.load(os.path.join(out, "cells", name + ".npz"))
        assert sorted(na.files) == sorted(nb.files)
        for k in na.files:
            np.testing.assert_array_equal(na[k], nb[k], err_msg=f"{name}: {k}")


def test_a_failed_cell_is_retried_once_then_reported_and_the_rest_finish(on_ray):
    out, code, log, attempts, spans = on_ray
    assert code == 1
    assert attempts == {f"mp_cargorobot__mppn__s{s}": n for s, n in ((0, 1), (1, 2), (2, 2))}
    assert "retrying mp_cargorobot__mppn__s1 after WorkerCrashedError: The worker died unexpectedly" in log
    assert "retrying mp_cargorobot__mppn__s2 after RuntimeError: injected: s2 always fails" in log
    assert "FAILED mp_cargorobot__mppn__s2: RuntimeError: injected: s2 always fails" in log
    # Nothing half-written: the finished cells' files, and no file (temporary or not) of s2.
    assert sorted(os.listdir(os.path.join(out, "cells"))) == sorted(
        f"mp_cargorobot__mppn__s{s}.{ext}" for s in (0, 1) for ext in ("json", "npz"))
    record = json.load(open(os.path.join(out, "failed", "mp_cargorobot__mppn__s2.json")))
    assert record["cell"] == "mp_cargorobot__mppn__s2" and record["attempts"] == 2
    assert record["error"] == "RuntimeError: injected: s2 always fails"
    assert os.listdir(os.path.join(out, "failed")) == ["mp_cargorobot__mppn__s2.json"]
    # Never more attempts at once, by the workers' own clocks, than the 2 CPUs hold (one each).
    assert len(spans) == 5
    assert max(sum(b <= t < e for b, e in spans) for t, _ in spans) <= 2
    # Progress: one line per change. (Its running count may include, for a moment, a cell that
    # has just ended: the driver learns of an end after Ray has handed the CPUs on.)
    counts = [tuple(map(int, m)) for m in re.findall(r"\| (\d+) done, (\d+) running, (\d+) queued, (\d+) failed", log)]
    assert counts[-1] == (2, 0, 0, 1)
    assert all(sum(c) == 3 for c in counts)  # every cell counted once in every line
    assert sum("started mp_cargorobot__mppn__s" in line for line in log.splitlines()) <= 5  # 3 cells, 2 retries


def test_a_second_run_skips_the_finished_cells(experiments, on_ray, capsys):
    out, *_ = on_ray
    cells = os.path.join(out, "cells")
    before = {f: os.stat(os.path.join(cells, f)).st_mtime_ns for f in os.listdir(cells)}
    capsys.readouterr()
    experiments.main(GRID + ["--seeds", "0", "1", "--out", out, "--ray", "--cpus-per-cell", "1"])  # exit 0
    text = capsys.readouterr().out
    assert text.count("skip ") == 2 and "started" not in text
    assert before == {f: os.stat(os.path.join(cells, f)).st_mtime_ns for f in os.listdir(cells)}


def test_bad_cpus_per_cell_and_missing_ray_are_one_line_errors(experiments, local_ray, tmp_path, capsys, monkeypatch):
    argv = GRID + ["--seeds", "9", "--out", str(tmp_path), "--ray"]
    with pytest.raises(SystemExit) as e:
        experiments.main(argv + ["--cpus-per-cell", "3"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.startswith("error: --cpus-per-cell: got 3; allowed: 1 to 2") and "\n" not in err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(SystemExit) as e:
        experiments.main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err == 'error: --ray: needs Ray, the cluster extra: pip install -e ".[cluster]"'
    assert not os.listdir(os.path.join(tmp_path, "cells"))
