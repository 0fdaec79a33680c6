"""One resumable grid cell run in chunks through the package's own seam (``prepare(config)``: the
run's init, chunk and front, exactly what ``evolve`` runs), shared by the grids that record an
anytime curve (``pg_variation.py``, ``anytime.py``).

After every chunk the cell's checkpoint (state, loop key, history) and its curve (front MPHV and
the population's best forward speed against env steps and wall seconds) are written to its
folder, so a cell stopped at any point resumes to the same bits. The fastest member is never
MP-dominated, so the curve's best speed is the front's.
"""

from __future__ import annotations

import json
import os
import time
from typing import Dict, Optional

import numpy as np


def finished(out: str, name: str) -> Optional[dict]:
    """The cell's summary ``OUT/cells/<name>.json`` when it has one (the cell is done)."""
    path = os.path.join(out, "cells", name + ".json")
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def write_summary(out: str, name: str, doc: dict) -> dict:
    from mppn_jax.runner.checkpoint import atomic_write_json

    atomic_write_json(os.path.join(out, "cells", name + ".json"), doc)
    return doc


class Cell:
    """A cell's run, state and curve; resumed from ``folder`` when it holds a checkpoint.

    Attributes:
        run: ``prepare(config)``.
        state, loop_key: where the run stands.
        history: per-generation metrics so far (lists of chunks).
        curve: ``generation``, ``env_steps``, ``mphv``, ``best_speed``, ``wall_s`` lists and the
            ``init_s``, ``compile_s``, ``run_s`` totals; callers may keep more keys in it.
        resumed: whether the cell continued from a checkpoint.
    """

    def __init__(self, config, folder: str):
        import jax

        from mppn_jax import prepare
        from mppn_jax.runner import checkpoint as ckpt

        os.makedirs(folder, exist_ok=True)
        self.config, self.folder = config, folder
        self.run = run = prepare(config)
        self._state_path, self._curve_path = os.path.join(folder, "checkpoint.npz"), os.path.join(folder, "curve.json")
        self.speed = list(run.problem.objective_names).index("forward_speed")
        key_init, loop_key = run.keys()
        self.resumed = os.path.exists(self._state_path)
        if self.resumed:
            state, key, hist, _ = ckpt.load_checkpoint(self._state_path, run.state_template())
            loop_key = jax.numpy.asarray(key, dtype=loop_key.dtype)
            self.history = {k: [np.asarray(v)] for k, v in hist.items()}
            with open(self._curve_path) as fh:
                self.curve = json.load(fh)
        else:
            t0 = time.perf_counter()
            state = jax.block_until_ready(run.compile_init()(key_init, run.knobs, run.epsilon_init))
            self.history = {}
            self.curve = {"generation": [], "env_steps": [], "mphv": [], "best_speed": [], "wall_s": [],
                          "init_s": time.perf_counter() - t0, "compile_s": 0.0, "run_s": 0.0}
        self.state, self.loop_key = run.place(state, loop_key)
        t0 = time.perf_counter()
        self._chunk = run.compile_chunk(self.state, self.loop_key)
        self.curve["compile_s"] = self.curve["compile_s"] or time.perf_counter() - t0

    @property
    def done(self) -> int:
        return int(self.state.generation)

    def env_steps(self, generation: int) -> int:
        """Env steps the run has taken after ``generation`` generations (results.json's count)."""
        from mppn_jax.runner.result import env_steps

        run = self.run
        return env_steps(run.config, run.static, run.problem.horizon, generation)["env_steps"]

    def wall(self) -> float:
        c = self.curve
        return c["init_s"] + c["compile_s"] + c["run_s"]

    def hist(self) -> Dict[str, np.ndarray]:
        return {k: np.concatenate(v) for k, v in self.history.items()}

    def advance(self, n: int) -> Dict[str, np.ndarray]:
        """``n`` more generations, a point of the curve, the checkpoint and curve written; returns
        the chunk's per-generation metrics."""
        import jax

        from mppn_jax.runner import checkpoint as ckpt
        from mppn_jax.runner.runfiles import versions

        t0 = time.perf_counter()
        self.state, self.loop_key, buf = self._chunk(self.state, self.loop_key, self.run.knobs, np.int32(n))
        rows = {k: np.asarray(v)[:n] for k, v in jax.device_get(buf).items()}
        c = self.curve
        c["run_s"] += time.perf_counter() - t0
        for k, v in rows.items():
            self.history.setdefault(k, []).append(v)
        fit, valid = np.asarray(self.state.fitness), np.asarray(self.state.valid)
        c["generation"].append(self.done)
        c["env_steps"].append(self.env_steps(self.done))
        c["mphv"].append(float(rows["mphv"][-1]))
        c["best_speed"].append(float(np.max(np.where(valid, fit[:, self.speed], -np.inf))))
        c["wall_s"].append(self.wall())
        ckpt.save_checkpoint(self._state_path, self.state, self.loop_key, self.hist(),
                             json.dumps(self.config.to_dict()), versions())
        self.save_curve()
        return rows

    def save_curve(self) -> None:
        from mppn_jax.runner.checkpoint import atomic_write_json

        atomic_write_json(self._curve_path, self.curve)
