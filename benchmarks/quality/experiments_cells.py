"""The paper-grid's cells (``benchmarks/quality/experiments.py``): the budget presets, the policy and
variation settings, and the ``Config`` and name of a cell (env x algorithm x seed x setting).
"""

from __future__ import annotations

from mppn_jax import Config


# Budget presets: population N, generations G, horizon T (None = the env's own, e.g. FTN depth).
PRESETS = {
    "smoke": {"population_size": 8, "generations": 3, "horizon": 20},
    "short": {"population_size": 32, "generations": 30, "horizon": 200},
    # The variation sweep's budget: 51 population evaluations of N = 64 at T = 1000 (3.26 M env
    # steps), the budget of the side-by-side comparison in issue 13.
    "sweep": {"population_size": 64, "generations": 50, "horizon": 1000},
    # The paper does not state its budget; this is our largest preset (FTN table: N=64, G=300).
    "paper": {"population_size": 64, "generations": 300, "horizon": 1000},
}
# Policy / variation settings (Config fields); "recommended" = each env family's defaults.
SETTINGS = {
    "recommended": {},
    "paper": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9},
    # The variation sweep (docs/results.md, "Choosing the defaults").
    "mlp_sbx_raw": {"policy": "mlp", "obs_norm": False, "variation": "sbx"},
    "mlp_de_f03_cr01_raw": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.3, "CR": 0.1},
    "mlp_de": {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.5, "CR": 0.9},
    "mlp_de_f03_cr01": {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.3, "CR": 0.1},
    "mlp_sbx": {"policy": "mlp", "obs_norm": True, "variation": "sbx"},
    "mlp_gauss002": {"policy": "mlp", "obs_norm": True, "variation": "gaussian", "sigma": 0.02},
    "linear_de_f03_cr01": {"policy": "linear", "obs_norm": True, "variation": "de", "F": 0.3, "CR": 0.1},
    "linear_gauss002": {"policy": "linear", "obs_norm": True, "variation": "gaussian", "sigma": 0.02},
    "linear_gauss005": {"policy": "linear", "obs_norm": True, "variation": "gaussian", "sigma": 0.05},
    "linear_sbx": {"policy": "linear", "obs_norm": True, "variation": "sbx"},
    # mppn as SPEC revision 2 ran it (docs/method.md §3-§4): ranked by the level sum, ε relaxed by
    # the ratchet. What every mppn cell before revision 3 ran (their files carry these names).
    "level_sum": {"fill": "level_sum", "relaxation": "ratchet"},
    "paper_level_sum": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9,
                        "fill": "level_sum", "relaxation": "ratchet"},
}
DEFAULT_ENVS = ("mp_cargorobot", "mp_ftn5", "mp_ftn6", "mp_ftn7", "mp_halfcheetah", "mp_swimmer")


def env_config(name: str, backend: str):
    """``(env, env_options)`` for a grid env name."""
    if name.startswith("mp_ftn") and name[6:].isdigit():
        return "mp_ftn", {"depth": int(name[6:])}
    import envs

    if name in envs.MUJOCO_ENVS:
        # The committed grid (benchmarks/results/grid_paper) ran on what is now the "fast"
        # preset: pinned, so a re-run cell reproduces the committed one (docs/results.md).
        return name, {"backend": backend, "solver_preset": "fast"}
    return name, {}


def cell_config(env_name, algorithm, seed, preset, backend, epsilon_init, setting="recommended") -> Config:
    env, options = env_config(env_name, backend)
    budget = dict(PRESETS[preset])
    if env in ("mp_ftn", "mp_cargorobot"):
        budget["horizon"] = None  # their episodes have a natural length
    # A setting may override the budget too (e.g. more episodes per member, fewer generations).
    fields = {**budget, **SETTINGS[setting]}
    # count_flops: the report's FLOPs table (Table 6) reads each cell's flops_per_run (not
    # counted for a policy-gradient hybrid, whose PPO loops XLA's analysis would count once).
    from mppn_jax import algorithms

    counted = not algorithms.get(algorithm).policy_gradient
    return Config(env=env, env_options=options, algorithm=algorithm, seed=seed, progress=False, count_flops=counted,
                  epsilon_init=tuple(epsilon_init) if epsilon_init else 0.5, **fields)


def cell_name(env_name: str, algorithm: str, seed: int, setting: str = "recommended") -> str:
    tag = "" if setting == "recommended" else f"__{setting}"
    return f"{env_name}__{algorithm}{tag}__s{seed}"
