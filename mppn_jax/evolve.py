"""``evolve(config)``: a thin host loop over the jitted generation step (paper Alg. 2).

The loop splits the run key once per generation, calls the compiled step, records the in-loop
metrics, drives the progress bar and writes checkpoints every ``checkpoint_every`` generations.
``evolve(config, resume=path)`` continues from a checkpoint to a result identical to an
uninterrupted run (same config, same seed ⇒ same results).

Everything that can be wrong with the files around a run is checked before anything compiles
(a one-line ``ConfigError``): the checkpoint (missing, truncated, not ours, another config or
version, a target at or below its generation) and the output folder (a file, unwritable, or
already holding a run: refused unless resuming it or ``overwrite=True``). SIGINT / SIGTERM
stop the loop at the next generation boundary and write the checkpoint and results of the
generations done (``final["interrupted"]``); a second signal aborts at once.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import signal
import sys
import tempfile
import threading
import time
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax import checkpoint as ckpt
from mppn_jax import metrics
from mppn_jax.config import Config, ConfigError
from mppn_jax.knobs import resolve
from mppn_jax.engine import make_engine
from mppn_jax.problems import TEST_PROBLEMS, Problem
from mppn_jax.rollout import env_problem

# Fields that may differ between a checkpointed run and the run that resumes it.
RESUMABLE_CHANGES = ("generations", "progress", "checkpoint_every")
# Versions a checkpoint must share with the run that resumes it (bitwise resume needs them).
RESUME_VERSIONS = ("mppn_jax", "jax", "jaxlib", "mujoco")
# Files whose presence marks a folder as holding a run.
RUN_FILES = ("results.json", "checkpoint.npz", "front.npz")


def make_env(config: Config):
    """The env ``config.env`` names (cached per name and options), or ``None`` for a test problem.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    import envs

    if config.env in TEST_PROBLEMS:
        return None
    if config.env not in envs.registered_names():
        raise ConfigError(
            f"config.env: got {config.env!r}; allowed: "
            f"{' | '.join(sorted(envs.registered_names()) + sorted(TEST_PROBLEMS))}"
        )
    key = json.dumps([config.env, config.env_options], sort_keys=True, default=str)
    if key not in _ENVS:
        try:
            _ENVS[key] = envs.make(config.env, **config.env_options)
        except ConfigError:  # the env's own: names the option and its allowed values
            raise
        except TypeError as e:
            raise ConfigError(f"config.env_options: {e}") from None
        except ValueError as e:
            raise ConfigError(f"config.env_options: {e}") from None
    return _ENVS[key]


def resolve_defaults(config: Config) -> Config:
    """``config`` with its env-family fields (``policy``, ``obs_norm``, ``variation``, ``F``,
    ``CR``, ``sigma``) filled from the env's ``recommended`` settings where they are ``None``."""
    if config.is_resolved:
        return config
    env = make_env(config)
    return config.with_defaults(getattr(env, "recommended", None) if env is not None else None)


