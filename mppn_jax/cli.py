"""Command line: ``python -m mppn_jax run ...`` (a stable contract; scripts rely on it); ``pick``,
``replay`` and ``render`` (docs/policies.md) work on a finished run's folder and its policy
files, ``report`` (docs/report.md) rewrites a run's report.html.

Precedence: built-in defaults < ``--config FILE`` (JSON with ``Config`` fields) < flags.
With no ``--env`` (and none in the config file) it runs the built-in demo: ``mppn`` on
MP-CargoRobot, sized to finish in about a minute on a 2-core CPU. With ``--resume CKPT`` the
checkpoint's own config is the base instead, and ``--out`` defaults to the checkpoint's folder.

Several processes (``--coordinator HOST:PORT --num-processes P --process-id I``, or
``--distributed auto`` on a cluster; docs/scale.md) run one population: every process runs the
same command, and process 0 writes the files and prints the summary.

Exit codes: 0 done; 1 another process of a multi-process run died (one line on stderr); 2 a bad
value or file (one line on stderr, before anything compiles);
130 / 143 stopped by SIGINT / SIGTERM (results and checkpoint of the generations done written).
"""

from __future__ import annotations

import os
import signal
import sys
import traceback

from mppn_jax.cli_args import DEMO, build_parser, config_from_args, read_config_file  # noqa: F401  (the CLI's contract)


def decay_line(final) -> list:
    """One line when the front ended below ``DECAY_RATIO`` × its peak, so a decaying run shows
    without reading the curves (none otherwise)."""
    from mppn_jax.runner.result import DECAY_RATIO

    ratio = final.get("mphv_final_over_peak")
    if ratio is None or ratio >= DECAY_RATIO:
        return []
    return [f"decayed: the front's MPHV peaked at {final['mphv_peak']:.6g} in generation "
            f"{final['mphv_peak_generation']} and ended at {ratio:.2f} x that (history.png marks the peak)"]


def _rule_words(final, config) -> str:
    """How the consensus was chosen, for the summary line."""
    eps = [round(float(x), 4) for x in final["epsilon"]]
    if final.get("consensus_rule", "paper") == "paper":
        return f"accepted by every party at epsilon {eps}"
    return f"rule {final['consensus_rule']}: at most {config.consensus_size or 'tau'} members, bargained over thresholds"


def summary(result) -> str:
    from mppn_jax import algorithms, variation

    f = result.final
    c = result.config
    lines = [
        f"env {result.problem.name}  algorithm {algorithms.name_of(c.algorithm)}  N={c.population_size}  G={f['generations']}  "
        f"policy {c.policy}  obs_norm {c.obs_norm}  variation {variation.name_of(c.variation)}",
        f"front: {int(f['front_size'])} members  MPHV {float(f['mphv']):.6g}  MPSP {float(f['mpsp']):.6g}  "
        f"HV per party {[round(float(x), 6) for x in f['hv']]}",
        f"consensus: {int(f['consensus_size'])} of them ({_rule_words(f, c)})  MPHV {float(f['consensus_mphv']):.6g}  "
        f"share of each party's front HV {'/'.join(f'{x:.3f}' for x in f['consensus_share'])} "
        f"({'/'.join(result.problem.party_names)}; min {f['consensus_share_min']:.3f}, product {f['consensus_nash']:.3f})",
        f"|F_joint| {f['joint_size']} (unique members of the last candidate set)  archive {len(result.archive_objectives)}",
    ]
    if f.get("mphv_fraction_of_true") is not None:
        lines.append(
            f"true-front MPHV {f['true_front']['mphv']:.6g}: front reaches {f['mphv_fraction_of_true']:.3f}, "
            f"archive {f['archive_mphv_fraction_of_true']:.3f}"
        )
    lines += decay_line(f)
    t = result.timing
    lines.append(f"compile {t['compile_s']:.1f} s  run {t['run_s']:.1f} s  ({(t['gens_per_s'] or 0):.2f} gen/s)")
    if result.flops["per_generation"] is not None:
        lines.append(f"FLOPs {result.flops['per_generation']:.4g} per generation, {result.flops['run']:.4g} per run "
                     f"(counted in {t['flops_compile_s']:.1f} s)")
    return "\n".join(lines)


