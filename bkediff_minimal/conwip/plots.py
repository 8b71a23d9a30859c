"""Figures of the CONWIP chapters (matplotlib only)."""
from __future__ import annotations

import numpy as np

from .line import LineConfig
from .mva import mva_closed_serial


def draw_line_diagram(ax, config: LineConfig | None = None) -> None:
    """The six-station serial line under CONWIP (the paper's Figure "A Six-Serial Stochastic Manufacturing Line",
    an empty placeholder there): arrivals, the outside queue, stations with their rates, the card loop."""
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    cfg = LineConfig() if config is None else config
    mu = cfg.service_rates()
    n = cfg.n_stations
    ax.set_xlim(-2.2, 2.0 * n + 0.8)
    ax.set_ylim(-1.5, 1.2)
    ax.axis("off")
    arrow = dict(arrowstyle="-|>", mutation_scale=14, lw=1.4, color="0.2")
    ax.text(-2.1, 0.0, f"arrivals\nPoisson\n$\\lambda$={cfg.arrival_rate:g}", ha="left", va="center", fontsize=8)
    # outside queue: a stack of small boxes
    for i in range(4):
        ax.add_patch(FancyBboxPatch((-0.9 + 0.16 * i, -0.25), 0.12, 0.5, boxstyle="square,pad=0", fc="0.85",
                                    ec="0.4"))
    ax.text(-0.6, 0.45, "outside\n(waits for a card)", ha="center", va="bottom", fontsize=7)
    ax.add_patch(FancyArrowPatch((-1.0, 0.0), (-0.9, 0.0), **arrow))
    for k in range(n):
        x = 2.0 * k + 0.5
        bottleneck = k == cfg.bottleneck_index
        ax.add_patch(FancyBboxPatch((x, -0.45), 1.2, 0.9, boxstyle="round,pad=0.05",
                                    fc="#f4a582" if bottleneck else "#92c5de", ec="0.2"))
        ax.text(x + 0.6, 0.08, f"S{k + 1}", ha="center", va="center", fontsize=11, weight="bold")
        ax.text(x + 0.6, -0.25, f"$\\mu$={mu[k]:.3g}", ha="center", va="center", fontsize=8)
        start = (-0.2, 0.0) if k == 0 else (x - 0.75, 0.0)
        ax.add_patch(FancyArrowPatch(start, (x - 0.05, 0.0), **arrow))
        if bottleneck:
            ax.text(x + 0.6, 0.62, "bottleneck", ha="center", fontsize=8, color="#b2182b")
    xe = 2.0 * (n - 1) + 1.75
    ax.add_patch(FancyArrowPatch((xe, 0.0), (xe + 0.7, 0.0), **arrow))
    ax.text(xe + 0.75, 0.0, "exit", va="center", fontsize=8)
    # the CONWIP card loop: a card returns from the exit to the release point
    green = "#1b7837"
    ax.plot([xe + 0.4, xe + 0.4, -0.6, -0.6], [-0.05, -0.95, -0.95, -0.75], color=green, ls="--", lw=1.2)
    ax.add_patch(FancyArrowPatch((-0.6, -0.8), (-0.6, -0.3), arrowstyle="-|>", mutation_scale=12, lw=1.2,
                                 color=green))
    ax.text(n - 0.2, -1.35, f"CONWIP cards: at most {cfg.wip_cap} jobs in the line; "
            "a job leaving S%d frees a card for the next outside job" % n, ha="center", fontsize=8,
            color="#1b7837")


def fan_chart(ax, past_t, past, fut_t, samples, truth=None, color="C0", label=None):
    """A forecast fan for one station: 10-90% and 25-75% bands of sample paths, their mean, and the truth."""
    lo, q1, q3, hi = np.percentile(samples, [10, 25, 75, 90], axis=0)
    ax.plot(past_t, past, color="k", lw=1.2)
    ax.fill_between(fut_t, lo, hi, color=color, alpha=0.2, lw=0)
    ax.fill_between(fut_t, q1, q3, color=color, alpha=0.35, lw=0)
    ax.plot(fut_t, samples.mean(0), color=color, lw=1.5, label=label)
    if truth is not None:
        ax.plot(fut_t, truth, color="k", lw=1.2, ls="--")


def line_dynamics(trace, line: LineConfig, first: int = 300):
    """Three panels of one simulated run: the queue snapshots of the first `first` steps, WIP against the cap with
    the outside queue, and the queue-length distribution of every station."""
    import matplotlib.pyplot as plt

    show = slice(0, min(first, trace.n_steps))
    fig, axes = plt.subplots(3, 1, figsize=(11, 7))
    for k in range(line.n_stations):
        axes[0].plot(trace.times[show], trace.queues[show, k], lw=1.8 if k == line.bottleneck_index else 1.0,
                     label=f"S{k + 1}")
    axes[0].set_ylabel("jobs at station")
    axes[0].legend(ncol=line.n_stations, fontsize=8)
    axes[0].set_title(f"queue snapshots (first {show.stop} steps after warm-up)")
    axes[1].plot(trace.times, trace.wip, lw=0.6, label="WIP (in the line)")
    axes[1].axhline(line.wip_cap, color="k", ls=":", lw=1)
    axes[1].set_ylabel("WIP")
    ax2 = axes[1].twinx()
    ax2.plot(trace.times, trace.outside, color="C3", lw=1, label="outside the line")
    ax2.set_ylabel("waiting outside", color="C3")
    axes[1].set_title("WIP against the cap, and the queue outside the line")
    for k in range(line.n_stations):
        h = np.bincount(trace.queues[:, k], minlength=line.wip_cap + 1)[: line.wip_cap + 1] / trace.n_steps
        axes[2].plot(np.arange(line.wip_cap + 1), h, marker=".", label=f"S{k + 1}")
    axes[2].set_xlabel("jobs at station")
    axes[2].set_ylabel("fraction of snapshots")
    axes[2].set_title("queue-length distributions")
    fig.tight_layout()
    return fig