def build_problem(config: Config) -> Problem:
    """The problem a config names: a registered env (with its policy) or a test problem.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    config = resolve_defaults(config)
    env = make_env(config)
    if env is None:
        try:
            return TEST_PROBLEMS[config.env](**config.env_options)
        except TypeError as e:
            raise ConfigError(f"config.env_options: {e}") from None
    low = getattr(env, "min_horizon", 1)
    if config.horizon is not None and config.horizon < low:
        why = getattr(env, "min_horizon_reason", "")
        raise ConfigError(
            f"config.horizon: got {config.horizon}; allowed: None (the env's default, {env.default_horizon}) "
            f"or an integer >= {low} for {env.name}{' ' + why if why else ''}"
        )
    problem = env_problem(
        env,
        horizon=config.horizon,
        episodes_per_member=config.episodes_per_member,
        hidden_sizes=config.hidden_sizes,
        activation=config.activation,
        init_scale=config.init_scale,
        policy=config.policy,
    )
    problem.info["recommended"] = dict(getattr(env, "recommended", {}))
    return problem


# Runs that differ only in seed, generations or numeric knobs reuse one problem, one engine
# and one compiled step (tests, seed sweeps): keyed by the structural config fields.
_PROBLEM_FIELDS = ("env", "env_options", "horizon", "episodes_per_member", "hidden_sizes", "activation", "init_scale",
                   "policy")
_ENVS: Dict[str, Any] = {}
_PROBLEMS: Dict[str, Problem] = {}
_ENGINES: Dict[Any, tuple] = {}
_COMPILED: Dict[Any, Any] = {}


def _cached_problem(config: Config) -> Problem:
    config = resolve_defaults(config)
    d = config.to_dict()
    key = json.dumps({k: d[k] for k in _PROBLEM_FIELDS}, sort_keys=True)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = build_problem(config)
    return _PROBLEMS[key]


def uses_devices(problem: Problem) -> int:
    """Local devices a problem's generation step spans: all of them, except for problems whose
    evaluation cannot be split (the ``mujoco`` backend's ``pure_callback`` fallback), which keep
    one device (a replicated state would make the other devices wait at a collective for the
    whole rollout, and XLA aborts waits longer than 40 s)."""
    return jax.local_device_count() if problem.info.get("shardable", True) else 1


def jitted_engine(static, problem: Problem):
    """``(engine, init, step, front)`` jitted once per (problem, static); with several local
    devices the state outputs are replicated (the rollout inside is sharded)."""
    key = (id(problem), static)
    if key not in _ENGINES:
        engine = make_engine(static, problem)
        # With several local devices the rollout is sharded inside the step; the state itself
        # stays replicated so every generation sees the same input shardings (one compile).
        out = replicated_sharding() if uses_devices(problem) > 1 else None
        _ENGINES[key] = (
            engine,
            jax.jit(engine.init, out_shardings=out),
            jax.jit(engine.step, out_shardings=out),
            jax.jit(engine.front),
            problem,
        )
    return _ENGINES[key][:4]


def replicated_sharding():
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()), ("members",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def compiler_options():
    """XLA options for our compiles. On CPU:

    * the fusion emitters are off: with them, vmapped MJX kinematics of long chains
      (MP-Pusher) ran ~2000x slower (jax-ml/jax#33761, google-deepmind/mujoco#2957), and
      compiles take about twice as long;
    * XLA's YNNPACK fusions are off: they wrap the many tiny per-member products of a vmapped
      MJX step in library calls, and the MP-HalfCheetah rollout at N = 256 ran 1.31x faster
      without them (the ``mujoco`` backend's MLP is not slower);
    * Eigen's matrix products run on the calling thread, not on XLA's intra-op thread pool:
      the rollout already keeps every core busy (one device per core), and handing each of
      the many small per-member products of a vmapped MJX step to the pool cost more than the
      product (MJX rollouts at N = 256: MP-HalfCheetah 1.32x faster, MP-Hopper 1.59x).
    """
    if jax.default_backend() != "cpu":
        return None
    return {
        "xla_cpu_use_fusion_emitters": False,
        "xla_cpu_experimental_ynn_fusion_type": "",
        "xla_cpu_multi_thread_eigen": False,
    }


def _compiled(fn, tag, static, problem: Problem, *args):
    shapes = tuple((x.shape, str(x.dtype)) for x in jax.tree_util.tree_leaves(args))
    cache_key = (tag, id(problem), static, shapes)
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = fn.lower(*args).compile(compiler_options=compiler_options())
    return _COMPILED[cache_key]


@dataclasses.dataclass
class Result:
    """What a run returns (SPEC §6).

    Attributes:
        config: the run config, with the env-family defaults filled in.
        problem: the problem that was optimised.
        population, fitness, valid: final population ``(N, D)``, raw objectives ``(N, M)``, mask.
        front_params, front_objectives: ``front``, the scored set: the unique valid
            MP-non-dominated members of the final population (raw objectives).
        consensus_indices: rows of ``front`` that every party accepts at the final ε (the
            negotiated consensus; may be empty).
        archive_params, archive_objectives: MP-non-dominated archive.
        final: final metrics (mphv, mpsp, hv, sp of ``front``; consensus_size, consensus_mphv;
            epsilon, joint_size, jain, ...).
        history: per-generation metrics, arrays with a leading generation axis.
        timing: compile and run seconds.
        flops: XLA cost analysis of the generation step and of the run.
        front_norm, archive_norm: with ``obs_norm``, each row's observation normaliser
            (``{"mean": (F, obs), "std": (F, obs)}``): a policy is its parameters *and* these.
        obs_stats: with ``obs_norm``, the run's running statistics (``count``, ``mean``, ``var``).
    """

    config: Config
    problem: Problem
    population: np.ndarray
    fitness: np.ndarray
    valid: np.ndarray
    front_params: np.ndarray
    front_objectives: np.ndarray
    archive_params: np.ndarray
    archive_objectives: np.ndarray
    final: Dict[str, Any]
    history: Dict[str, np.ndarray]
    timing: Dict[str, float]
    flops: Dict[str, Optional[float]]
    consensus_indices: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,), np.int64))
    front_norm: Optional[Dict[str, np.ndarray]] = None
    archive_norm: Optional[Dict[str, np.ndarray]] = None
    obs_stats: Optional[Dict[str, Any]] = None

    @property
    def consensus_params(self) -> np.ndarray:
        return self.front_params[self.consensus_indices]

    @property
    def consensus_objectives(self) -> np.ndarray:
        return self.front_objectives[self.consensus_indices]

    def to_json(self) -> Dict[str, Any]:
        """The ``results.json`` document."""
        p = self.problem
        return {
            "config": self.config.to_dict(),
            "problem": {
                "name": p.name,
                "objective_names": list(p.objective_names),
                "partition": [list(x) for x in p.partition],
                "party_names": list(p.party_names),
                "low": np.asarray(p.low).tolist(),
                "high": np.asarray(p.high).tolist(),
                "hv_units": "raw" if p.report_raw_units else "normalised",
                "num_params": p.num_params,
                **{k: v for k, v in p.info.items() if isinstance(v, (int, float, str))},
            },
            "final": _jsonable(self.final),
            "history": _jsonable(self.history),
            "front": {"objectives": self.front_objectives.tolist()},
            "consensus": {"objectives": self.consensus_objectives.tolist(),
                          "indices": np.asarray(self.consensus_indices).tolist()},
            "archive": {"objectives": self.archive_objectives.tolist()},
            "obs_stats": _jsonable(self.obs_stats),
            "timing": self.timing,
            "flops": self.flops,
            "versions": versions(),
        }

    def save(self, out_dir: str) -> None:
        """Write ``results.json``, ``front.npz`` and the plots into ``out_dir`` (atomically)."""
        os.makedirs(out_dir, exist_ok=True)
        ckpt.atomic_write_json(os.path.join(out_dir, "results.json"), self.to_json())
        extra = {}
        for prefix, norm in (("", self.front_norm), ("archive_", self.archive_norm)):
            if norm is not None:
                extra[f"{prefix}obs_mean"], extra[f"{prefix}obs_std"] = norm["mean"], norm["std"]
        ckpt.atomic_savez(
            os.path.join(out_dir, "front.npz"),
            objectives=self.front_objectives,
            params=self.front_params,
            consensus_indices=np.asarray(self.consensus_indices),
            archive_objectives=self.archive_objectives,
            archive_params=self.archive_params,
            objective_names=np.array(self.problem.objective_names),
            **extra,
        )
        from mppn_jax import plots

        plots.save_all(self, out_dir)


def versions() -> Dict[str, str]:
    import mujoco

    from mppn_jax import __version__

    return {
        "mppn_jax": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else "",
        "mujoco": mujoco.__version__,
        "backend": jax.default_backend(),
        "devices": str(jax.devices()),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpus": os.cpu_count(),
    }


def _cpu_model() -> str:
    """The CPU's model name (benchmark figures differ by machine, not just by core count)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _plain(x):
    """A metric as a Python number or list (not a 0-d numpy array)."""
    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (np.ndarray, jax.Array)):
        return np.asarray(x).tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def true_front_metrics(problem: Problem, weights: np.ndarray) -> Optional[Dict[str, Any]]:
    """MPHV/HV of the problem's known front in the run's units, or ``None``."""
    if problem.true_front is None:
        return None
    f = jnp.asarray(problem.true_front, jnp.float32)
    g = (f - problem.low) / (problem.high - problem.low)
    scale = (
        metrics.raw_hv_scale(problem.low, problem.high, problem.partition)
        if problem.report_raw_units
        else np.ones((problem.num_parties,))
    )
    pm = metrics.front_metrics(
        g, jnp.ones((g.shape[0],), bool), problem.partition, jnp.asarray(weights, jnp.float32),
        raw_scale=jnp.asarray(scale, jnp.float32),
    )
    hv = pm["hv"]
    if problem.true_front_hv is not None:  # exact: a sampled continuous front's HV is low (a staircase)
        hv = jnp.asarray(problem.true_front_hv, jnp.float32) * jnp.asarray(scale, jnp.float32)
    mphv = metrics.mphv(hv, jnp.asarray(weights, jnp.float32))
    return {"mphv": float(mphv), "hv": np.asarray(hv).tolist(), "mpsp": float(pm["mpsp"])}


def check_resume(config: Config, header: Dict[str, Any], path: str) -> None:
    """Refuse a resume the checkpoint cannot serve, before anything compiles.

    Args:
        config: the resolved config of the resuming run.
        header: :func:`checkpoint.read_header` of the checkpoint.
        path: the checkpoint's path (for the message).

    Raises:
        ConfigError: fields other than ``RESUMABLE_CHANGES`` differ, the library versions
            differ, or ``config.generations`` is not above the checkpoint's generation.
    """
    saved = header["config"]
    now = config.to_dict()
    diff = sorted(k for k in now if k not in RESUMABLE_CHANGES and saved.get(k) != now[k])
    mine = versions()
    diff += sorted(f"versions.{k}" for k in RESUME_VERSIONS
                   if k in header["versions"] and header["versions"][k] != mine.get(k))
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} there, {now.get(k)!r} here" for k in diff[:3] if not k.startswith("versions."))
        raise ConfigError(
            f"resume: the checkpoint was written by a different config (fields {diff} differ"
            f"{'; ' + shown if shown else ''}); only {list(RESUMABLE_CHANGES)} may change"
        )
    done = header["generation"]
    if config.generations <= done:
        raise ConfigError(
            f"config.generations: got {config.generations}; allowed: more than {done}, the generation of "
            f"{path} (pass --generations N to extend the run)"
        )


def check_out_dir(out_dir: str, resume: Optional[str] = None, overwrite: bool = False) -> None:
    """Make sure results can be written to ``out_dir`` and would destroy nothing, before
    anything compiles. Creates the folder.

    Raises:
        ConfigError: ``out_dir`` is a file or under one, cannot be written, or already holds a
            run that is neither the one being resumed nor allowed to be replaced.
    """
    what = f"out_dir: {out_dir}"
    path = os.path.abspath(out_dir)
    if os.path.exists(path) and not os.path.isdir(path):
        raise ConfigError(f"{what}: is a file; allowed: a folder (new, empty, or the run being resumed)")
    parent = path
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ConfigError(f"{what}: {parent} is a file, not a folder; allowed: a path of folders")
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise ConfigError(f"{what}: cannot write there ({e.strerror or e}); allowed: a writable folder") from None
    held = [f for f in RUN_FILES if os.path.exists(os.path.join(path, f))]
    if not held or overwrite:
        return
    if resume is not None and os.path.samefile(os.path.dirname(os.path.abspath(resume)), path):
        return
    raise ConfigError(
        f"{what}: already holds a run ({', '.join(held)}); pass --resume {os.path.join(out_dir, 'checkpoint.npz')} "
        "to continue it, --overwrite (overwrite=True) to replace it, or another --out"
    )


class _StopOnSignal:
    """SIGINT / SIGTERM set ``signum`` for the loop to stop at the next generation boundary;
    the handlers then fall back to the OS default, so a second signal ends the process at once
    (even inside a long XLA call). Installed only in the main thread."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = None
        self._previous = {}

    def _handle(self, signum, frame):
        self.signum = signum
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_DFL)
        print(f"\n{signal.Signals(signum).name}: stopping after this generation and writing the results "
              "(send it again to abort at once)", file=sys.stderr, flush=True)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, h in self._previous.items():
            signal.signal(s, h)
        return False


def evolve(
    config: Optional[Config],
    problem: Optional[Problem] = None,
    resume: Optional[str] = None,
    out_dir: Optional[str] = None,
    overwrite: bool = False,
) -> Result:
    """Run MPPN-MORL (or the ablation) as the config says.

    Args:
        config: the run config (validated on construction; checked against the problem here,
            before anything compiles). ``None`` with ``resume``: the checkpoint's own config.
        problem: optional explicit problem (e.g. ``function_problem(fn, ...)``); default: the
            one ``config.env`` names.
        resume: path of a checkpoint (``.npz``) to continue from; only ``RESUMABLE_CHANGES``
            may differ from the config that wrote it, and ``config.generations`` must exceed
            its generation.
        out_dir: if given, write ``results.json``, ``front.npz``, ``checkpoint.npz`` and plots.
            A folder that already holds a run is refused unless it is the one being resumed or
            ``overwrite`` is set.
        overwrite: allow replacing the run in ``out_dir``.

    Returns:
        A ``Result``; ``final["interrupted"]`` is true when SIGINT / SIGTERM stopped the loop
        early (the checkpoint and results of the generations done are written).

    Raises:
        ConfigError: a bad value, checkpoint or output folder (one line, before compiling).
    """
    header = ckpt.read_header(resume) if resume is not None else None
    if config is None:
        if header is None:
            raise ConfigError("config: got None; allowed: a Config, or None together with resume=CHECKPOINT")
        config = Config.from_dict(header["config"])
    if problem is None:
        config = resolve_defaults(config)
        problem = _cached_problem(config)
    else:
        config = config.with_defaults(problem.info.get("recommended"))
    static, knobs, eps_init = resolve(config, problem)
    if header is not None:
        check_resume(config, header, resume)
    if out_dir:
        check_out_dir(out_dir, resume, overwrite)
    engine, init_fn, step_fn, front_fn = jitted_engine(static, problem)
    config_json = json.dumps(config.to_dict())
    ckpt_path = os.path.join(out_dir, "checkpoint.npz") if out_dir else None
    ver = versions()

    key_init, loop_key = jax.random.split(jax.random.PRNGKey(config.seed))
    history: Dict[str, list] = {}
    t0 = time.perf_counter()
    if resume is not None:
        template = jax.eval_shape(engine.init, key_init, knobs, eps_init)
        state, saved_key, saved_hist, _ = ckpt.load_checkpoint(resume, template)
        loop_key = jnp.asarray(saved_key, dtype=loop_key.dtype)
        history = {k: list(v) for k, v in saved_hist.items()}
    else:
        state = _compiled(init_fn, "init", static, problem, key_init, knobs, eps_init)(key_init, knobs, eps_init)
    if uses_devices(problem) > 1:
        state = jax.device_put(state, replicated_sharding())
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    compiled = _compiled(step_fn, "step", static, problem, state, loop_key, knobs)
    compile_s = time.perf_counter() - t0
    step_flops = metrics.compiled_flops(compiled)
    if step_flops is not None and problem.uncounted_flops is not None:
        step_flops += problem.uncounted_flops(static.population_size)

    start = int(state.generation)
    bar = None
    if config.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=config.generations, initial=min(start, config.generations), desc=problem.name, unit="gen", mininterval=0.5)
    t_run = time.perf_counter()
    done = start
    stop = _StopOnSignal()
    # The handlers stay in place while the results are written: after a first signal, a second
    # one meets the OS default and ends the process at once.
    with stop:
        for gen in range(start, config.generations):
            if stop.signum is not None:
                break
            loop_key, state, done = _generation(
                compiled, state, loop_key, knobs, history, bar, t_run, start, gen, ckpt_path, config, config_json, ver)
        interrupted = stop.signum is not None and done < config.generations
        jax.block_until_ready(state)
        run_s = time.perf_counter() - t_run
        if bar is not None:
            bar.close()
        if ckpt_path:
            ckpt.save_checkpoint(ckpt_path, state, loop_key, history, config_json, ver)
        result = _result(config, problem, static, knobs, front_fn, state, history, start, done, run_s, init_s,
                         compile_s, step_flops)
        result.final["interrupted"] = bool(interrupted)
        result.final["signal"] = signal.Signals(stop.signum).name if interrupted else None
        if out_dir:
            result.save(out_dir)
    return result


def _generation(compiled, state, loop_key, knobs, history, bar, t_run, start, gen, ckpt_path, config, config_json, ver):
    """One generation of the host loop: step, record, progress, periodic checkpoint."""
    loop_key, key = jax.random.split(loop_key)
    state, m = compiled(state, key, knobs)
    m = jax.device_get(m)
    for k, v in m.items():
        history.setdefault(k, []).append(np.asarray(v))
    if bar is not None:
        elapsed = time.perf_counter() - t_run
        bar.set_postfix(
            mphv=f"{float(m['mphv']):.4g}",
            front=int(m["front_size"]),
            consensus=int(m["consensus_size"]),
            eps="/".join(f"{e:.3f}" for e in np.asarray(m["epsilon"])),
            gens_s=f"{(gen + 1 - start) / max(elapsed, 1e-9):.2f}",
        )
        bar.update(1)
    done = gen + 1
    if ckpt_path and config.checkpoint_every and done % config.checkpoint_every == 0:
        ckpt.save_checkpoint(ckpt_path, state, loop_key, history, config_json, ver)
    return loop_key, state, done


def _result(config, problem, static, knobs, front_fn, state, history, start, done, run_s, init_s, compile_s,
            step_flops) -> Result:
    """The ``Result`` of the state a run ended with."""
    mask, consensus, fm = jax.device_get(front_fn(state, knobs))
    mask, consensus = np.asarray(mask), np.asarray(consensus)
    st = jax.device_get(state)
    arch_valid = np.asarray(st.archive.valid)
    hist = {k: np.stack(v) for k, v in history.items()}
    final = {k: _plain(v) for k, v in fm.items()}
    final["epsilon"] = np.asarray(st.negotiation.epsilon).tolist()
    final["joint_size"] = int(hist["joint_size"][-1]) if "joint_size" in hist else 0
    final["joint_size_counts"] = (
        "unique valid members of the last generation's candidates C = P ∪ Q accepted by every party "
        "at epsilon_used (the count the negotiation compared with tau); consensus_size counts front "
        "members accepted at the final epsilon"
    )
    final["epsilon_used"] = np.asarray(hist["epsilon_used"][-1]).tolist() if "epsilon_used" in hist else final["epsilon"]
    final["generations"] = int(st.generation)
    # Member-episodes run: the initial population (twice with obs_norm: a calibration rollout
    # first), then N offspring per generation; env steps = episodes x T.
    episodes = (int(st.generation) + (2 if static.obs_norm else 1)) * config.population_size * config.episodes_per_member
    final["episodes"] = episodes
    final["env_steps"] = episodes * int(problem.info["horizon"]) if "horizon" in problem.info else None
    true = true_front_metrics(problem, np.asarray(knobs.params.weights))
    if true is not None:
        final["true_front"] = true
        final["mphv_fraction_of_true"] = float(final["mphv"]) / true["mphv"] if true["mphv"] > 0 else None
        final["consensus_mphv_fraction_of_true"] = (
            float(final["consensus_mphv"]) / true["mphv"] if true["mphv"] > 0 else None
        )
        a_g = (np.asarray(st.archive.fitness)[arch_valid] - problem.low) / (problem.high - problem.low)
        scale = (
            metrics.raw_hv_scale(problem.low, problem.high, problem.partition)
            if problem.report_raw_units
            else np.ones((problem.num_parties,))
        )
        am = metrics.front_metrics(
            jnp.asarray(a_g, jnp.float32), None, problem.partition, knobs.params.weights,
            raw_scale=jnp.asarray(scale, jnp.float32),
        )
        final["archive_mphv"] = float(am["mphv"])
        final["archive_mphv_fraction_of_true"] = float(am["mphv"]) / true["mphv"] if true["mphv"] > 0 else None

    def rows(norm, keep):
        return None if norm is None else {"mean": np.asarray(norm.mean)[keep], "std": np.asarray(norm.std)[keep]}

    obs_stats = None
    if st.obs_stats is not None:
        count = float(st.obs_stats.count)
        obs_stats = {"count": count, "mean": np.asarray(st.obs_stats.mean),
                     "var": np.asarray(st.obs_stats.m2) / max(count, 1.0)}
    gens_run = done - start
    result = Result(
        config=config,
        problem=problem,
        population=np.asarray(st.population),
        fitness=np.asarray(st.fitness),
        valid=np.asarray(st.valid),
        front_params=np.asarray(st.population)[mask],
        front_objectives=np.asarray(st.fitness)[mask],
        archive_params=np.asarray(st.archive.params)[arch_valid],
        archive_objectives=np.asarray(st.archive.fitness)[arch_valid],
        final=final,
        history=hist,
        timing={
            "init_s": init_s,
            "compile_s": compile_s,
            "run_s": run_s,
            "generations_run": gens_run,
            "gens_per_s": gens_run / run_s if run_s > 0 and gens_run else None,
        },
        flops={
            "per_generation": step_flops,
            "run": metrics.run_flops(step_flops, config.generations) if step_flops is not None else None,
        },
        consensus_indices=np.flatnonzero(consensus[mask]),
        front_norm=rows(st.norm, mask),
        archive_norm=rows(st.archive.norm, arch_valid),
        obs_stats=obs_stats,
    )
    return result
