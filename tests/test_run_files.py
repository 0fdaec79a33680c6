"""Files around a run (issue 14): config files, checkpoints and output folders.

Every bad file is one ``ConfigError`` line (exit 2 from the CLI) raised before anything
compiles; ``--out`` never destroys a run; ``--resume CKPT`` continues the checkpoint's own run;
written files get the user's umask. The checks run the CLI in-process on ZDT1 (tiny, cheap) with
the step compiler replaced by a tripwire where "before compiling" is the property.
"""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from mppn_jax import cli
import importlib

evolve_mod = importlib.import_module("mppn_jax.evolve")  # the module (mppn_jax.evolve is also the function)
from mppn_jax import CompileCache
from mppn_jax.runner.config import Config, ConfigError

BASE = ["run", "--env", "zdt1", "--population-size", "8", "--no-progress"]


def _run(argv, capsys):
    code = cli.main(argv)
    err = "\n".join(line for line in capsys.readouterr().err.splitlines() if "warp" not in line)
    return code, err


@pytest.fixture()
def no_compile(monkeypatch):
    """Any compile fails the test: the errors under test must come first."""

    def tripwire(*args, **kwargs):
        raise AssertionError("compiled before the file error was reported")

    monkeypatch.setattr(CompileCache, "_compile", tripwire)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 4-generation ZDT1 run with its checkpoint."""
    out = tmp_path_factory.mktemp("run") / "zdt1"
    assert cli.main(BASE + ["--generations", "4", "--checkpoint-every", "2", "--out", str(out)]) == 0
    return out


def _assert_one_line(code, err, *fragments):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


# ---- config files ------------------------------------------------------------------------


@pytest.mark.parametrize("content,fragment", [
    (None, "no such file"),
    ('{"env": ', "not valid JSON"),
    ("[1, 2]", "holds a JSON list"),
    ('"zdt1"', "holds a JSON str"),
    (b"\xff\xfe\x00", "cannot be read"),
])
def test_bad_config_file_is_one_line(tmp_path, capsys, no_compile, content, fragment):
    path = tmp_path / "c.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    code, err = _run(["run", "--config", str(path), "--out", str(tmp_path / "o")], capsys)
    _assert_one_line(code, err, "--config", fragment)


# ---- checkpoints -------------------------------------------------------------------------


def _bad_checkpoint(kind, tmp_path, finished_run):
    path = tmp_path / f"{kind}.npz"
    good = (finished_run / "checkpoint.npz").read_bytes()
    if kind == "missing":
        return path, "no such file"
    if kind == "folder":
        return tmp_path, "is a folder"
    if kind == "truncated":
        path.write_bytes(good[:1000])
        return path, "not a readable checkpoint"
    if kind == "garbage":
        path.write_bytes(b"PK" + np.random.default_rng(0).bytes(5000))  # zip magic, then noise
        return path, "not a readable checkpoint"
    if kind == "binary":
        path.write_bytes(bytes([0, 1]) + np.random.default_rng(0).bytes(5000))
        return path, "not an npz archive, not a checkpoint"
    if kind == "text":
        path.write_text("hello\n")
        return path, "a text file, not a checkpoint"
    if kind == "json":  # the results.json next to it, the likeliest mistake
        (path := tmp_path / "results.json").write_text((finished_run / "results.json").read_text())
        return path, "a JSON file (results.json?), not a checkpoint"
    if kind == "empty":
        path.write_bytes(b"")
        return path, "an empty file, not a checkpoint"
    if kind == "dangling":
        path.symlink_to(tmp_path / "gone.npz")
        return path, "a symbolic link to nothing"
    if kind == "not_ours":
        np.savez(path, weights=np.zeros(3))
        return path, "not an mppn-jax checkpoint"
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["missing", "folder", "truncated", "garbage", "binary", "text", "json", "empty",
                                  "dangling", "not_ours"])
def test_bad_checkpoint_is_one_line(tmp_path, capsys, no_compile, finished_run, kind):
    path, fragment = _bad_checkpoint(kind, tmp_path, finished_run)
    code, err = _run(["run", "--resume", str(path), "--generations", "9", "--out", str(tmp_path / "o")], capsys)
    _assert_one_line(code, err, "resume", fragment)


def test_checkpoint_of_another_env_or_size_says_which_fields_differ(tmp_path, capsys, no_compile, finished_run):
    ckpt = str(finished_run / "checkpoint.npz")
    code, err = _run(["run", "--resume", ckpt, "--env", "dtlz2", "--generations", "9", "--out", str(tmp_path / "o")],
                     capsys)
    _assert_one_line(code, err, "fields ['env'] differ", "'zdt1' there, 'dtlz2' here")
    code, err = _run(["run", "--resume", ckpt, "--population-size", "16", "--generations", "9",
                      "--out", str(tmp_path / "o")], capsys)
    _assert_one_line(code, err, "fields ['population_size'] differ")


def test_checkpoint_whose_state_does_not_fit_says_so(tmp_path, finished_run):
    """A config that matches but a state of other shapes (another version's layout): the
    "does not fit" message, not a numpy or JAX traceback."""
    with np.load(finished_run / "checkpoint.npz") as data:
        arrays = {k: data[k] for k in data.files}
    arrays["state/.population"] = arrays["state/.population"][:, :-1]
    bad = tmp_path / "shapes.npz"
    np.savez(bad, **arrays)
    config = Config.from_dict({**json.loads(str(arrays["config_json"])), "generations": 9})
    with pytest.raises(ConfigError, match=r"does not fit this run \(state/\.population has shape"):
        evolve_mod.evolve(config, resume=str(bad))


def test_other_library_version_is_refused(tmp_path, no_compile, finished_run):
    with np.load(finished_run / "checkpoint.npz") as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header_json"]))
    header["versions"]["jax"] = "0.0.1"
    arrays["header_json"] = np.array(json.dumps(header))
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    config = Config.from_dict({**json.loads(str(arrays["config_json"])), "generations": 9})
    with pytest.raises(ConfigError, match=r"versions\.jax"):
        evolve_mod.evolve(config, resume=str(old), out_dir=str(tmp_path / "o"))


@pytest.mark.parametrize("target", ["2", "4"])
def test_target_at_or_below_the_checkpoint_is_an_error(tmp_path, capsys, no_compile, finished_run, target):
    code, err = _run(["run", "--resume", str(finished_run / "checkpoint.npz"), "--generations", target,
                      "--out", str(tmp_path / "o")], capsys)
    _assert_one_line(code, err, f"config.generations: got {target}", "more than 4")


def test_resume_alone_continues_the_checkpoints_run(tmp_path, capsys, finished_run):
    """``--resume CKPT --generations 6`` with no other flag: the checkpoint's config (not the
    demo's), written into the checkpoint's folder, equal to an uninterrupted 6-generation run."""
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)
    code, err = _run(["run", "--resume", str(run / "checkpoint.npz"), "--generations", "6", "--no-progress"], capsys)
    assert code == 0, err
    resumed = json.loads((run / "results.json").read_text())
    assert resumed["config"]["env"] == "zdt1" and resumed["config"]["population_size"] == 8
    assert resumed["final"]["generations"] == 6 and resumed["timing"]["generations_run"] == 2
    full = evolve_mod.evolve(Config.from_dict({**resumed["config"], "generations": 6}))
    np.testing.assert_array_equal(np.array(resumed["front"]["objectives"]), full.front_objectives)
    np.testing.assert_array_equal(np.array(resumed["history"]["mphv"]), full.history["mphv"])


# ---- output folders ----------------------------------------------------------------------


def test_out_that_is_a_file_or_under_one_is_one_line(tmp_path, capsys, no_compile):
    f = tmp_path / "afile"
    f.write_text("x")
    code, err = _run(BASE + ["--generations", "2", "--out", str(f)], capsys)
    _assert_one_line(code, err, "out_dir", "is a file")
    code, err = _run(BASE + ["--generations", "2", "--out", str(f / "sub")], capsys)
    _assert_one_line(code, err, "out_dir", "is a file, not a folder")


def test_unwritable_out_is_one_line(tmp_path, capsys, no_compile):
    if os.geteuid() == 0:  # root writes through permission bits: use a read-only file system
        target = "/proc/mppn-jax-test/out"
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
        target = str(ro / "out")
    code, err = _run(BASE + ["--generations", "2", "--out", target], capsys)
    _assert_one_line(code, err, "out_dir", "cannot write there")


def test_out_holding_a_run_is_refused_unless_overwrite(tmp_path, capsys, no_compile, finished_run, monkeypatch):
    before = {p.name: p.read_bytes() for p in finished_run.iterdir()}
    code, err = _run(BASE + ["--generations", "2", "--out", str(finished_run)], capsys)
    _assert_one_line(code, err, "already holds a run", "--resume", "--overwrite")
    assert {p.name: p.read_bytes() for p in finished_run.iterdir()} == before  # nothing touched
    monkeypatch.undo()  # let it compile now
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    code, err = _run(BASE + ["--generations", "2", "--overwrite", "--out", str(copy)], capsys)
    assert code == 0, err
    assert json.loads((copy / "results.json").read_text())["final"]["generations"] == 2


def test_files_get_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        evolve_mod.evolve(Config(env="zdt1", population_size=8, generations=2, progress=False), out_dir=str(tmp_path))
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert set(modes) >= {"results.json", "front.npz", "checkpoint.npz", "fronts.png", "history.png", "report.html"}
    assert all(m == 0o640 for m in modes.values()), modes


def test_final_holds_plain_json_types():
    r = evolve_mod.evolve(Config(env="zdt1", population_size=8, generations=2, progress=False))

    def plain(x, where):
        if isinstance(x, dict):
            for k, v in x.items():
                assert isinstance(k, str), where
                plain(v, f"{where}.{k}")
        elif isinstance(x, list):
            for i, v in enumerate(x):
                plain(v, f"{where}[{i}]")
        else:
            assert x is None or type(x) in (bool, int, float, str), (where, type(x))

    plain(r.final, "final")
    json.dumps(r.final, allow_nan=True)  # no default= needed


@pytest.mark.parametrize("option", ["depth", "=5", ""])
def test_an_env_option_without_key_and_value_is_one_line(tmp_path, capsys, no_compile, option):
    code, err = _run(["run", "--env", "mp_ftn", "--env-option", option, "--out", str(tmp_path / "o")], capsys)
    _assert_one_line(code, err, f"--env-option: got {option!r}; allowed: KEY=VALUE (e.g. depth=5)")


def test_version_prints_one_line_of_versions_and_devices(capsys):
    import jax
    import mujoco

    from mppn_jax import __version__
    from mppn_jax.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    out = capsys.readouterr().out.strip()
    assert e.value.code == 0 and "\n" not in out
    n = len(jax.devices())
    assert out == (f"mppn-jax {__version__}, jax {jax.__version__}, mujoco {mujoco.__version__}, "
                   f"{n} cpu device{'s' if n != 1 else ''}")