def mva_comparison(rows: np.ndarray, rates, caps):
    """Simulated throughput (+- 2 s.e.) of the saturated line per Gamma shape against MVA's exact exponential
    curve and the bottleneck rate; `rows` has columns (shape, N, simulated X, s.e., MVA X)."""
    import matplotlib.pyplot as plt


    fig, ax = plt.subplots(figsize=(7, 4))
    for i, shape in enumerate(dict.fromkeys(rows[:, 0])):
        r = rows[rows[:, 0] == shape]
        ax.errorbar(r[:, 1], r[:, 2], yerr=2 * r[:, 3], fmt="o", color=f"C{i}", capsize=3,
                    label=f"SimPy, Gamma shape {shape:g} (+- 2 se)")
    ns = np.arange(1, max(caps) + 1)
    ax.plot(ns, [mva_closed_serial(rates, int(n)).throughput for n in ns], "k-", lw=1,
            label="MVA (exact for exponential service)")
    ax.axhline(np.min(rates), color="k", ls=":", lw=1, label="bottleneck rate")
    ax.set_xlabel("WIP level N (cards)")
    ax.set_ylabel("throughput X(N), jobs / step")
    ax.legend(fontsize=8)
    ax.set_title("Closed line: simulation against Mean Value Analysis")
    return fig


def shadow_prices(prices, title="Duals of the throughput LP: only the bottleneck's capacity is worth anything"):
    """Bar chart of the LP's shadow price per station."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 2.6))
    ax.bar([f"S{k + 1}" for k in range(len(prices))], prices, color="C3")
    ax.set_ylabel("shadow price (jobs per unit time)")
    ax.set_title(title)
    return fig


def detector_scores(study: dict, detectors, labels: dict, seed: int = 0):
    """Box plot (with the runs as jittered dots) of the per-station scores of each detector over the runs of the
    paper's line (`study` from `bottleneck.run_detector_study`), its Precision@1 in the title."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(detectors), figsize=(4 * len(detectors), 3.4), squeeze=False)
    rng = np.random.default_rng(seed)
    for ax, d in zip(axes[0], detectors):
        sc = study[f"main_{d}"]
        n_st = sc.shape[1]
        ax.boxplot([sc[:, k] for k in range(n_st)], tick_labels=[f"S{k + 1}" for k in range(n_st)],
                   showfliers=False)
        ax.scatter(np.repeat(np.arange(1, n_st + 1), len(sc)) + rng.uniform(-0.15, 0.15, sc.size), sc.T.ravel(),
                   s=3, alpha=0.3, color="C0")
        ax.set_title(f"{labels.get(d, d)} (P@1 {study['main_metrics'][d]['p_at_1']:.2f})", fontsize=10)
    axes[0][0].set_ylabel("score per run")
    fig.suptitle(f"Per-station scores over the runs of the paper's line; S{int(study['main_truth'][0]) + 1} is the "
                 "bottleneck", fontsize=10)
    fig.tight_layout()
    return fig


def position_precision(position_metrics: dict, detectors, labels: dict):
    """Precision@1 of every detector against the true bottleneck position, with the networks' training statistics
    and with each run's own (`position_metrics` of `run_detector_study`); the random level 1/n dotted."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), sharey=True)
    n_pos = len(position_metrics["train"][detectors[0]])
    pos = np.arange(n_pos)
    for ax, norm in zip(axes, ("train", "run")):
        for d in detectors:
            ax.plot(pos + 1, [position_metrics[norm][d][b]["p_at_1"] for b in pos], marker="o", label=labels.get(d, d),
                    lw=2.2 if d == "residual" else 1.1)
        ax.axhline(1 / n_pos, color="k", ls=":", lw=1)
        ax.set_xticks(pos + 1, [f"S{b + 1}" for b in pos])
        ax.set_xlabel("true bottleneck position")
        ax.set_title(f"normalized with {'the training line' if norm == 'train' else 'each run'}'s statistics",
                     fontsize=10)
    axes[0].set_ylabel("Precision@1")
    axes[1].legend(fontsize=8, loc="center right")
    fig.suptitle("Does the detector follow the bottleneck? (same networks, trained with the bottleneck at S2)",
                 fontsize=10)
    fig.tight_layout()
    return fig


def position_heatmaps(study: dict, detector: str = "residual"):
    """Mean score of each station scored (columns) per true bottleneck position (rows), each row divided by its
    maximum, for both normalizations of the position study."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, norm in zip(axes, ("train", "run")):
        sc, p = study[f"pos_{norm}_{detector}"], study[f"pos_{norm}_position"]
        pos = np.arange(sc.shape[1])
        m = np.array([sc[p == b].mean(0) for b in pos])
        im = ax.imshow(m / m.max(1, keepdims=True), cmap="viridis", vmin=0, vmax=1)
        ax.set_xticks(pos, [f"S{k + 1}" for k in pos])
        ax.set_yticks(pos, [f"S{b + 1}" for b in pos])
        ax.set_xlabel("station scored")
        ax.set_ylabel("true bottleneck")
        ax.set_title(f"mean {detector} / row max ({norm} stats)", fontsize=10)
    fig.colorbar(im, ax=axes, shrink=0.8)
    return fig
