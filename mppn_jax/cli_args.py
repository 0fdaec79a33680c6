"""The command line's arguments: the parser of every subcommand (``run``'s flags here, ``pick``,
``replay``, ``render`` and ``report`` from their modules) and the ``Config`` a ``run`` command
line describes (built-in defaults < ``--config FILE`` < flags; ``mppn_jax.cli``'s docstring).
"""

from __future__ import annotations

import argparse
import json

DEMO = {"env": "mp_cargorobot", "population_size": 64, "generations": 300}


def _parse_option(text: str):
    """``KEY=VALUE`` -> ``(key, value)``. A missing ``=`` is a ``ConfigError`` (one line), raised
    when the config is built, not argparse's usage text."""
    from mppn_jax.runner.config import ConfigError

    if "=" not in text or not text.split("=", 1)[0]:
        raise ConfigError(f"--env-option: got {text!r}; allowed: KEY=VALUE (e.g. depth=5)")
    key, value = text.split("=", 1)
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return key, parsed


class _Version(argparse.Action):
    """``--version``: one line, then exit 0 (jax starts to count its devices)."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print_version()
        parser.exit(0)


def print_version() -> None:
    """The ``--version`` line (``cli.main`` prints it before building any parser when it is the
    first argument: the parsers read every field's declaration)."""
    import jax
    import mujoco

    from mppn_jax._version import __version__

    devices = jax.devices()
    print(f"mppn-jax {__version__}, jax {jax.__version__}, mujoco {mujoco.__version__}, "
          f"{len(devices)} {devices[0].platform} device{'s' if len(devices) != 1 else ''}")


def build_parser() -> argparse.ArgumentParser:
    from mppn_jax import fields
    from mppn_jax.runner import distributed
    from mppn_jax.runner.config import PARTS

    parser = argparse.ArgumentParser(prog="python -m mppn_jax", description="MPPN-MORL in JAX.")
    parser.add_argument("--version", action=_Version, help="print the package, jax and mujoco versions and the device count")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run",
        help="run MPPN-MORL (or an ablation) and write results",
        description="Run MPPN-MORL and write DIR/results.json, DIR/front.npz, DIR/checkpoint.npz, "
        "DIR/fronts.png, DIR/history.png and DIR/report.html. Without --env: the built-in demo "
        f"({DEMO['env']}, N={DEMO['population_size']}, G={DEMO['generations']}). Every Config field has "
        "its flag below (docs/usage.md's table); --config FILE sets any of them, flags override it.",
    )
    run.add_argument("--config", metavar="FILE", help="JSON file with Config fields (flags override it)")
    run.add_argument("--resume", metavar="CHECKPOINT",
                     help="continue the run that wrote CHECKPOINT, with its config; only --generations, "
                          "--checkpoint-every and --no-progress may change (--out defaults to its folder)")
    run.add_argument("--out", metavar="DIR", help="output folder (required unless --resume)")
    run.add_argument("--overwrite", action="store_true", help="allow --out to name a folder that already holds a run")
    run.add_argument(
        "--env-option", action="append", default=[], metavar="KEY=VALUE",
        help="env option, repeatable (VALUE parsed as JSON when it can be), e.g. depth=5 gamma=0.99",
    )
    run.add_argument(
        "--backend", choices=("auto", "mjx", "mujoco"),
        help="physics of the MP-MuJoCo envs (= --env-option backend=...): auto (default: mujoco on CPU, mjx on "
             "GPU/TPU), mjx (XLA) or mujoco (MuJoCo C threads)",
    )
    cache = run.add_mutually_exclusive_group()
    cache.add_argument("--compile-cache", metavar="DIR",
                       help="folder of JAX's persistent compilation cache: a second run of the same shapes loads "
                            "its programs instead of compiling them (default: $MPPN_JAX_CACHE/xla, "
                            "~/.cache/mppn_jax/xla, or JAX_COMPILATION_CACHE_DIR when that is set)")
    cache.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh, write no cache")
    fields.add_flags(run, PARTS)  # one flag per declared Config field
    dist = run.add_argument_group("several processes (docs/scale.md): every process runs the same command with its "
                                  "own --process-id; process 0 writes the files")
    dist.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0 and a free port on it")
    dist.add_argument("--num-processes", type=int, metavar="P", help="processes in the run")
    dist.add_argument("--process-id", type=int, metavar="I", help="this process's rank, 0..P-1")
    dist.add_argument("--distributed", choices=distributed.DETECTION,
                      help="take the three from the cluster environment instead (auto: SLURM, Open MPI, ...)")
    dist.add_argument("--heartbeat-timeout", type=int, default=100, metavar="S",
                      help="seconds after which a silent process counts as dead and the others stop (default 100)")
    dist.add_argument("--init-timeout", type=int, default=300, metavar="S",
                      help="seconds to wait for every process to join before giving up (default 300)")
    from mppn_jax import cli_policies
    from mppn_jax.tools import report

    cli_policies.add_parsers(sub)
    report.add_parser(sub)
    return parser


def config_from_args(args):
    from mppn_jax import fields as fields_lib
    from mppn_jax.runner.checkpoint import read_header
    from mppn_jax.runner.config import PARTS, Config

    fields = dict(read_header(args.resume)["config"]) if args.resume else {}
    if args.config:
        fields.update(read_config_file(args.config))
    if args.env is None and "env" not in fields:
        fields = {**DEMO, **fields}
    fields.update(fields_lib.flag_values(args, PARTS))
    if args.env_option:
        fields["env_options"] = {**fields.get("env_options", {}), **dict(_parse_option(o) for o in args.env_option)}
    if args.backend is not None:
        fields["env_options"] = {**fields.get("env_options", {}), "backend": args.backend}
    return Config.from_dict(fields)


def read_config_file(path: str) -> dict:
    """The fields of a ``--config`` JSON file.

    Raises:
        ConfigError: one line, for a missing or unreadable file, malformed JSON, or JSON that
            is not an object.
    """
    from mppn_jax.runner.config import ConfigError

    what = f"--config {path}"
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise ConfigError(f"{what}: no such file; allowed: a JSON file with Config fields") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{what}: cannot be read ({getattr(e, 'strerror', None) or e})") from None
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{what}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    if not isinstance(fields, dict):
        raise ConfigError(f"{what}: holds a JSON {type(fields).__name__}; allowed: a JSON object of Config fields, "
                          'e.g. {"env": "mp_ftn", "generations": 50}')
    return fields
