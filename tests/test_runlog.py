"""The live run log (issue 16 item 9): ``history.csv`` as the run goes, TensorBoard scalars.

- Every CSV cell equals ``Result.history`` (the arrays ``results.json`` is written from), per
  party column, as float32 read back from its text.
- Rows appear while the run goes: after the first chunk the file already holds them.
- A resumed run's file is the uninterrupted run's, rows the killed process wrote after its last
  checkpoint dropped.
- The TensorBoard event files, read back with a TFRecord parser written here, carry the same
  scalars at the same steps.
"""

from __future__ import annotations

import csv
import glob
import os
import struct

import numpy as np
import pytest

from mppn_jax import Config, ConfigError, evolve, zdt1
from mppn_jax.runner import runlog
from mppn_jax import CompileCache

BASE = dict(env="zdt1", population_size=8, archive_size=16, progress=False, seed=5)
G = 9


@pytest.fixture(scope="module")
def problem():
    return zdt1(num_params=4)


@pytest.fixture(scope="module")
def cache():
    return CompileCache()


@pytest.fixture(scope="module")
def full(problem, cache, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("full"))
    result = evolve(Config(**BASE, generations=G, tensorboard=True), problem=problem, out_dir=out, cache=cache)
    return out, result


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def expected_columns(result):
    """Column -> per-generation values, built from ``Result.history`` directly."""
    parties = list(result.problem.party_names)
    cols = {}
    for k, v in result.history.items():
        v = np.asarray(v)
        if v.ndim == 1:
            cols[k] = v
        else:
            names = parties if v.shape[1] == len(parties) else [str(i) for i in range(v.shape[1])]
            for i, n in enumerate(names):
                cols[f"{k}_{n}"] = v[:, i]
    return cols


def test_history_csv_equals_the_result_history(full):
    out, result = full
    header, rows = read_csv(os.path.join(out, "history.csv"))
    assert header[0] == "generation" and header[1] == "mphv"
    assert [int(r[0]) for r in rows] == list(range(1, G + 1))
    want = expected_columns(result)
    assert set(header[1:]) == set(want)
    assert "epsilon_" + result.problem.party_names[0] in header
    for j, name in enumerate(header[1:], start=1):
        got = np.array([float(r[j]) for r in rows])
        exp = np.asarray(want[name])
        if np.issubdtype(exp.dtype, np.floating):
            np.testing.assert_array_equal(got.astype(exp.dtype), exp, err_msg=name)
        else:
            np.testing.assert_array_equal(got, exp, err_msg=name)


def test_rows_are_written_while_the_run_goes(problem, cache, tmp_path, monkeypatch):
    seen = []
    original = runlog.RunLog.append

    def spy(self, rows):
        original(self, rows)
        with open(self.path) as f:
            seen.append(sum(1 for _ in f) - 1)  # data rows on disk right after this chunk

    monkeypatch.setattr(runlog.RunLog, "append", spy)
    evolve(Config(**BASE, generations=G, checkpoint_every=4), problem=problem, out_dir=str(tmp_path), cache=cache)
    # chunks cut at the checkpoint boundaries: 1, 3, 4, 1 generations
    assert seen[0] == 1 and seen == sorted(seen) and seen[-1] == G and len(seen) >= 3


def test_resumed_run_log_is_the_uninterrupted_one(problem, cache, full, tmp_path):
    out = str(tmp_path)
    evolve(Config(**BASE, generations=4, checkpoint_every=4), problem=problem, out_dir=out, cache=cache)
    path = os.path.join(out, "history.csv")
    with open(path, "a") as f:  # what a process killed after its checkpoint had appended
        f.write("5,1,2,3\n6,1,2")
    evolve(Config(**BASE, generations=G, checkpoint_every=4), problem=problem,
           resume=os.path.join(out, "checkpoint.npz"), out_dir=out, cache=cache)
    with open(os.path.join(full[0], "history.csv")) as a, open(path) as b:
        assert a.read() == b.read()


def _tfrecords(path):
    """Records of a TFRecord file: length (u64), its CRC (u32), data, data CRC (u32)."""
    with open(path, "rb") as f:
        data = f.read()
    i = 0
    while i < len(data):
        (n,) = struct.unpack("<Q", data[i:i + 8])
        yield data[i + 12:i + 12 + n]
        i += 12 + n + 4


def test_tensorboard_scalars_match(full):
    from tensorboardX.proto import event_pb2

    out, result = full
    files = glob.glob(os.path.join(out, "tensorboard", "events.out.tfevents.*"))
    assert len(files) == 1
    got = {}
    for rec in _tfrecords(files[0]):
        ev = event_pb2.Event.FromString(rec)
        for v in ev.summary.value:
            got.setdefault(v.tag, {})[ev.step] = v.simple_value
    want = expected_columns(result)
    assert set(got) == set(want)
    for name in ("mphv", "consensus_mphv", "epsilon_" + result.problem.party_names[-1]):
        steps = sorted(got[name])
        assert steps == list(range(1, G + 1))
        np.testing.assert_allclose([got[name][s] for s in steps], want[name], rtol=1e-6, err_msg=name)


def test_tensorboard_needs_an_out_dir(problem, cache):
    with pytest.raises(ConfigError, match="config.tensorboard"):
        evolve(Config(**BASE, generations=2, tensorboard=True), problem=problem, cache=cache)
    with pytest.raises(ConfigError, match="config.tensorboard"):
        Config(**BASE, tensorboard="yes")
