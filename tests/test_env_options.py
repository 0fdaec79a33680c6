"""Env options checked against the env (issue 14 item 6): unknown keys, options an env does
not take, out-of-range values and too-short horizons are one-line ``ConfigError``s naming the
field and its allowed values, raised before anything compiles: through ``build_problem``,
``envs.make`` and the CLI."""

from __future__ import annotations

import importlib
import re

import numpy as np
import pytest

import envs
from mppn_jax.cli import main
from mppn_jax.runner.config import Config, ConfigError
from mppn_jax import build_problem
from mppn_jax import CompileCache

ev = importlib.import_module("mppn_jax.evolve")  # the module; ``mppn_jax.evolve`` is also the function


@pytest.fixture
def no_compile(monkeypatch):
    """Compiling the engine fails the test: every error here comes before it."""

    def refuse(*a, **k):
        raise AssertionError("compiled before validating the env options")

    monkeypatch.setattr(CompileCache, "jitted", refuse)


def _error(config: Config) -> str:
    with pytest.raises(ConfigError) as info:
        build_problem(config)
    message = str(info.value)
    assert "\n" not in message
    return message


# ---- keys an env does not take ------------------------------------------------------------------
@pytest.mark.parametrize("env, options, expected", [
    ("mp_ftn", {"dpth": 5}, "config.env_options: unknown key 'dpth' for mp_ftn; allowed: depth, gamma"),
    ("mp_ftn", {"depth": 5, "colour": 1, "size": 2},
     "config.env_options: unknown keys 'colour', 'size' for mp_ftn; allowed: depth, gamma"),
    ("mp_cargorobot", {"speed": 1},
     "config.env_options: unknown key 'speed' for mp_cargorobot; allowed: none (mp_cargorobot takes no options)"),
    ("mp_halfcheetah", {"bakend": "mujoco"},
     "config.env_options: unknown key 'bakend' for mp_halfcheetah; allowed: solver_options, backend, nthread, "
     "native_call, solver_preset"),
])
def test_unknown_key_lists_the_allowed_ones(env, options, expected):
    assert _error(Config(env=env, env_options=options)) == expected


@pytest.mark.parametrize("env, options, expected", [
    ("mp_ftn", {"backend": "mujoco"},
     "config.env_options.backend: mp_ftn is a pure-JAX env and takes no backend; allowed keys: depth, gamma"),
    ("mp_ftn", {"depth": 5, "nthread": 2},
     "config.env_options.nthread: mp_ftn is a pure-JAX env and takes no nthread; allowed keys: depth, gamma"),
    ("mp_cargorobot", {"backend": "mjx"},
     "config.env_options.backend: mp_cargorobot is a pure-JAX env and takes no backend; "
     "allowed keys: none (mp_cargorobot takes no options)"),
    ("mp_cargorobot", {"solver_options": {}},
     "config.env_options.solver_options: mp_cargorobot is a pure-JAX env and takes no solver_options; "
     "allowed keys: none (mp_cargorobot takes no options)"),
])
def test_physics_option_on_a_pure_jax_env_says_it_takes_none(env, options, expected):
    assert _error(Config(env=env, env_options=options)) == expected


def test_registry_make_checks_keys_and_stays_a_type_error():
    with pytest.raises(ConfigError, match=r"unknown key 'dpth' for mp_ftn; allowed: depth, gamma") as info:
        envs.make("mp_ftn", dpth=5)
    assert isinstance(info.value, TypeError)  # what Python gives an unexpected keyword argument
    with pytest.raises(ConfigError, match=r"^config\.env: got 'mp_nope'; allowed: .*mp_ftn"):
        envs.make("mp_nope")


def test_options_are_the_factory_signatures():
    assert envs.options_of("mp_ftn") == ("depth", "gamma")
    assert envs.options_of("mp_cargorobot") == ()
    for name in envs.MUJOCO_ENVS:  # the list the pure-JAX message relies on cannot drift
        assert set(envs.options_of(name)) == set(envs.PHYSICS_OPTIONS), name


