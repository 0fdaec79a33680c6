"""What the peers table's stages share (``run.py``'s engines, train and agree, ``table.py``): the
budget of a cell, where its files are, the env's problem and a record's scores.
"""

from __future__ import annotations

import json
import os

import numpy as np

from benchmarks.peers import score
from benchmarks.quality import experiments

ENGINES = ("mppn", "nsga2", "cnsga2")
HORIZON = 1000
POPULATION = 16
GENERATIONS = 1
# Every env step the engine takes: the initial population twice (the observation statistics,
# then its evaluation: the MP-MuJoCo envs' recommended obs_norm), then one per generation.
STEPS = (GENERATIONS + 2) * POPULATION * HORIZON  # 48 000
experiments.PRESETS["peers"] = {"population_size": POPULATION, "generations": GENERATIONS, "horizon": HORIZON}
DEFAULT_ENVS = ("mp_halfcheetah", "mp_hopper")


def cell_base(out: str, env_name: str, method: str, seed: int) -> str:
    return os.path.join(out, "cells", experiments.cell_name(env_name, method, seed))


def problem_of(env_name: str):
    """``(env, options, partition, low, high, objective names, party names)`` of a grid env name."""
    import envs

    env, options = experiments.env_config(env_name, "mujoco")
    e = envs.make(env, **options)
    return (env, options, tuple(tuple(p) for p in e.partition), np.asarray(e.low, float), np.asarray(e.high, float),
            list(e.objective_names), list(e.party_names))


def mppn_epsilon(out: str, env_name: str, seed: int):
    """The final ε of the ``mppn`` cell of ``env_name`` and ``seed`` in OUT, or ``None``."""
    path = cell_base(out, env_name, "mppn", seed) + ".json"
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)["epsilon"]


def scored(record: dict, epsilon) -> dict:
    """``record`` with the scores of its ``fitness`` (the policies re-evaluated) at ``epsilon``."""
    s = score.score(np.asarray(record["fitness"], float), record["partition"], record["low"], record["high"],
                    epsilon, 0.5)
    front = np.asarray(record["fitness"], float)[s["front_indices"]]
    return {**record, **{k: s[k] for k in ("mphv", "mpsp", "hv", "jain", "front_size", "consensus_size",
                                           "consensus_mphv", "consensus_indices")},
            "epsilon": None if epsilon is None else list(map(float, epsilon)), "front_objectives": front.tolist()}
