"""Every command the docs show runs as documented and shows what the doc says it shows.

The commands are read from the fenced ``bash`` blocks (and unlabelled blocks whose lines start
with ``python``) of README.md and docs/*.md, and the ``python`` blocks of docs/policies.md,
docs/report.md and docs/gym.md, so a new or changed command is checked without editing this
file. Three kinds:

* The commands a user types after a run (``pick``, ``replay``, ``render``, ``report``) and the
  Python snippets beside them run for real, verbatim, in a folder holding the runs the docs
  name (``runs/cargo``, ``runs/demo``, ``runs/cheetah``). Those runs are the documented ``run``
  commands and the README's snippet with a smaller budget (population, generations, horizon),
  and each claim the doc makes of a command's output is checked against the run's own files
  with an independent computation (pymoo's ASF for ``--weights``, numpy for ``--best``/``--min``).
* Every other command (paper-grid benchmarks of hours, multi-host and GPU runs) is parsed by
  its own argument parser, so a renamed or removed flag, a bad choice or a leftover ``...``
  fails here, and every input file it names under ``benchmarks/results`` must exist.
* README's two set-up commands are what CI runs; docs/method.md §8's snippet runs in
  tests/test_custom_algorithm.py and docs/examples/ in tests/test_gym.py.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import re
import runpy
import shlex
import sys

import numpy as np
import pytest

from mppn_jax import cli

pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
SMALL = {"population_size": 8, "generations": 3, "horizon": 20}  # the budget the runs are shrunk to
SMALL_FLAGS = ["--population-size", "8", "--generations", "3", "--horizon", "20", "--no-progress"]
RUN_SUBCOMMANDS = ("pick", "replay", "render", "report")


def _blocks(path, langs):
    text = open(path, encoding="utf-8").read()
    for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M):
        if m.group(1) in langs:
            yield m.group(1), m.group(2), text[:m.start()].count("\n") + 2


def shell_commands():
    """(where, argv) for every command of the docs' shell blocks, `$VAR`s expanded."""
    out = []
    for path in DOCS:
        variables = {}  # a doc's blocks share them ("$E as in §1")
        for lang, body, line in _blocks(path, ("bash", "sh", "")):
            if lang == "" and not any(s.lstrip().startswith("python") for s in body.splitlines()):
                continue  # an output block
            if "[--" in body:
                continue  # a usage synopsis: test_readme_usage_names_the_parsers_flags_and_choices
            for k, logical in enumerate(body.replace("\\\n", " ").splitlines()):
                words = shlex.split(logical, comments=True)
                words = [os.path.expandvars(re.sub(r"\$(\w+)", lambda v: variables.get(v.group(1), v.group(0)), w))
                         for w in words]
                words = sum((shlex.split(w) if w.startswith("python ") else [w] for w in words), [])
                while words:  # `a && b`: two commands
                    cut = words.index("&&") if "&&" in words else len(words)
                    command, words = words[:cut], words[cut + 1:]
                    if command[:1] == ["export"]:
                        command = command[1:]
                    while command and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", command[0]):
                        name, _, value = command.pop(0).partition("=")
                        variables[name] = value
                    if command:
                        out.append((f"{os.path.relpath(path, ROOT)}:{line + k}", command))
    return out


COMMANDS = shell_commands()


def _kind(argv):
    if argv[:3] == ["python", "-m", "mppn_jax"] and len(argv) > 3 and argv[3] in RUN_SUBCOMMANDS:
        return "runs"
    if argv[:1] in (["python3"], ["."], ["ray"]) or argv[:2] == ["pip", "install"] or argv[1:3] == ["-m", "pytest"]:
        return "setup"  # a venv, an install, a Ray cluster: not ours to parse
    return "parse"


class _Parsed(Exception):
    pass