# ---- option values --------------------------------------------------------------------------
@pytest.mark.parametrize("env, options, expected", [
    ("mp_ftn", {"depth": 4}, "config.env_options.depth: got 4; allowed: 5, 6, 7"),
    ("mp_ftn", {"depth": 6.0}, "config.env_options.depth: got 6.0; allowed: 5, 6, 7"),
    ("mp_ftn", {"gamma": 1.5}, "config.env_options.gamma: got 1.5; allowed: a number in (0, 1]"),
    ("mp_ftn", {"gamma": 0}, "config.env_options.gamma: got 0; allowed: a number in (0, 1]"),
    ("mp_halfcheetah", {"backend": "warp"}, "config.env_options.backend: got 'warp'; allowed: auto, mjx, mujoco"),
    ("mp_hopper", {"nthread": 0}, "config.env_options.nthread: got 0; allowed: None (all cores) or an integer >= 1"),
    ("mp_hopper", {"nthread": 1.5}, "config.env_options.nthread: got 1.5; allowed: None (all cores) or an integer >= 1"),
    ("mp_swimmer", {"native_call": "ctypes"},
     "config.env_options.native_call: got 'ctypes'; allowed: auto, ffi, callback"),
    ("mp_walker", {"solver_preset": "tuned"},
     "config.env_options.solver_preset: got 'tuned'; allowed: faithful (default: MJX tracks MuJoCo C), fast "
     "(throughput-tuned), xml (the XML's <option>)"),
    ("mp_pusher", {"solver_preset": None}, "config.env_options.solver_preset: got None; allowed: faithful"),
    ("mp_pusher", {"solver_preset": "fast", "solver_options": {"iterations": 0}},
     "config.env_options.solver_options.iterations: got 0; allowed: an integer >= 1"),
])
def test_option_values_are_range_checked(env, options, expected):
    assert _error(Config(env=env, env_options=options)).startswith(expected)


@pytest.mark.parametrize("solver_options, expected", [
    ({"iterations": -1}, "solver_options.iterations: got -1; allowed: an integer >= 1"),
    ({"iterations": 0}, "solver_options.iterations: got 0; allowed: an integer >= 1"),
    ({"iterations": 2.5}, "solver_options.iterations: got 2.5; allowed: an integer >= 1"),
    ({"ls_iterations": 0}, "solver_options.ls_iterations: got 0; allowed: an integer >= 1"),
    ({"timestep": 0.0}, "solver_options.timestep: got 0.0; allowed: a number > 0"),
    ({"timestep": float("nan")}, "solver_options.timestep: got nan; allowed: a number > 0"),
    ({"tolerance": -1e-8}, "solver_options.tolerance: got -1e-08; allowed: a number >= 0"),
    ({"ls_tolerance": "small"}, "solver_options.ls_tolerance: got 'small'; allowed: a number >= 0"),
    ({"solver": "PGS"}, "solver_options.solver: got 'PGS'; allowed: CG (1), NEWTON (2)"),
    ({"solver": 0}, "solver_options.solver: got 0; allowed: CG (1), NEWTON (2)"),
    ({"cone": 2}, "solver_options.cone: got 2; allowed: PYRAMIDAL (0), ELLIPTIC (1)"),
    ({"integrator": "implicit"}, "solver_options.integrator: got 'implicit'; allowed: EULER (0), RK4 (1), IMPLICITFAST (3)"),
    ({"disableflags": -1}, "solver_options.disableflags: got -1; allowed: an integer in [0, "),
    ({"iters": 3}, "solver_options: unknown key 'iters'; allowed: iterations, ls_iterations, timestep, solver, "
                   "cone, integrator, tolerance, ls_tolerance, disableflags"),
    (5, "solver_options: got 5; allowed: None (the env's defaults) or a dict of mjOption fields"),
])
def test_solver_options_are_range_checked(solver_options, expected):
    message = _error(Config(env="mp_halfcheetah", env_options={"solver_options": solver_options}))
    assert message.startswith("config.env_options." + expected)


def test_valid_solver_options_apply_by_name_or_value():
    from envs.mujoco_base import load_model

    model = load_model("half_cheetah.xml", {"iterations": 2, "ls_iterations": 3, "timestep": 0.005, "tolerance": 0,
                                            "solver": "newton", "cone": "mjCONE_ELLIPTIC", "integrator": 1,
                                            "disableflags": 2})
    opt = model.opt
    assert (opt.iterations, opt.ls_iterations, opt.timestep, opt.tolerance) == (2, 3, 0.005, 0.0)
    assert (opt.solver, opt.cone, opt.integrator) == (2, 1, 1) and opt.disableflags & 2


# ---- solver presets ------------------------------------------------------------------------
SOLVER_KEYS = ("iterations", "ls_iterations", "tolerance", "ls_tolerance", "timestep", "solver", "cone", "integrator",
               "disableflags")
