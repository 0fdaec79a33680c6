"""The paper-grid report (``benchmarks/quality/experiments.py report``): ``OUT/report/report.md`` (Tables
1, 2, 4, 6 and 7 in the paper's style), its figures, and ``--into-docs``, which refreshes a
page's grid tables and figures.
"""

from __future__ import annotations

import os
import re
import sys

import numpy as np

from benchmarks.quality.experiments_scores import (
    PAPER_TABLE2_METHODS, _ms, _table, ftn_gamma_rows, load_cells, rescore, wilcoxon_rows, write_csv,
)


def figures(cells, envs_, methods, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for env in envs_:
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
        for alg in methods:
            sel = [c for c in cells if c["env"] == env and c["method"] == alg]
            if not sel:
                continue
            for ax, metric in zip(axes[:2], ("mphv", "consensus_mphv")):
                if metric not in sel[0]["history"]:
                    continue
                h = np.array([c["history"][metric] for c in sel], float)  # (seeds, G)
                g = np.arange(1, h.shape[1] + 1)
                steps = sel[0].get("env_steps")
                # Env steps after generation g: the initial evaluation(s) (two with obs_norm: a
                # calibration rollout first), then N·E·T per generation.
                init_evals = 2 if sel[0]["config"].get("obs_norm") else 1
                x = (g + init_evals) * steps / (h.shape[1] + init_evals) if steps else g
                ax.plot(x, h.mean(0), label=alg)
                ax.fill_between(x, h.mean(0) - h.std(0), h.mean(0) + h.std(0), alpha=0.2)
                ax.set_title(f"{env}: {'MPHV of front' if metric == 'mphv' else 'MPHV of consensus'}")
                ax.set_xlabel("env steps" if steps else "generation")
            eps = np.array(sel[0]["history"].get("epsilon", []), float)
            if alg == "mppn" and eps.size:
                for k in range(eps.shape[1]):
                    axes[2].plot(np.arange(1, len(eps) + 1), eps[:, k], label=f"ε {sel[0]['party_names'][k]}")
        axes[2].set_title(f"{env}: ε (mppn, seed {min(c['seed'] for c in cells if c['env'] == env)})")
        axes[2].set_xlabel("generation")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(os.path.join(out, f"curves_{env}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

        first = [c for c in cells if c["env"] == env]
        parts = first[0]["partition"]
        shown = [a for a in methods if any(c["env"] == env and c["method"] == a for c in cells)]
        fig, axes = plt.subplots(len(shown), len(parts), figsize=(4.2 * len(parts), 3.4 * len(shown)), squeeze=False)
        for i, alg in enumerate(shown):
            sel = sorted((c for c in cells if c["env"] == env and c["method"] == alg), key=lambda c: c["seed"])
            c = sel[0]
            fit, valid = np.array(c["fitness"], float), np.array(c["valid"], bool)
            front = np.array(c["front_objectives"], float).reshape(-1, fit.shape[1])
            cons = front[c.get("consensus_indices", [])]
            for k, p in enumerate(parts):
                ax = axes[i, k]
                x, y = p[0], p[1] if len(p) > 1 else p[0]
                ax.scatter(fit[valid, x], fit[valid, y], s=10, c="0.75", label="population")
                ax.scatter(front[:, x], front[:, y], s=22, c="C0", label="front")
                ax.scatter(cons[:, x], cons[:, y], s=46, facecolors="none", edgecolors="C3", linewidths=1.3,
                           label="consensus")
                ax.set_xlabel(c["objective_names"][x])
                ax.set_ylabel(c["objective_names"][y])
                ax.set_title(f"{alg} (seed {c['seed']}): {c['party_names'][k]}", fontsize=9)
        axes[0, 0].legend(fontsize=7)
        fig.tight_layout()
        paths.append(os.path.join(out, f"fronts_{env}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def cmd_report(args) -> None:
    cells = load_cells(args.out)
    for c in cells:
        rescore(c)
    out = os.path.join(args.out, "report")
    os.makedirs(out, exist_ok=True)
    write_csv(cells, os.path.join(out, "cells.csv"))
    envs_ = list(dict.fromkeys(c["env"] for c in cells))
    methods = sorted(dict.fromkeys(c["method"] for c in cells), key=lambda m: (m != "mppn", m))
    pick = lambda env, alg, k: [c.get(k) for c in cells if c["env"] == env and c["method"] == alg]  # noqa: E731
    seeds = sorted({c["seed"] for c in cells})
    presets = sorted({str(c.get("preset")) for c in cells})
    changed = sorted({c["env"] for c in cells if c.get("table_changed")})
    md = [f"# Experiment report: `{args.out}`", "",
          f"Presets {presets}; seeds {seeds}; {len(cells)} cells. Headline MPHV / MPSP score `front`, the unique "
          "valid MP-non-dominated members of the final population (docs/method.md §6–§7), weights 1 − ε_init; "
          "the consensus (front members every party accepts at the final ε) is reported beside it. "
          + (f"Re-scored under the current normalisation tables: {changed}." if changed else ""), ""]

    def best_speed(e, a):
        return [m[names.index("forward_speed")] for m, names in zip(pick(e, a, "front_max"), pick(e, a, "objective_names"))
                if m and "forward_speed" in names]

    long_rows = []
    for e in envs_:
        for a in methods:
            if not pick(e, a, "mphv"):
                continue
            long_rows.append([e, a, len(pick(e, a, "mphv")), _ms(pick(e, a, "mphv")), _ms(pick(e, a, "consensus_mphv")),
                              _ms(best_speed(e, a)), f"{_ms(pick(e, a, 'front_size'))} / {_ms(pick(e, a, 'consensus_size'))}",
                              _ms(pick(e, a, "env_steps"))])
    md.append(_table("Per env and method: MPHV of the front and of the consensus, the front's best forward speed "
                     "(MuJoCo), front / consensus size, env steps", long_rows,
                     ["env", "method", "seeds", "MPHV", "consensus MPHV", "best forward speed", "sizes", "env steps"]))

    def both(e, a):
        return f"{_ms(pick(e, a, 'mphv'))} (consensus {_ms(pick(e, a, 'consensus_mphv'))})"

    md.append(_table("MPHV of the front, consensus MPHV beside it (Table 1 style, mean ± std over seeds)",
                     [[e] + [both(e, a) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("MPSP of the front (lower = more even spacing)",
                     [[e] + [_ms(pick(e, a, "mpsp")) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("Front size / consensus size",
                     [[e] + [f"{_ms(pick(e, a, 'front_size'))} / {_ms(pick(e, a, 'consensus_size'))}" for a in methods]
                      for e in envs_], ["env"] + methods))
    ftn = [e for e in envs_ if any(c["true_front_mphv"] for c in cells if c["env"] == e)]
    if ftn:
        rows = []
        for e in ftn:
            true = next(c["true_front_mphv"] for c in cells if c["env"] == e)
            rows.append([e, f"{true:.2f}"] + [
                f"{_ms(pick(e, a, 'front_fraction'))} (consensus {_ms(pick(e, a, 'consensus_fraction'))}, "
                f"archive {_ms(pick(e, a, 'archive_fraction'))})" for a in methods])
        md.append(_table("MP-FTN: MPHV as a fraction of the true front's (Table 2 style)", rows,
                         ["env", "true-front MPHV"] + methods))
        ftn_methods = [a for a in methods if any(pick(e, a, "mphv") for e in ftn)]
        md.append(_table("MP-FTN in raw units at γ = 0.99 and γ = 1, the paper's Table 2 beside (SPEC §7)",
                         ftn_gamma_rows(cells, ftn, ftn_methods, pick),
                         ["env", "γ", "true front"] + ftn_methods + [f"paper: {m}" for m in PAPER_TABLE2_METHODS]))
    md.append(_table("Adjusted Jain index over the parties' HVs of the front (Table 4 style)",
                     [[e] + [_ms(pick(e, a, "jain")) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("FLOPs per run (Table 6 style; XLA cost analysis × generations)",
                     [[e] + [_ms(pick(e, a, "flops_per_run")) for a in methods] for e in envs_], ["env"] + methods))
    if "mppn" in methods and len(methods) > 1:
        md.append(_table("Wilcoxon signed-rank tests, mppn vs each method, paired by seed (Table 7 style; "
                         "wins = seeds where mppn is better: higher MPHV, lower MPSP)",
                         wilcoxon_rows(cells, envs_, methods), ["env", "pair", "metric", "seeds", "mppn wins", "p"]))
    md.append(_table("Wall time per cell (s, compile + run)",
                     [[e] + [_ms(pick(e, a, "wall_s")) for a in methods] for e in envs_], ["env"] + methods))
    paths = figures(cells, envs_, methods, out)
    md += ["## Figures", ""] + [f"![{os.path.basename(p)}]({os.path.basename(p)})" for p in paths]
    text = "\n".join(md) + "\n"
    with open(os.path.join(out, "report.md.tmp"), "w") as fh:
        fh.write(text)
    os.replace(os.path.join(out, "report.md.tmp"), os.path.join(out, "report.md"))
    print(text)


DOC_SECTIONS = ("Per env and method", "MPHV of the front, consensus", "MP-FTN: MPHV as a fraction", "MP-FTN in raw units",
                "Adjusted Jain", "Wilcoxon")


def fill_doc(report: str, doc: str, figures_: list[str]) -> str:
    """``doc`` with the report's headline sections (``DOC_SECTIONS``, in the report's order) between
    its ``<!-- grid tables -->`` / ``<!-- /grid tables -->`` markers and one image link per figure
    name (under ``results/``) between ``<!-- grid figures -->`` / ``<!-- /grid figures -->``.
    Raises ValueError naming a marker the doc lacks."""
    secs = re.split(r"(?m)^(?=### |## )", report)
    blocks = {"grid tables": "".join(s for s in secs if s.startswith("### ") and s[4:].startswith(DOC_SECTIONS))
              .rstrip() + "\n"}
    if figures_:
        blocks["grid figures"] = "".join(f"![{n}](results/{n})\n" for n in figures_)
    for name in blocks:  # every marker is checked before the doc changes
        for marker in (f"<!-- {name} -->", f"<!-- /{name} -->"):
            if marker not in doc:
                raise ValueError(f"--into-docs: the doc has no '{marker}' marker")
    for name, body in blocks.items():
        doc = re.sub(rf"(?s)(<!-- {name} -->\n).*?(<!-- /{name} -->)", lambda m: m[1] + body + m[2], doc)
    return doc


def into_docs(out: str, doc_path: str) -> None:
    """Refresh ``doc_path`` from ``OUT/report``: the tables (``fill_doc``), the figures moved to
    ``results/`` beside the doc (they live once, there) and the report's links pointed at them."""
    report_dir = os.path.join(out, "report")
    with open(os.path.join(report_dir, "report.md")) as fh:
        report = fh.read()
    with open(doc_path) as fh:
        doc = fh.read()
    pngs = sorted(f for f in os.listdir(report_dir) if f.endswith(".png"))
    doc = fill_doc(report, doc, pngs)
    fig_dir = os.path.join(os.path.dirname(os.path.abspath(doc_path)), "results")
    os.makedirs(fig_dir, exist_ok=True)
    for n in pngs:
        os.replace(os.path.join(report_dir, n), os.path.join(fig_dir, n))
    rel = os.path.relpath(fig_dir, report_dir)
    report = re.sub(r"!\[([^\]]+\.png)\]\(([^)/]+\.png)\)", lambda m: f"![{m[1]}]({rel}/{m[2]})", report)
    from mppn_jax.runner.checkpoint import atomic_write_bytes

    for path, text in ((doc_path, doc), (os.path.join(report_dir, "report.md"), report)):
        atomic_write_bytes(path, lambda fh: fh.write(text.encode()))
    print(f"{doc_path}: tables and {len(pngs)} figures refreshed", file=sys.stderr)