@pytest.mark.parametrize("where,argv", [c for c in COMMANDS if _kind(c[1]) == "parse"], ids=lambda v: str(v)[:60])
def test_command_parses_with_its_own_parser(where, argv, monkeypatch):
    assert "..." not in argv, f"{where}: a placeholder '...' is not a command"
    assert argv[0] == "python", f"{where}: {argv[0]!r} is neither python nor pip"
    if argv[1:3] == ["-m", "mppn_jax"]:
        parser = cli.build_parser()
        try:
            parser.parse_args(argv[3:])
        except SystemExit as e:
            pytest.fail(f"{where}: python -m mppn_jax refuses {shlex.join(argv[3:])} (exit {e.code})")
        return
    script = os.path.join(ROOT, argv[1])
    assert os.path.isfile(script), f"{where}: no script {argv[1]}"
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        raise _Parsed(original(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.setattr(sys, "argv", argv[1:])
    monkeypatch.syspath_prepend(os.path.dirname(script))
    try:
        runpy.run_path(script, run_name="__main__")
    except _Parsed:
        pass
    except SystemExit as e:
        pytest.fail(f"{where}: {argv[1]} refuses {shlex.join(argv[2:])} (exit {e.code})")
    else:
        pytest.fail(f"{where}: {argv[1]} never parsed its arguments")
    outs = {argv[k + 1] for k, w in enumerate(argv[:-1]) if w == "--out"}
    for word in argv[2:]:
        if word.startswith("benchmarks/results/") and word not in outs:
            assert os.path.exists(os.path.join(ROOT, word)), f"{where}: input {word} is not in the repository"


def _subparser(name):
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices[name]


def test_readme_usage_names_the_parsers_flags_and_choices():
    (usage,) = [b for _, b, _ in _blocks(os.path.join(ROOT, "README.md"), ("",)) if "python -m mppn_jax run [--" in b]
    actions = {o: a for a in _subparser("run")._actions for o in a.option_strings}
    shown = re.findall(r"(--[\w-]+)(?: ([\w|-]+))?", usage)
    for flag, meta in shown:
        assert flag in actions, f"README's usage shows {flag}; `run` has no such flag"
        if "|" in meta and actions[flag].choices is not None:
            assert set(meta.split("|")) == set(actions[flag].choices), f"README's usage: {flag} {meta}"
    missing = {o for o in actions if o.startswith("--") and o != "--help"} - {f for f, _ in shown}
    # The multi-host flags are docs/scale.md's; every Config field's flag is in docs/usage.md's table.
    docs = "".join(open(os.path.join(ROOT, "docs", f), encoding="utf-8").read() for f in ("scale.md", "usage.md"))
    assert not {o for o in missing if f"`{o}`" not in docs and o not in docs}, f"no doc names {sorted(missing)}"


def test_every_documented_command_is_checked_somewhere():
    kinds = {_kind(argv) for _, argv in COMMANDS}
    assert kinds <= {"runs", "setup", "parse"}
    assert sum(_kind(a) == "runs" for _, a in COMMANDS) >= 10  # pick, replay, render and report


# ---------------------------------------------------------------------------------------------
# The commands a user types after a run, run for real


def _shrunk_snippet(code):
    # the render examples show 60 steps, so this run keeps a horizon of 60
    for name, value in {**SMALL, "horizon": 60}.items():
        code, n = re.subn(rf"\b{name}=\d+", f"{name}={value}", code)
        if n == 0 and name == "horizon":
            code = code.replace("seed=0)", f"seed=0, horizon={value})")
    return code


@pytest.fixture(scope="module")
def docs_dir(tmp_path_factory):
    """A folder with the docs' runs, at SMALL budgets, as the user's working directory."""
    work = tmp_path_factory.mktemp("docs")
    old = os.getcwd()
    os.chdir(work)
    try:
        for argv in ([a for _, a in COMMANDS if a[3:4] == ["run"] and "runs/cargo" in a][0],
                     [a for _, a in COMMANDS if a[3:4] == ["run"] and "runs/demo" in a][0]):
            assert cli.main(argv[3:] + SMALL_FLAGS) == 0
        readme = next(b for _, b, _ in _blocks(os.path.join(ROOT, "README.md"), ("python",)))
        head = readme.split("\nresult.")[0]  # the run; the lines after it are attribute reads
        assert 'out_dir="runs/cheetah"' in head and "mp_halfcheetah" in head
        namespace = {}
        exec(_shrunk_snippet(head), namespace)
        for line in readme.splitlines():
            if line.startswith("result."):
                eval(line.split("#")[0], namespace)  # every attribute the README names exists
        yield work
    finally:
        os.chdir(old)


def _run_block(doc, must_contain):
    """Run docs' shell commands containing ``must_contain``, in order; return their argvs."""
    done = []
    for where, argv in COMMANDS:
        if where.startswith(doc) and _kind(argv) == "runs" and must_contain in " ".join(argv):
            rc = cli.main(argv[3:] + (["--no-progress"] if argv[3] == "render" else []))
            assert rc == 0, f"{where}: exit {rc}"
            done.append(argv)
    assert done, f"no command of {doc} has {must_contain!r}"
    return done


def _picked(folder):
    with open(os.path.join(folder, "picked.json")) as fh:
        return json.load(fh)["picked"]


def _front(run):
    with open(os.path.join(run, "results.json")) as fh:
        problem = json.load(fh)["problem"]
    z = np.load(os.path.join(run, "front.npz"))
    return problem, z["objectives"], z["params"], set(z["consensus_indices"].tolist())


def test_policies_pick_commands_pick_what_the_table_says(docs_dir):
    from pymoo.decomposition.asf import ASF

    _run_block("docs/policies.md", "pick --run runs/cargo --weights")
    problem, f, _, consensus = _front("runs/cargo")
    low, high = np.array(problem["low"]), np.array(problem["high"])
    g = (f - low) / (high - low)
    w = np.empty(f.shape[1])
    for weight, objectives in zip((0.7, 0.3), problem["partition"]):
        w[objectives] = weight
    asf = ASF().do(1.0 - g, weights=w, utopian_point=np.zeros(f.shape[1]))  # (F,)
    order = sorted(range(len(f)), key=lambda i: (round(float(asf[i]), 9), i))
    picks = _picked("runs/cargo/picked")
    assert [p["index"] for p in picks] == order[:3]
    assert all(os.path.isfile(f"runs/cargo/picked/policy_{k}.npz") for k in range(3))

    _run_block("docs/policies.md", "--min energy=-0.2 --best speed")
    names = problem["objective_names"]
    energy, speed = names.index("energy"), names.index("speed")
    allowed = [i for i in sorted(consensus) if f[i, energy] >= -0.2]
    (best,) = _picked("picked")
    if allowed:
        assert best["consensus"] and best["front_index"] in allowed
        assert f[best["front_index"], speed] == max(f[i, speed] for i in allowed)
        assert best["objectives"]["energy"] >= -0.2

    _run_block("docs/policies.md", "--knee --consensus-first")
    (knee,) = _picked("picked")
    assert knee["consensus"] == bool(consensus)


def test_policies_python_pick_and_load_policy_snippets(docs_dir):
    blocks = [b for _, b, _ in _blocks(os.path.join(ROOT, "docs", "policies.md"), ("python",))]
    namespace = {}
    exec(next(b for b in blocks if "mppn_jax.pick(" in b), namespace)
    members = namespace["members"]
    problem, f, params, _ = _front("runs/cargo")
    assert 1 <= len(members) <= 3 and all(m.objectives["energy"] >= -0.2 for m in members)
    assert np.array_equal(members[0].params, params[members[0].index])
    namespace = {}
    exec(next(b for b in blocks if "load_policy(" in b), namespace)
    action, env = namespace["action"], namespace["env"]
    assert action.shape == (env.action_size,)
    assert np.isfinite(np.asarray(action)).all()


def test_replay_reproduces_and_traces(docs_dir):
    (argv,) = _run_block("docs/policies.md", "replay --policy")
    episodes = int(argv[argv.index("--episodes") + 1])
    with open(argv[argv.index("--trace") + 1]) as fh:
        rows = list(csv.DictReader(fh))
    problem, *_ = _front("runs/cargo")
    assert len(rows) == episodes * problem["horizon"]
    assert {"episode", "step", "alive", *problem["objective_names"]} <= set(rows[0])
    assert sorted({int(r["episode"]) for r in rows}) == list(range(episodes))


def test_render_commands_write_the_videos_they_name(docs_dir):
    import imageio.v3 as iio
    from PIL import Image

    _run_block("docs/policies.md", "pick --run runs/cheetah")
    _run_block("docs/policies.md", "render --policy")
    frames = iio.imread("cheetah.mp4", index=None)  # (frames, height, width, 3)
    assert frames.shape[0] == 60 + 1 and frames.shape[2] >= 2 * 320  # two tiles, t = 0 … T (stride 1)
    with Image.open("clip.gif") as gif:
        assert gif.size[0] == 480 and gif.size[1] > 360 and gif.n_frames == 60 + 1
    namespace = {}
    block = next(b for _, b, _ in _blocks(os.path.join(ROOT, "docs", "policies.md"), ("python",)) if "render(" in b)
    exec(block, namespace)
    video, first = namespace["video"], namespace["first"]
    assert video.width >= 2 * 320 and len(video.episodes) == 2
    assert first.dtype == np.uint8 and first.shape[1] == 320 and first.shape[0] > 240


def test_report_commands_write_the_page_and_pick_row_three(docs_dir):
    _run_block("docs/report.md", "report --run runs/demo")
    for page in ("runs/demo/report.html", "demo.html"):
        with open(page, encoding="utf-8") as fh:
            assert "plotly" in fh.read(200000).lower()
    namespace = {}
    exec(next(b for _, b, _ in _blocks(os.path.join(ROOT, "docs", "report.md"), ("python",))), namespace)
    _, f, params, _ = _front("runs/demo")
    if len(f) > 3:
        _run_block("docs/report.md", "--index 3")
        with np.load("runs/demo/picked/front_3/policy_0.npz") as z:
            theta = z["params"]
        assert np.array_equal(theta, params[3])


def test_gym_snippets_run(docs_dir):
    blocks = [b for _, b, _ in _blocks(os.path.join(ROOT, "docs", "gym.md"), ("python",))]
    namespace = {}
    exec(blocks[0], namespace)
    reward, env = namespace["reward"], namespace["env"]
    assert reward.shape == (len(env.unwrapped.objective_names),) and reward.dtype == np.float32
    namespace = {}
    exec(blocks[1], namespace)
    objectives = namespace["objectives"]
    assert objectives.shape == (4,) and np.isfinite(objectives).all()
    assert any("morl_baselines" in b for b in blocks[2:])  # the peer example needs the [peers] extra, not run