# The settings every MP-MuJoCo run used before issue 16 (and the committed grid): the "fast" preset.
FAST = {"mp_halfcheetah": (3, 4), "mp_hopper": (3, 4), "mp_walker": (4, 4), "mp_swimmer": (2, 4),
        "mp_pusher": (2, 4), "mp_humanoid": (2, 4)}
# "faithful" (the default): the XML's own settings with 8 line-search iterations instead of MuJoCo's 50
# (docs/fidelity.md §3: with 8, MuJoCo C steps the XML's trajectories bit for bit on the measured episodes).
FAITHFUL_LS_ITERATIONS = 8


@pytest.mark.parametrize("name", envs.MUJOCO_ENVS)
def test_solver_presets_resolve_over_the_xml(name):
    """"xml" is the file's own settings (MuJoCo loading the file is the oracle); "fast" the
    pre-issue-16 iteration counts over them; "faithful" (the default) the XML's with 8
    line-search iterations (no fewer Newton iterations, no looser tolerance); ``solver_options`` set single fields on
    top of any preset; the ``mujoco`` backend loads the same settings."""
    import mujoco

    from envs.mujoco_base import brax_asset

    got = envs.make(name, solver_preset="xml")
    xml = mujoco.MjModel.from_xml_path(brax_asset(got.xml)).opt
    assert all(np.all(getattr(got.mj_model.opt, k) == getattr(xml, k)) for k in SOLVER_KEYS)
    opt = lambda **o: envs.make(name, **o).mj_model.opt  # noqa: E731
    fast = opt(solver_preset="fast")
    assert (fast.iterations, fast.ls_iterations) == FAST[name]
    assert (fast.tolerance, fast.timestep, fast.solver) == (xml.tolerance, xml.timestep, xml.solver)
    default = opt()
    assert (default.iterations, default.ls_iterations) == (xml.iterations, FAITHFUL_LS_ITERATIONS)
    assert (default.tolerance, default.ls_tolerance) == (xml.tolerance, xml.ls_tolerance)
    assert (default.timestep, default.solver, default.cone, default.integrator) == \
           (xml.timestep, xml.solver, xml.cone, xml.integrator)
    over = opt(solver_preset="fast", solver_options={"iterations": 7})
    assert (over.iterations, over.ls_iterations) == (7, FAST[name][1])
    native = envs.make(name, solver_preset="fast", backend="mujoco", nthread=1, native_call="callback").native.model
    assert (native.opt.iterations, native.opt.ls_iterations) == FAST[name]


@pytest.mark.parametrize("name", envs.MUJOCO_ENVS)
def test_faithful_is_the_xmls_physics_in_mujoco_c(name):
    """MuJoCo C (the oracle, no JAX) steps the same trajectories with "faithful" as with the
    XML's own settings: 4 episodes of 100 control steps from noisy reset states under uniform
    random controls, on seeds the benchmark does not use (docs/fidelity.md §3: the line search
    never needs more than 8 iterations there)."""
    import mujoco

    faithful, xml = envs.make(name).mj_model, envs.make(name, solver_preset="xml").mj_model
    skip = envs.make(name).frame_skip
    rng = np.random.default_rng(2026)
    lo, hi = xml.actuator_ctrlrange[:, 0], xml.actuator_ctrlrange[:, 1]
    for _ in range(4):
        qpos = xml.qpos0 + rng.uniform(-0.1, 0.1, xml.nq)
        qvel = rng.uniform(-0.1, 0.1, xml.nv)
        ctrls = rng.uniform(lo, hi, (100, xml.nu))
        traj = []
        for model in (faithful, xml):
            data = mujoco.MjData(model)
            data.qpos[:], data.qvel[:] = qpos, qvel
            out = []
            for ctrl in ctrls:
                data.ctrl[:] = ctrl
                mujoco.mj_step(model, data, nstep=skip)
                out.append(np.concatenate([data.qpos, data.qvel]))
            traj.append(np.array(out))
        np.testing.assert_allclose(traj[0], traj[1], rtol=0, atol=1e-9, err_msg=name)


