"""PNG plots of a run: per-party fronts and MPHV / ε / joint-set size over generations."""

from __future__ import annotations

import os

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fronts(result, path: str) -> None:
    """One panel per party: population (grey), archive (blue), front (red), consensus (ringed), true front."""
    plt = _pyplot()
    p = result.problem
    k = len(p.partition)
    fig = plt.figure(figsize=(5.2 * k, 4.6))
    for i, party in enumerate(p.partition):
        idx = list(party)
        three_d = len(idx) >= 3
        ax = fig.add_subplot(1, k, i + 1, projection="3d" if three_d else None)
        cols = idx[:3] if three_d else idx[:2] if len(idx) >= 2 else [idx[0], idx[0]]
        layers = [
            (result.fitness[result.valid], dict(c="0.7", s=10, label="population")),
            (result.archive_objectives, dict(c="tab:blue", s=8, alpha=0.5, label="archive")),
            (result.front_objectives, dict(c="tab:red", s=26, label="front")),
            (result.consensus_objectives, dict(facecolors="none", edgecolors="k", s=70, linewidths=1.2,
                                                label="consensus")),
        ]
        if p.true_front is not None:
            layers.insert(0, (np.asarray(p.true_front), dict(c="k", marker="x", s=14, alpha=0.5, label="true front")))
        for data, style in layers:
            if len(data) == 0:
                continue
            ax.scatter(*[data[:, c] for c in cols], **style)
        ax.set_xlabel(p.objective_names[cols[0]])
        ax.set_ylabel(p.objective_names[cols[1]])
        if three_d:
            ax.set_zlabel(p.objective_names[cols[2]])
        name = p.party_names[i] if i < len(p.party_names) else f"party {i}"
        ax.set_title(f"{name} party")
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{p.name}: {result.config.algorithm}, N={result.config.population_size}, "
                 f"G={result.final.get('generations')}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_history(result, path: str) -> None:
    """MPHV, ε per party and |F_joint| over generations."""
    plt = _pyplot()
    h = result.history
    gens = np.arange(1, len(h["mphv"]) + 1)
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    axes[0].plot(gens, h["mphv"], c="tab:red", label="front")
    if "consensus_mphv" in h:
        axes[0].plot(gens, h["consensus_mphv"], c="k", ls="--", label="consensus")
    peak = result.final.get("mphv_peak_generation")
    if peak is not None:  # where the front peaked: a decaying run shows at a glance
        axes[0].axvline(peak, c="tab:red", lw=0.8, ls=":")
        axes[0].annotate(f"peak {result.final['mphv_peak']:.3g} (gen {peak})", (peak, result.final["mphv_peak"]),
                         textcoords="offset points", xytext=(4, -12), fontsize=7, color="tab:red")
    axes[0].set_title("MPHV")
    axes[0].legend(fontsize=8)
    eps = np.atleast_2d(h["epsilon"])
    for k in range(eps.shape[1]):
        name = result.problem.party_names[k] if k < len(result.problem.party_names) else f"party {k}"
        axes[1].plot(gens, eps[:, k], label=f"ε {name}")
    axes[1].set_title("negotiation tolerance ε")
    axes[1].legend(fontsize=8)
    axes[2].plot(gens, h["joint_size"], c="tab:green", label="|F_joint| (over C)")
    axes[2].plot(gens, h["front_size"], c="tab:purple", label="front size")
    if "consensus_size" in h:
        axes[2].plot(gens, h["consensus_size"], c="k", ls="--", label="consensus size")
    axes[2].set_title("set sizes")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("generation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_all(result, out_dir: str) -> None:
    """Write ``fronts.png`` and ``history.png`` (via a temp name, then rename)."""
    for name, fn in (("fronts.png", plot_fronts), ("history.png", plot_history)):
        final = os.path.join(out_dir, name)
        tmp = os.path.join(out_dir, f".tmp-{name}")
        fn(result, tmp)
        os.replace(tmp, final)
