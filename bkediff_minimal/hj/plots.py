"""Figures and tables of the Hamilton-Jacobi dispatch chapter (23), drawn from what the chapter computes: solver
checks, the envelope, the filter experiment of `line_filter.filter_experiment` and the composite benchmark."""
from __future__ import annotations

import numpy as np


def solver_checks(x, sol_values, exact_values, horizons, l0, errors: dict, orders: dict, ns):
    """Left: the solver's 'distance minus time' against its closed form; right: the mean advection error of each
    scheme against the grid spacing, with its last observed order."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for T, v, e in zip(horizons, sol_values, exact_values):
        ax[0].plot(x, v, lw=2, label=f"solver, T = {T}")
        ax[0].plot(x, e, "k--", lw=1)
    ax[0].plot(x, l0, color="gray", lw=1, label="l(x)")
    ax[0].set(xlabel="x", ylabel="V(x, T)", title="distance minus time (dashed: closed form)")
    ax[0].legend(fontsize=8)
    for k, v in errors.items():
        ax[1].loglog(1 / np.asarray(ns), v, "o-", label=f"{k} (order {orders[k][-1]:.2f})")
    ax[1].set(xlabel="grid spacing", ylabel="mean error", title="convergence under refinement")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def envelope_figure(grid, v_star, v_exact, level_sets: dict, curves: dict, horizons, labels: dict, t_star: float,
                    paper_fraction: float = 0.814):
    """Left: V(., T*) with the zero level sets of `level_sets` (T -> V) and the closed form's (dashed white);
    right: the certified safe fraction against the horizon for each model of `curves`, the paper's number dotted."""
    import matplotlib.pyplot as plt

    qc, qd = grid.axes
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.4))
    im = ax[0].contourf(qc, qd, v_star.T, levels=30, cmap="RdYlGn")
    plt.colorbar(im, ax=ax[0], label=f"V(x, T = {t_star:g})")
    for (T, v), c in zip(level_sets.items(), ("k", "0.3", "b", "m", "c")):
        ax[0].contour(qc, qd, v.T, levels=[0], colors=c, linewidths=1.5)
        ax[0].plot([], [], color=c, label=f"zero level, T = {T:g}")
    ax[0].contour(qc, qd, v_exact.T, levels=[0], colors="w", linestyles="--", linewidths=1)
    ax[0].set(xlabel="q_c (queue at S2)", ylabel="q_d (queue at S3)",
              title="public model: envelope {V > 0} against T")
    ax[0].legend(fontsize=7, loc="upper right")
    for k, v in curves.items():
        ax[1].plot(horizons, 100 * np.asarray(v), lw=2, label=labels.get(k, k))
    ax[1].axhline(100 * paper_fraction, color="r", ls=":", label=f"paper: {100 * paper_fraction:.1f}%")
    ax[1].axvline(t_star, color="gray", ls="--", lw=1)
    ax[1].set(xlabel="horizon T (time steps)", ylabel="certified safe fraction of the grid (%)",
              title="safe fraction against the horizon")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def filter_frames(grid, v_star, margin: float, queues, held, n_show: int = 400, n_frames: int = 4,
                  tail: int = 60, seed: int = 0):
    """Frames of one filtered run in the (q_c, q_d) plane: {V > m} green, its complement red, the zero level black,
    the last `tail` states of each frame as nominal (blue) or overriding (red cross) decisions."""
    import matplotlib.pyplot as plt

    qc, qd = grid.axes
    n_show = min(len(queues), n_show)
    frames = np.linspace(n_show // n_frames, n_show, n_frames).astype(int)
    rng = np.random.default_rng(seed)
    jit = lambda a: a + rng.uniform(-0.15, 0.15, a.shape)  # noqa: E731  integer queues: jitter shows the density
    fig, axes = plt.subplots(1, n_frames, figsize=(3.75 * n_frames, 3.9), sharey=True)
    for ax, k in zip(np.atleast_1d(axes), frames):
        ax.contourf(qc, qd, (v_star > margin).T, levels=[-0.5, 0.5, 1.5], colors=["#f4c7c3", "#d9ead3"])
        ax.contour(qc, qd, v_star.T, levels=[0], colors="k", linewidths=1)
        lo = max(0, k - tail)
        sel = np.arange(lo, k)
        ax.plot(jit(queues[lo:k, 0]), jit(queues[lo:k, 1]), "-", color="0.6", lw=0.6)
        ax.scatter(jit(queues[sel[~held[sel]], 0]), jit(queues[sel[~held[sel]], 1]), s=10, c="tab:blue",
                   label="nominal (1,1)")
        ax.scatter(jit(queues[sel[held[sel]], 0]), jit(queues[sel[held[sel]], 1]), s=14, c="tab:red", marker="x",
                   label="override: hold S3")
        ax.scatter(queues[k - 1, 0], queues[k - 1, 1], s=80, facecolors="none", edgecolors="k")
        ax.set(xlim=(0, 21), ylim=(-0.5, 8), xlabel="q_c", title=f"steps {lo}-{k} (filtered run)")
    axes[0].set_ylabel("q_d")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def filter_traces(q_uncontrolled, q_filtered, held, n_show: int = 400, cap: int = 20):
    """q_c and q_d of the paired uncontrolled and filtered runs against the step, the steps S3 was held shaded."""
    import matplotlib.pyplot as plt

    n_show = min(len(q_filtered), n_show)
    steps = np.arange(n_show)
    fig, ax = plt.subplots(2, 1, figsize=(12, 4.2), sharex=True)
    ax[0].plot(steps, q_uncontrolled[:n_show, 0], color="0.5", lw=1, label="q_c uncontrolled")
    ax[0].plot(steps, q_filtered[:n_show, 0], color="tab:blue", lw=1, label="q_c filtered")
    ax[0].axhline(cap, color="r", ls=":", lw=1)
    ax[0].legend(fontsize=8, ncol=2)
    ax[1].step(steps, q_uncontrolled[:n_show, 1], color="0.5", lw=1, where="post", label="q_d uncontrolled")
    ax[1].step(steps, q_filtered[:n_show, 1], color="tab:blue", lw=1, where="post", label="q_d filtered")
    ax[1].fill_between(steps, 0, held[:n_show] * 0.5, step="post", color="tab:red", alpha=0.4, label="S3 held")
    ax[1].set(xlabel="step", ylim=(-0.2, 7))
    ax[1].legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


FILTER_ROWS = {
    "steps": "steps",
    "deadlock steps (q_c >= 20)": "deadlock",
    "deadlock episodes": "deadlock_entry",
    "starvation steps (S3 idle, empty)": "starvation",
    "S3 held by the filter (with work)": "s3_held",
    "decisions outside the envelope (V <= 0)": "outside",
    "unsafe decisions (V <= m, not certified)": "unsafe",
    "overrides": "overrides",
}


def filter_totals(res: dict):
    """The filter experiment's totals, uncontrolled against filtered, and the throughput (a pandas DataFrame)."""
    import pandas as pd

    tot_u, tot_f = res["totals"]["uncontrolled"], res["totals"]["filtered"]
    table = pd.DataFrame({"uncontrolled": [f"{tot_u[k]:,}" for k in FILTER_ROWS.values()],
                          "HJ filtered": [f"{tot_f[k]:,}" for k in FILTER_ROWS.values()]}, index=list(FILTER_ROWS))
    table.loc["throughput (jobs / step)"] = [f"{res['throughput']['uncontrolled']:.4f}",
                                             f"{res['throughput']['filtered']:.4f}"]
    return table


def per_run_histograms(res: dict):
    """Histograms over the paired runs of deadlock and starvation steps per run, uncontrolled and filtered."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    for a, key, title in ((ax[0], "deadlock", "deadlock steps per run"),
                          (ax[1], "starvation", "starvation steps per run")):
        u_, f_ = res[f"per_run_{key}_uncontrolled"], res[f"per_run_{key}_filtered"]
        bins = np.linspace(0, max(u_.max(), f_.max(), 1) + 1, 25)
        a.hist(u_, bins=bins, alpha=0.6, label="uncontrolled")
        a.hist(f_, bins=bins, alpha=0.6, label="HJ filtered")
        a.set(title=title, xlabel="count", ylabel="runs")
        a.legend(fontsize=8)
    fig.tight_layout()
    return fig


SWEEP_COLUMNS = ["horizon", "margin", "outside (uncontrolled) %", "overrides %", "deadlock reduction %",
                 "starvation reduction %", "throughput lost %"]


def sweep_table(sweep: list[dict]):
    """The horizon x margin sweep of the filter experiment with its derived percentages (a pandas DataFrame)."""
    import pandas as pd

    sw = pd.DataFrame(sweep)
    sw["deadlock reduction %"] = 100 * (1 - sw.deadlock_filtered / sw.deadlock_uncontrolled.clip(lower=1))
    sw["starvation reduction %"] = 100 * (1 - sw.starvation_filtered / sw.starvation_uncontrolled.clip(lower=1))
    sw["outside (uncontrolled) %"] = 100 * sw.outside_uncontrolled
    sw["overrides %"] = 100 * sw.override_share
    sw["throughput lost %"] = 100 * sw.throughput_lost
    return sw


def sweep_figure(sw, margins):
    """Outside share, deadlock reduction and override share against the horizon, one line per margin."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    for m in margins:
        s = sw[sw.margin == m]
        for a, col in zip(ax, ("outside (uncontrolled) %", "deadlock reduction %", "overrides %")):
            a.plot(s.horizon, s[col], "o-", label=f"m = {m:g}")
    for a, t in zip(ax, ("uncontrolled decisions outside the envelope", "deadlock-step reduction",
                         "decisions overridden")):
        a.set(xlabel="horizon T", ylabel="%", title=t)
        a.legend(fontsize=7)
    fig.tight_layout()
    return fig


def composite_figure(scores: dict, paper_table: dict, weights: dict, composite_terms):
    """Stacked weighted terms of the composite score per method, the paper's table (N/A safety counted as 0
    violations) beside the measured inputs, the paper's stated composite as a red bar."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    names = list(weights)
    ticks, tick_labels = [], []
    for i, k in enumerate(scores):
        paper_in = {m: (0.0 if paper_table[k][m] is None else paper_table[k][m]) for m in names}
        for col, terms in enumerate((composite_terms(**paper_in), scores[k]["terms"])):
            x0, bottom = i * 3 + col, 0.0
            for j, m in enumerate(names):
                val = terms[m] or 0.0
                ax.bar(x0, val, bottom=bottom, color=f"C{j}", edgecolor="k", lw=0.5, hatch="//" if col else None,
                       label=m if (i == 0 and col == 0) else None)
                bottom += val
            if col == 1 and scores[k]["missing"]:
                ax.text(x0, bottom + 0.02, "missing:\n" + "\n".join(scores[k]["missing"]), ha="center",
                        va="bottom", fontsize=7)
            ticks.append(x0)
            tick_labels.append(f"{k}\n{'measured' if col else 'paper' + chr(39) + 's table'}")
        ax.plot([i * 3 - 0.4, i * 3 + 0.4], [paper_table[k]["composite"]] * 2, "r-", lw=3,
                label="paper's stated composite" if i == 0 else None)
    ax.set_xticks(ticks, tick_labels)
    ax.set(ylabel="weighted terms (stacked)", ylim=(0, 1.15),
           title="composite score by term (paper's N/A safety rate counted as 0 violations)")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    return fig