def main(argv=None) -> int:
    if argv is None:  # the ``mppn-jax`` script (``python -m mppn_jax`` decided while importing)
        from mppn_jax.runner import supervisor

        supervisor.maybe_supervise(sys.argv[1:])
    if (sys.argv[1:] if argv is None else list(argv))[:1] == ["--version"]:  # fast: no parser to build
        from mppn_jax.cli_args import print_version

        print_version()
        raise SystemExit(0)  # as argparse's --version action exits
    parser = build_parser()
    args = parser.parse_args(argv)
    from mppn_jax import cli_policies

    if args.command in cli_policies.COMMANDS:
        return cli_policies.main(args)
    if args.command == "report":
        from mppn_jax.tools import report

        return report.main(args)
    if args.out is None and args.resume is None:
        parser.error("the following arguments are required: --out (unless --resume)")
    out = args.out if args.out is not None else os.path.dirname(os.path.abspath(args.resume))
    from mppn_jax.runner.signals import ExitOnSignal

    with ExitOnSignal(out):  # a signal outside the generation loop: one line, exit 128 + signal
        return _run(args, out)


def _run(args, out: str) -> int:
    from mppn_jax.runner import collective, distributed, supervisor
    from mppn_jax.runner.config import ConfigError

    try:
        for flag, value in (("--heartbeat-timeout", args.heartbeat_timeout), ("--init-timeout", args.init_timeout)):
            if value < 1:
                raise ConfigError(f"{flag}: got {value}; allowed: an integer >= 1 (seconds)")
        if distributed.check(args.coordinator, args.num_processes, args.process_id, args.distributed) \
                and args.distributed is None:
            # A process that never comes makes the others wait here, silently otherwise.
            print(f"process {args.process_id} of {args.num_processes}: waiting up to {args.init_timeout} s for every "
                  f"process to join at {args.coordinator}", file=sys.stderr, flush=True)
        # Before anything starts JAX's backends (the config and the problem may make arrays).
        supervisor.watch_supervisor()  # a supervised process ends with its supervisor
        distributed.initialize(args.coordinator, args.num_processes, args.process_id, args.distributed,
                               heartbeat_timeout_s=args.heartbeat_timeout, initialization_timeout_s=args.init_timeout)
        config = collective.together(config_from_args, args)  # a checkpoint missing on one host fails all
        # Once the config holds (a bad value's error needs neither) and before the first compile:
        # JAX opens its persistent cache once; the engine is imported.
        if args.no_compile_cache:
            import jax

            jax.config.update("jax_enable_compilation_cache", False)
        else:
            from mppn_jax.runner import persistent_cache

            persistent_cache.enable(args.compile_cache)
        from mppn_jax.evolve import evolve

        result = evolve(config, resume=args.resume, out_dir=out, overwrite=args.overwrite)
        code = _report(result, out)
    except ConfigError as e:  # every process has it (collective.together): each prints it
        print(f"error: {e}", file=sys.stderr)
        code = 2
    except collective.ProcessLost as e:
        collective.lost(e)  # one line, exit 1 at once
    except Exception:
        if collective.process_count() == 1:
            raise
        # Leave at once: the others then fail their next collective (ProcessLost) instead of
        # waiting for this process, which jax's shutdown would hold at a barrier.
        traceback.print_exc()
        collective.exit_now(1)
    try:
        collective.finish()  # a multi-process run: jax's shutdown barrier, inside the guard
    except collective.ProcessLost as e:
        collective.lost(e)
    return code


def _report(result, out: str) -> int:
    """Print how the run ended (process 0: the summary; the others: one line when stopped by
    a signal) and return its exit code."""
    from mppn_jax.runner import collective

    f = result.final
    who = f"process {collective.process_index()} of {collective.process_count()}"
    if f.get("interrupted"):
        ckpt = os.path.join(out, "checkpoint.npz")
        if collective.is_writer():
            print(f"interrupted ({f['signal']}) after generation {f['generations']} of {result.config.generations}: "
                  f"results and checkpoint written to {out}; resume with: python -m mppn_jax run --resume {ckpt}",
                  file=sys.stderr)
        else:
            print(f"{who}: interrupted ({f['signal']}) after generation {f['generations']} of "
                  f"{result.config.generations}, with every process; process 0 wrote the checkpoint", file=sys.stderr)
        return 128 + int(getattr(signal, f["signal"]))
    if not collective.is_writer():
        return 0
    print(summary(result))
    print(f"wrote {out}/results.json, history.csv, front.npz, checkpoint.npz, fronts.png, history.png, report.html"
          + (", tensorboard/" if result.config.tensorboard else ""))
    if f.get("signal"):  # it came while the results were written: they are complete
        print(f"{f['signal']} came while the results were written; they are complete", file=sys.stderr)
        return 128 + int(getattr(signal, f["signal"]))
    return 0