def test_results_record_the_resolved_solver_settings():
    """``problem.solver`` (results.json's ``problem.solver``) holds the preset and the
    model's own fields; a run recorded without it (before presets) replays on "fast"."""
    problem = build_problem(Config(env="mp_swimmer", env_options={"solver_preset": "fast",
                                                                   "solver_options": {"tolerance": 1e-6}}))
    solver = problem.solver
    assert solver["preset"] == "fast" and (solver["iterations"], solver["ls_iterations"]) == FAST["mp_swimmer"]
    assert solver["tolerance"] == 1e-6 and solver["solver"] == "NEWTON" and solver["ls_iterations"] == 4
    assert build_problem(Config(env="mp_swimmer")).solver["preset"] == "faithful"
    assert build_problem(Config(env="mp_cargorobot")).solver is None
    assert envs.recorded_options("mp_hopper", {"backend": "mujoco"}) == {"backend": "mujoco", "solver_preset": "fast"}
    assert envs.recorded_options("mp_hopper", {"solver_options": {}}) == {"solver_options": {}, "solver_preset": "xml",
                                                                          "backend": "mjx"}
    assert envs.recorded_options("mp_hopper", {"backend": "mujoco"}, {"preset": "faithful"}) == {
        "backend": "mujoco", "solver_preset": "faithful"}
    assert envs.recorded_options("mp_hopper", {"backend": "mjx", "solver_preset": "xml"}) == {
        "backend": "mjx", "solver_preset": "xml"}
    assert envs.recorded_options("mp_ftn", {"depth": 5}) == {"depth": 5}


def test_pick_pins_the_runs_solver_preset(tmp_path):
    """A run folder's env options, as ``pick`` reads them for policy files, name the preset the
    run stepped: its ``problem.solver`` record, or "fast" for a run recorded before presets."""
    import json

    from mppn_jax.tools.pick import load_run

    names = ["forward_speed", "vertical_speed", "pitch", "energy"]
    z = dict(objectives=np.zeros((2, 4)), params=np.zeros((2, 3)), archive_objectives=np.zeros((2, 4)),
             archive_params=np.zeros((2, 3)), consensus_indices=np.array([0]))
    np.savez(tmp_path / "front.npz", **z)
    config = Config(env="mp_hopper", env_options={"backend": "mujoco"}).to_dict()
    for problem, preset in (({"objective_names": names}, "fast"),
                            ({"objective_names": names, "solver": {"preset": "faithful", "iterations": 4}}, "faithful")):
        (tmp_path / "results.json").write_text(json.dumps({"config": config, "problem": problem}))
        assert load_run(str(tmp_path)).config["env_options"] == {"backend": "mujoco", "solver_preset": preset}


# ---- horizon ----------------------------------------------------------------------------------
@pytest.mark.parametrize("depth, horizon", [(5, 3), (5, 4), (7, 6)])
def test_ftn_horizon_below_the_leaf_is_refused(no_compile, depth, horizon):
    message = _error(Config(env="mp_ftn", env_options={"depth": depth}, horizon=horizon))
    assert message == (f"config.horizon: got {horizon}; allowed: None (the env's default, {depth}) or an integer "
                       f">= {depth} for mp_ftn depth {depth} (a leaf is {depth} steps away)")
    with pytest.raises(ConfigError, match=r"^config\.horizon: got"):
        ev.evolve(Config(env="mp_ftn", env_options={"depth": depth}, horizon=horizon, progress=False))


def test_valid_options_and_horizons_build_a_problem():
    assert envs.make("mp_ftn", depth=5).min_horizon == 5
    for horizon in (None, 5, 9):
        problem = build_problem(Config(env="mp_ftn", env_options={"depth": 5, "gamma": 0.9}, horizon=horizon))
        assert problem.horizon == (5 if horizon is None else horizon)
    assert build_problem(Config(env="mp_cargorobot", env_options={}, horizon=1)).horizon == 1


# ---- through the CLI --------------------------------------------------------------------------
@pytest.mark.parametrize("args, expected", [
    (["--env-option", "dpth=5"], "config.env_options: unknown key 'dpth' for mp_ftn; allowed: depth, gamma"),
    (["--backend", "mujoco"],
     "config.env_options.backend: mp_ftn is a pure-JAX env and takes no backend; allowed keys: depth, gamma"),
    (["--env-option", "depth=8"], "config.env_options.depth: got 8; allowed: 5, 6, 7 (mp_ftn's tree depths)"),
    (["--env-option", "depth=5", "--horizon", "3"],
     "config.horizon: got 3; allowed: None (the env's default, 5) or an integer >= 5 for mp_ftn depth 5 "
     "(a leaf is 5 steps away)"),
])
def test_cli_exits_2_with_one_line(no_compile, tmp_path, capsys, args, expected):
    code = main(["run", "--env", "mp_ftn", *args, "--no-progress", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert [line for line in err.splitlines() if line.strip()] == ["error: " + expected], err
    assert re.fullmatch(r"error: config\.\S+: .*allowed.*\n", err)
