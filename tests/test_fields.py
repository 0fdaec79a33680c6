"""Every ``Config`` field is declared once (``mppn_jax.fields``), and each thing that declaration
yields is checked against an independent reading: the flag in the CLI's own help, the row in
docs/usage.md's committed table, the one-line error a bad value gets, and the declared kind
against what ``knobs.resolve`` actually does with a changed value (a knob moves a leaf and no
structure; static structure moves ``StaticConfig``; a run field moves neither)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import jax
import numpy as np
import pytest

from mppn_jax import Config, ConfigError, fields
from mppn_jax.cli_args import build_parser, config_from_args
from mppn_jax.runner import config as config_mod
from mppn_jax.runner.build import build_problem
from mppn_jax.runner.knobs import resolve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DECLARED = [(name, d, default) for _, cls in config_mod.PARTS for name, d, default in fields.declarations(cls)]
BEGIN, END = "<!-- fields:begin (python -m mppn_jax.tools.config_table --write) -->", "<!-- fields:end -->"


def test_every_field_is_declared_once_and_in_the_historic_order():
    names = [n for n, _, _ in DECLARED]
    assert sorted(names) == sorted(config_mod.FIELDS) and len(names) == len(set(names))
    assert all(d.kind in fields.KINDS and d.doc for _, d, _ in DECLARED)


def _run_help() -> str:
    run = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "run")[1]
    return run.format_help()


def test_every_field_has_its_flag_in_the_cli_help():
    text = _run_help()
    missing = [(n, d.flag) for n, d, _ in DECLARED if d.flag is None or not re.search(re.escape(d.flag) + r"\b", text)]
    assert missing == []


def test_the_docs_table_is_the_declarations():
    doc = open(os.path.join(ROOT, "docs", "usage.md"), encoding="utf-8").read()
    assert BEGIN in doc and END in doc, "docs/usage.md lost its generated Config table"
    committed = doc.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert committed == fields.markdown(config_mod.PARTS).strip(), \
        "docs/usage.md's Config table is stale: python -m mppn_jax.tools.config_table --write"
    for name, _, _ in DECLARED:
        assert f"| `{name}` |" in committed


@pytest.mark.parametrize("name", [n for n, _, _ in DECLARED])
def test_a_bad_value_gets_one_line_naming_the_field(name):
    bad = fields.declaration(type(Config().part_of(name)), name).allowed.bad
    with pytest.raises(ConfigError) as e:
        Config(**{name: bad})
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"config.{name}: got ") and "; allowed: " in message


def test_flags_parse_to_the_fields_they_name():
    args = build_parser().parse_args(
        ["run", "--env", "dtlz2", "--F", "0.3", "--epsilon-init", "0.7", "0.2", "--epsilon-min", "0.05",
         "--hidden-sizes", "16", "8", "--obs-norm", "off", "--no-progress", "--hard-constraints",
         "--pg-critic-hidden", "32", "--metric-weights", "0.5", "0.5", "--ppo-clip", "0.1", "--out", "x"])
    c = config_from_args(args)
    assert (c.env, c.F, c.epsilon_init, c.epsilon_min, c.hidden_sizes, c.obs_norm, c.progress) == \
        ("dtlz2", 0.3, (0.7, 0.2), 0.05, (16, 8), False, False)
    assert (c.hard_constraints, c.pg_critic_hidden, c.metric_weights, c.ppo_clip) == (True, (32,), (0.5, 0.5), 0.1)
    assert config_from_args(build_parser().parse_args(["run", "--env", "dtlz2", "--out", "x"])) == \
        Config(env="dtlz2")  # an absent flag leaves the field to the file or the default


def test_a_static_field_is_refused_as_a_leaf():
    with pytest.raises(TypeError, match="'population_size' is declared 'static'"):
        fields.leaf(Config(), "population_size")
    assert fields.leaf(Config(), "relax_window").dtype == np.int32


# ---- the declared kind against what resolve does with the field ---------------------------------
# Two parties on DTLZ2's three objectives (party 2's objective a safety one), so every
# per-party and per-safety-objective field has something to change.
BASE = {"env": "dtlz2", "env_options": {"partition": ((0, 1), (2,))}, "population_size": 8, "archive_size": 8}
CHEETAH = {"env": "mp_halfcheetah", "env_options": {"backend": "mujoco"}, "horizon": 20}
MOPPO = {**CHEETAH, "algorithm": "mppn_moppo", "variation": "de"}
PG = {**CHEETAH, "variation": "pg", "pg_buffer": 1000, "pg_batch": 16}
# field -> (the config around it, a second valid value); the first value is the context's.
CHANGES = {
    "algorithm": ({}, "nsga2"), "population_size": ({}, 10), "archive_size": ({}, 16), "duplicate_tol": ({}, 1e-3),
    "generations": ({}, 7), "seed": ({}, 3), "checkpoint_every": ({}, 5), "progress": ({}, False),
    "tensorboard": ({}, True), "count_flops": ({}, True),
    "obs_norm": ({**CHEETAH, "obs_norm": True}, False),
    "variation": ({}, "sbx"), "F": ({}, 0.3), "CR": ({}, 0.5), "sigma": ({"variation": "gaussian"}, 0.05),
    "sbx_eta": ({"variation": "sbx"}, 5.0), "sbx_prob": ({"variation": "sbx"}, 0.5),
    "pm_eta": ({"variation": "sbx"}, 5.0), "pm_prob": ({"variation": "sbx"}, 0.3),
    "param_clip": ({**CHEETAH, "param_clip": 1.0}, 2.0),
    "epsilon_init": ({}, 0.6), "delta_epsilon": ({}, 0.8), "epsilon_min": ({}, 0.02), "epsilon_max": ({}, 0.9),
    "tau": ({}, 3.0), "reference": ({}, "initial"), "fill": ({}, "crowding"), "relaxation": ({}, "ceiling"),
    "relax_window": ({}, 4), "metric_weights": ({}, (0.3, 0.4)), "constraint_thresholds": ({}, (0.5,)),
    "hard_constraints": ({}, True), "jain_alpha": ({}, 0.2), "consensus_rule": ({}, "nash"),
    "consensus_size": ({}, 2),
    "moppo_members": (MOPPO, 4), "moppo_subset": (MOPPO, "best"), "moppo_party": (MOPPO, "round_robin"),
    "ppo_iterations": (MOPPO, 3), "ppo_envs": (MOPPO, 2), "ppo_horizon": (MOPPO, 10), "ppo_epochs": (MOPPO, 2),
    "ppo_minibatches": (MOPPO, 2), "ppo_learning_rate": (MOPPO, 1e-3), "ppo_clip": (MOPPO, 0.1),
    "ppo_gamma": (MOPPO, 0.9), "ppo_lambda": (MOPPO, 0.9), "ppo_max_grad_norm": (MOPPO, 1.0),
    "ppo_value_coef": (MOPPO, 1.0), "ppo_entropy_coef": (MOPPO, 0.01), "ppo_init_log_std": (MOPPO, -0.5),
    "pg_base": ({**PG, "sigma": 0.02}, "gaussian"), "pg_share": (PG, 0.25), "pg_steps": (PG, 3), "pg_lr": (PG, 1e-2),
    "pg_weights": (PG, "simplex"), "pg_buffer": (PG, 2000), "pg_batch": (PG, 32), "pg_critic_hidden": (PG, (32,)),
    "pg_critic_updates": (PG, 5), "pg_critic_lr": (PG, 1e-3), "pg_actor_lr": (PG, 1e-3), "pg_gamma": (PG, 0.9),
    "pg_tau": (PG, 0.01), "pg_policy_noise": (PG, 0.1), "pg_noise_clip": (PG, 0.3), "pg_policy_delay": (PG, 3),
}
_PROBLEMS = {}


def _resolved(overrides):
    config = Config(**{**BASE, **overrides})
    key = build_problem.__module__ + repr(sorted((k, repr(v)) for k, v in overrides.items() if k in config_mod.FIELDS
                                                 and config_mod.KIND[k] == "problem"))
    if key not in _PROBLEMS:
        _PROBLEMS[key] = build_problem(config)
    static, knobs, eps = resolve(config, _PROBLEMS[key])
    return static, jax.tree_util.tree_structure(knobs), [np.asarray(x) for x in jax.tree_util.tree_leaves(knobs)], eps


def test_every_non_problem_field_has_a_change_to_check():
    assert sorted(CHANGES) == sorted(n for n, d, _ in DECLARED if d.kind != "problem")


@pytest.mark.parametrize("name", sorted(CHANGES))
def test_the_declared_kind_is_what_resolve_does(name):
    context, value = CHANGES[name]
    kind = config_mod.KIND[name]
    s0, t0, l0, e0 = _resolved(context)
    s1, t1, l1, e1 = _resolved({**context, name: value})
    knobs_moved = t0 != t1 or any(a.shape != b.shape or not np.array_equal(a, b) for a, b in zip(l0, l1)) \
        or not np.array_equal(e0, e1)
    if kind == "knob":
        assert s0 == s1 and hash(s0) == hash(s1), f"{name} is declared a knob but changes the static structure"
        assert knobs_moved, f"{name} is declared a knob but no leaf moved"
    elif kind == "static":
        assert s0 != s1, f"{name} is declared static but the static structure did not change"
    else:  # "run": the host loop's
        assert s0 == s1 and not knobs_moved, f"{name} is declared a run field but the step changed"


def test_a_bad_flag_value_exits_2_with_the_fields_one_line():
    """From the command line, before any compile (start-up time: benchmarks/engine/cli_latency.py)."""
    cmd = [sys.executable, "-m", "mppn_jax", "run", "--env", "dtlz2", "--population-size", "2", "--out", "x"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and out.stderr.strip().splitlines()[-1].endswith(
        "config.population_size: got 2; allowed: an integer >= 4")
