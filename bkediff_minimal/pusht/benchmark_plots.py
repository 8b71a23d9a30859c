"""Figures and tables of the benchmark chapter (10): start states, the success tolerance, demonstrations, the
expert's and the random policy's evaluation, the laws of the two seed conventions' start states. The study's
figures are `pusht.plots`."""
from __future__ import annotations

import numpy as np

from .geometry import GOAL_POSE, SUCCESS_THRESHOLD, coverage, reward_from_coverage


def start_states(env, seeds, title="Start states of the first evaluation seeds (goal in green)"):
    """One rendered frame per seed (the environment's reset of that seed), its coverage in the title."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(seeds), figsize=(2.75 * len(seeds), 3), squeeze=False)
    for ax, seed in zip(axes[0], seeds):
        _, info = env.reset(seed=seed)
        ax.imshow(env.render(draw_action=False))
        ax.axis("off")
        ax.set_title(f"seed {seed}\ncoverage {info['coverage']:.2f}", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def success_tolerance(max_shift: float = 20.0, n: int = 81) -> dict:
    """Coverage of the goal T against a shift in x (px) and a rotation (degrees) of the block away from the goal,
    and the first pose error at which the coverage is no longer above the success threshold."""
    shift = np.linspace(0.0, max_shift, n)
    deg = shift / 2
    cov_x = np.array([coverage(GOAL_POSE + [d, 0, 0]) for d in shift])
    cov_t = np.array([coverage(GOAL_POSE + [0, 0, np.deg2rad(d)]) for d in deg])
    return dict(shift_px=shift, rotation_deg=deg, coverage_shift=cov_x, coverage_rotation=cov_t,
                tol_px=float(shift[np.argmax(cov_x <= SUCCESS_THRESHOLD)]),
                tol_deg=float(deg[np.argmax(cov_t <= SUCCESS_THRESHOLD)]))


def reward_and_tolerance(tol: dict):
    """Left: the reward as a function of the coverage; right: the coverage against the pose error (`tol` from
    `success_tolerance`), with the success threshold dashed."""
    import matplotlib.pyplot as plt


    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    c = np.linspace(0, 1, 101)
    axes[0].plot(c, [reward_from_coverage(v) for v in c])
    axes[0].axvline(SUCCESS_THRESHOLD, ls="--", c="gray")
    axes[0].set(xlabel="coverage", ylabel="reward", title="reward = clip(coverage / 0.95, 0, 1)")
    axes[1].plot(tol["shift_px"], tol["coverage_shift"], label="shift in x (px)")
    axes[1].plot(tol["rotation_deg"], tol["coverage_rotation"], label="rotation (degrees)")
    axes[1].axhline(SUCCESS_THRESHOLD, ls="--", c="gray")
    axes[1].set(xlabel="pose error", ylabel="coverage", title="how precise success is")
    axes[1].legend()
    fig.tight_layout()
    return fig


def gif_html(paths, width: int = 320, alt: str = "episode") -> str:
    """An HTML fragment that embeds GIF files inline (base64), side by side."""
    import base64
    from pathlib import Path

    return "".join(f'<img src="data:image/gif;base64,{base64.b64encode(Path(p).read_bytes()).decode()}" '
                   f'width="{width}" alt="{alt}" style="margin-right:8px"/>' for p in paths)


def demonstrations_figure(episodes: list[dict]):
    """Four panels over the demonstration episodes: lengths, coverage over time (median and 10/90% quantiles),
    start positions of block and agent, start block angles."""
    import matplotlib.pyplot as plt


    lengths = np.array([len(e["actions"]) for e in episodes])
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.2))
    axes[0].hist(lengths, bins=25)
    axes[0].set(xlabel="episode length (steps)", ylabel="episodes")
    grid = np.arange(0, lengths.max())
    cov = np.array([[e["coverage"][min(t, len(e["coverage"]) - 1)] for t in grid] for e in episodes])
    for q, ls in [(0.5, "-"), (0.1, ":"), (0.9, ":")]:
        axes[1].plot(grid, np.quantile(cov, q, axis=0), ls, c="C0")
    axes[1].axhline(SUCCESS_THRESHOLD, ls="--", c="gray")
    axes[1].set(xlabel="step", ylabel="coverage", title="coverage over time (median, 10/90%)")
    starts = np.array([e["states"][0] for e in episodes])
    axes[2].scatter(starts[:, 2], starts[:, 3], s=6, label="block")
    axes[2].scatter(starts[:, 0], starts[:, 1], s=6, label="agent")
    axes[2].set(xlim=(0, 512), ylim=(512, 0), aspect="equal", title="start positions")
    axes[2].legend(fontsize=8)
    axes[3].hist(starts[:, 4], bins=24)
    axes[3].set(xlabel="start block angle (rad, mod 2 pi)")
    fig.tight_layout()
    return fig


def evaluation_table(results: dict, cfg, profile: str) -> str:
    """Markdown table of `evaluate` results per policy name: score, success rate, mean length, throughput."""
    rows = [f"| {name} | {r['mean_score']:.3f} | {r['success_rate']:.2f} | {np.mean(r['length']):.0f} | "
            f"{r['episodes_per_minute']:.1f} |" for name, r in results.items()]
    return (f"Evaluation seeds {cfg.seed_start}..{cfg.seed_start + cfg.n_episodes - 1}, at most {cfg.max_steps} "
            f"steps, profile `{profile}`.\n\n| policy | score | success rate | mean length | episodes / min "
            "(2 workers) |\n|---|---|---|---|---|\n" + "\n".join(rows))


def evaluation_success_curves(results: dict, max_steps: int):
    """The per-step success curve of every policy in `results` (name -> `evaluate` result)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, r in results.items():
        ax.plot(np.arange(1, max_steps + 1), r["success_curve"], label=name)
    ax.set(xlabel="step", ylabel="fraction succeeded", title="per-step success curve", ylim=(-0.02, 1.02))
    ax.legend()
    fig.tight_layout()
    return fig


def start_state_laws(starts: dict):
    """Histograms of block x, block y and block angle (mod 2 pi) of start states per seed convention
    (`starts` maps a convention to an (n, 5) array of start states)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(9, 2.6))
    for c, st in starts.items():
        for ax, col in zip(axes, (st[:, 2], st[:, 3], np.mod(st[:, 4], 2 * np.pi))):
            ax.hist(col, bins=30, histtype="step", density=True, label=c)
    for ax, t in zip(axes, ("block x", "block y", "block angle (mod 2 pi)")):
        ax.set(title=t, yticks=[])
    n = len(next(iter(starts.values())))
    fig.suptitle(f"Start states of {n:,} seeds: Diffusion Policy's convention vs gym-pusht's reset(seed)")
    axes[0].legend()
    fig.tight_layout()
    return fig
