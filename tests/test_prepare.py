"""The public seam ``prepare(config) -> Run``: its pieces, run by hand, give ``evolve``'s result
bit for bit, and every check happens before anything compiles."""

from __future__ import annotations

import chex
import numpy as np
import pytest

from mppn_jax import Config, ConfigError, Run, evolve, prepare, zdt1
from mppn_jax import CompileCache

CONFIG = Config(env="zdt1", population_size=8, generations=5, archive_size=8, progress=False, seed=3)


def test_init_chunks_and_front_by_hand_are_evolve_bit_for_bit():
    cache = CompileCache()
    run = prepare(CONFIG, cache=cache)
    assert isinstance(run, Run) and run.config.is_resolved
    key_init, loop_key = run.keys()
    state, loop_key = run.place(run.init(key_init), loop_key)
    state, loop_key, m1 = run.chunk(state, loop_key, 2)  # chunks of 2 and 3: any cut gives the same run
    state, loop_key, m2 = run.chunk(state, loop_key, 3)
    reference = evolve(CONFIG, cache=cache)
    np.testing.assert_array_equal(np.asarray(state.population), reference.population)
    np.testing.assert_array_equal(np.concatenate([np.asarray(m1["mphv"])[:2], np.asarray(m2["mphv"])[:3]]),
                                  reference.history["mphv"])
    mask, consensus, _ = run.front(state)
    np.testing.assert_array_equal(np.asarray(state.fitness)[np.asarray(mask)], reference.front_objectives)
    assert cache.compiles == 3  # init, chunk, front: evolve reused every one of them


def test_state_template_is_the_states_shapes_without_compiling():
    cache = CompileCache()
    run = prepare(CONFIG, cache=cache)
    template = run.state_template()
    assert cache.compiles == 0
    chex.assert_trees_all_equal_shapes_and_dtypes(template, run.init())


def test_every_check_happens_in_prepare_before_compiling(tmp_path):
    cache = CompileCache()
    with pytest.raises(ConfigError, match="metric_weights"):
        prepare(Config(env="mp_ftn", metric_weights=(1.0,), progress=False), cache=cache)
    with pytest.raises(ConfigError, match="config: got None"):
        prepare(None, cache=cache)
    (tmp_path / "results.json").write_text("{}")
    with pytest.raises(ConfigError, match="--overwrite|overwrite"):
        prepare(CONFIG, out_dir=str(tmp_path), cache=cache)
    with pytest.raises(ConfigError, match="resume"):
        prepare(CONFIG, resume=str(tmp_path / "results.json"), cache=cache)
    assert cache.compiles == 0


def test_a_users_problem_and_its_recommendations():
    problem = zdt1(num_params=4)
    run = prepare(CONFIG, problem=problem)
    assert run.problem is problem and run.static.num_params == 4 and run.devices == 1


def test_knobs_are_leaves_a_swept_knob_reuses_the_compiled_chunk():
    cache = CompileCache()
    run = prepare(CONFIG, cache=cache)
    state, loop_key = run.init(), run.keys()[1]
    chunk = run.compile_chunk(state, loop_key)
    swept = prepare(CONFIG.replace(delta_epsilon=0.5, seed=4), cache=cache)
    assert swept.compile_chunk(swept.init(), swept.keys()[1]) is chunk
    assert cache.compiles == 2  # init and chunk, once
