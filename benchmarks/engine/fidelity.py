"""MJX against MuJoCo C on fresh episodes, per env and solver setting (docs/fidelity.md §3).

For every env and setting (a named ``solver_preset``, or a candidate: ``solver_options`` on top
of the XML's ``<option>``), ``--episodes`` reset draws for each of two action kinds, ``--horizon``
control steps:

* ``random``: uniform in the action box ``[-1, 1]`` at every step;
* ``smooth``: one sinusoid per actuator, frequency U(0.5, 2) Hz of simulated time, phase U(0, 2π),
  amplitude U(0.5, 1).

MJX (float32, the episodes ``vmap``-ed: one compile per env and setting) is compared with MuJoCo
C (float64) stepping the same model from MJX's reset state under the same controls. Per episode
and checkpoint t (20 and ``--horizon`` steps): the largest ``|Δqpos|`` and ``|Δqvel|`` over the
first t control steps; an episode is *past tolerance* when that exceeds 1e-3 (qpos) or 1e-2
(qvel), the fidelity test's tolerances, counted for qpos and qvel separately (a NaN counts as
past). Two MuJoCo C references beside it, from the same episodes:

* ``chaos``: C against itself from a ``1e-7`` perturbation of every reset coordinate of qpos
  (random sign), same controls: how far any difference that small grows (the chaos floor);
* ``float32``: C against itself with qpos and qvel rounded to float32 after every physics step:
  what float32 state alone does to the trajectory (MJX rounds every intermediate, too);
* ``drift_from_xml``: C with the setting against C with the XML's own settings.

``--x64`` runs MJX in float64 instead (``jax.enable_x64``), which separates the solvers' own
differences from float32 rounding amplified by chaos.

The reset keys (``SEEDS``) are used nowhere else, in particular not by the tests.

    python benchmarks/engine/fidelity.py --out benchmarks/results/fidelity.json
    python benchmarks/engine/fidelity.py --envs mp_walker --settings xml --candidate it8='{"iterations": 8}' \\
        --out benchmarks/results/fidelity.json --merge
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402

import envs  # noqa: E402
from mppn_jax.runner.prepare import compiler_options  # noqa: E402

TOLERANCE = {"qpos": 1e-3, "qvel": 1e-2}  # the 20-step MJX-vs-C tolerances (tests/test_mujoco_envs.py)
PERTURBATION = 1e-7
# Fresh keys: reset draws, action draws, perturbation signs (no test uses these seeds).
SEEDS = {"reset": 1616, "actions": 1617, "perturbation": 1618}
KINDS = ("random", "smooth")


def episode_actions(env, key, episodes: int, horizon: int) -> np.ndarray:
    """``(len(KINDS) * episodes, horizon, nu)`` actions in ``[-1, 1]``: ``episodes`` uniform
    random sequences, then ``episodes`` smooth ones (per-actuator sinusoids)."""
    nu = env.action_size
    k_rand, k_freq, k_phase, k_amp = jax.random.split(key, 4)
    rand = jax.random.uniform(k_rand, (episodes, horizon, nu), minval=-1.0, maxval=1.0)
    freq = jax.random.uniform(k_freq, (episodes, 1, nu), minval=0.5, maxval=2.0)  # Hz
    phase = jax.random.uniform(k_phase, (episodes, 1, nu), maxval=2 * np.pi)
    amp = jax.random.uniform(k_amp, (episodes, 1, nu), minval=0.5, maxval=1.0)
    t = (jnp.arange(horizon, dtype=jnp.float32) * env.dt)[None, :, None]  # seconds
    smooth = amp * jnp.sin(2 * np.pi * freq * t + phase)
    return np.asarray(jnp.concatenate([rand, smooth]), np.float32)


def mjx_rollouts(env, keys, actions):
    """MJX: reset with each key, then the actions. Returns ``(qpos0 (E, nq), qvel0 (E, nv),
    qpos (E, T, nq), qvel (E, T, nv), ctrl (E, T, nu))``, all numpy."""

    def one(key, acts):
        data = env.reset(key).data

        def body(d, a):
            ctrl = env.ctrl_from_action(a)  # float32, exact in float64 (C's, and MJX's under --x64)
            d = env.physics_step(d, ctrl.astype(d.qpos.dtype))
            p = env.physics(d)
            return d, (p.qpos, p.qvel, ctrl)

        p0 = env.physics(data)
        return p0.qpos, p0.qvel, jax.lax.scan(body, data, acts)[1]

    fn = jax.jit(jax.vmap(one)).lower(keys, jnp.asarray(actions)).compile(compiler_options=compiler_options())
    q0, v0, (q, v, c) = jax.device_get(fn(keys, jnp.asarray(actions)))
    return q0, v0, q, v, c


def c_rollouts(model, frame_skip, qpos0, qvel0, ctrl, float32_state: bool = False):
    """MuJoCo C (float64) from each start under each episode's controls: ``(qpos (E, T, nq),
    qvel (E, T, nv))`` after every control step; with ``float32_state``, qpos and qvel are
    rounded to float32 after every physics step."""
    data = mujoco.MjData(model)
    qs, vs = [], []
    for q0, v0, cs in zip(qpos0, qvel0, ctrl):
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = np.asarray(q0, np.float64), np.asarray(v0, np.float64)
        mujoco.mj_forward(model, data)
        q, v = [], []
        for c in cs:
            data.ctrl[:] = np.asarray(c, np.float64)
            if float32_state:
                for _ in range(frame_skip):
                    mujoco.mj_step(model, data)
                    data.qpos[:], data.qvel[:] = data.qpos.astype(np.float32), data.qvel.astype(np.float32)
            else:
                mujoco.mj_step(model, data, nstep=frame_skip)
            q.append(data.qpos.copy())
            v.append(data.qvel.copy())
        qs.append(q)
        vs.append(v)
    return np.asarray(qs), np.asarray(vs)


def gap_stats(a, b, horizon: int, episodes: int) -> dict:
    """Per kind and field: at each checkpoint, episodes past tolerance and the max / median over
    episodes of the largest ``|Δ|`` up to it. ``a``, ``b``: ``{"qpos": (E, T, n), "qvel": ...}``."""
    out = {}
    checkpoints = sorted({min(20, horizon), horizon})
    for field in ("qpos", "qvel"):
        gap = np.max(np.abs(np.asarray(a[field], np.float64) - b[field]), axis=-1)  # (E, T)
        gap = np.where(np.isfinite(gap), gap, np.inf)  # a NaN state is as far as it gets
        for i, kind in enumerate(KINDS):
            g = gap[i * episodes:(i + 1) * episodes]
            rec = out.setdefault(kind, {}).setdefault(field, {})
            for t in checkpoints:
                upto = np.max(g[:, :t], axis=1)  # (episodes,)
                rec[f"past_{t}"] = int(np.sum(upto > TOLERANCE[field]))
                rec[f"max_{t}"] = float(np.max(upto))
                rec[f"median_{t}"] = float(np.median(upto))
                rec[f"episodes_{t}"] = [float(f"{x:.3g}") for x in upto]  # 3 digits: a short file
    return out


def make_env(name: str, setting: str, candidates: dict):
    if setting in candidates:
        return envs.make(name, backend="mjx", solver_preset="xml", solver_options=candidates[setting])
    return envs.make(name, backend="mjx", solver_preset=setting)


def measure(name: str, setting: str, candidates: dict, episodes: int, horizon: int, x64: bool = False) -> dict:
    """The record of one env and setting (see the module docstring)."""
    env = make_env(name, setting, candidates)
    keys = jax.random.split(jax.random.PRNGKey(SEEDS["reset"]), 2 * episodes)
    actions = episode_actions(env, jax.random.PRNGKey(SEEDS["actions"]), episodes, horizon)
    t0 = time.perf_counter()
    if x64:
        with jax.enable_x64(True):
            q0, v0, q, v, ctrl = mjx_rollouts(make_env(name, setting, candidates), keys, actions)
    else:
        q0, v0, q, v, ctrl = mjx_rollouts(env, keys, actions)
    mjx_s = time.perf_counter() - t0
    model, fs = env.mj_model, env.frame_skip
    cq, cv = c_rollouts(model, fs, q0, v0, ctrl)
    signs = np.random.default_rng(SEEDS["perturbation"]).choice([-1.0, 1.0], size=q0.shape)
    pq, pv = c_rollouts(model, fs, np.asarray(q0, np.float64) + PERTURBATION * signs, v0, ctrl)
    fq, fv = c_rollouts(model, fs, q0, v0, ctrl, float32_state=True)
    xml = make_env(name, "xml", {}).mj_model
    xq, xv = c_rollouts(xml, fs, q0, v0, ctrl)
    c = {"qpos": cq, "qvel": cv}
    return {
        "solver_options": env.solver_options, "solver_settings": env.solver_settings, "mjx_dtype": str(q.dtype),
        "episodes_per_kind": episodes, "horizon": horizon, "mjx_compile_and_run_s": mjx_s,
        "mjx_vs_c": gap_stats({"qpos": q, "qvel": v}, c, horizon, episodes),
        "chaos": gap_stats({"qpos": pq, "qvel": pv}, c, horizon, episodes),
        "float32": gap_stats({"qpos": fq, "qvel": fv}, c, horizon, episodes),
        "drift_from_xml": gap_stats({"qpos": xq, "qvel": xv}, c, horizon, episodes),
    }


def summary_line(name: str, setting: str, rec: dict) -> str:
    """One line: episodes past tolerance (qpos/qvel) at each checkpoint, both kinds, and the gaps."""
    parts = [f"{name} {setting} {json.dumps(rec['solver_options'])}:"]
    for what in ("mjx_vs_c", "chaos", "float32"):
        for kind in KINDS:
            r = rec[what][kind]
            cells = [f"{f} past {r[f]['past_20']}/{r[f]['past_' + str(rec['horizon'])]} "
                     f"max {r[f]['max_20']:.1e}/{r[f]['max_' + str(rec['horizon'])]:.1e}" for f in ("qpos", "qvel")]
            parts.append(f"{what}.{kind}[{'; '.join(cells)}]")
    return " ".join(parts)


def markdown_table(doc: dict, settings=("faithful", "fast", "xml")) -> str:
    """docs/fidelity.md's table: per env and setting, episodes past tolerance (random + smooth;
    qpos / qvel) by step 20 and by the horizon, the largest gaps, and the chaos floor beside them."""
    rows = ["| env | setting | past tolerance by step 20 | by step {T} | max gap at 20 | at {T} | chaos floor at 20 "
            "| at {T} | C: drift from the XML's at 20 | at {T} |", "|" + "---|" * 10]
    horizon = None
    for name, recs in doc["envs"].items():
        for setting in [s for s in settings if s in recs]:
            r = recs[setting]
            horizon = t = r["horizon"]
            n = r["episodes_per_kind"]

            def past(what, step, r=r):
                cell = [" + ".join(str(r[what][k][f][f"past_{step}"]) for k in KINDS) for f in ("qpos", "qvel")]
                return f"{cell[0]} / {cell[1]}"

            def worst(what, step, r=r):
                return " / ".join(f"{max(r[what][k][f][f'max_{step}'] for k in KINDS):.0e}" for f in ("qpos", "qvel"))

            opts = ", ".join(f"{k} {v}" for k, v in r["solver_options"].items()) or "XML"
            rows.append(f"| {name} | {setting} ({opts}) | {past('mjx_vs_c', 20)} | {past('mjx_vs_c', t)} "
                        f"| {worst('mjx_vs_c', 20)} | {worst('mjx_vs_c', t)} | {worst('chaos', 20)} "
                        f"| {worst('chaos', t)} | {worst('drift_from_xml', 20)} | {worst('drift_from_xml', t)} |")
    head = "\n".join(rows).replace("{T}", str(horizon))
    return head + (f"\n\nEpisodes: {n} random + {n} smooth per env; cells: qpos / qvel (counts: random + smooth). "
                   if horizon else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(envs.MUJOCO_ENVS), choices=envs.MUJOCO_ENVS)
    ap.add_argument("--settings", nargs="*", default=["faithful", "fast", "xml"],
                    help="named solver presets (faithful, fast, xml) to measure")
    ap.add_argument("--candidate", action="append", default=[], metavar="NAME=JSON",
                    help="also measure solver_options JSON on top of the XML's settings, under NAME")
    ap.add_argument("--episodes", type=int, default=10, help="reset draws per action kind")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--merge", action="store_true", help="update --out's records instead of replacing the file")
    ap.add_argument("--x64", action="store_true", help="MJX in float64 (records named SETTING@x64)")
    ap.add_argument("--table", metavar="JSON", help="only print docs/fidelity.md's table of this result file")
    args = ap.parse_args(argv)
    if args.table:
        with open(args.table, encoding="utf-8") as fh:
            print(markdown_table(json.load(fh), args.settings or ("faithful", "fast", "xml")))
        return 0
    candidates = {}
    for text in args.candidate:
        label, _, spec = text.partition("=")
        candidates[label] = json.loads(spec)
    from mppn_jax.runner.checkpoint import emit_json
    from mppn_jax.runner.runfiles import versions

    doc = {"benchmark": "fidelity", "tolerance": TOLERANCE, "perturbation": PERTURBATION, "seeds": SEEDS,
           "kinds": list(KINDS), "envs": {}}
    if args.merge and args.out and os.path.exists(args.out):
        with open(args.out, encoding="utf-8") as fh:
            doc = json.load(fh)
    for name in args.envs:
        for setting in list(args.settings) + list(candidates):
            rec = measure(name, setting, candidates, args.episodes, args.horizon, args.x64)
            doc["envs"].setdefault(name, {})[setting + ("@x64" if args.x64 else "")] = rec
            print(summary_line(name, setting, rec), file=sys.stderr, flush=True)
    doc["versions"] = versions()
    emit_json(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
