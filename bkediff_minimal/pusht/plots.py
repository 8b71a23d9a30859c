"""Figures of the PushT chapters (11, 12, 13), drawn from a study dict (`study_report.collect` or `recorded_study`).

Every function takes the study (units with 'arm', 'seed', 'train', 'eval', 'diag') and returns a matplotlib
figure; the chapters call them and explain them. Colours are fixed per arm (`pusht.arms`) so the figures read
together. The benchmark chapter's figures are `pusht.benchmark_plots` (also reachable here, as ``plots.<name>``).
"""
from __future__ import annotations

import numpy as np

from .arms import BASELINE, colour as _color
from .benchmark_plots import (  # the benchmark chapter's figures, re-exported: the chapters call plots.<name>
    demonstrations_figure as demonstrations_figure,
    evaluation_success_curves as evaluation_success_curves,
    evaluation_table as evaluation_table,
    gif_html as gif_html,
    reward_and_tolerance as reward_and_tolerance,
    start_state_laws as start_state_laws,
    start_states as start_states,
    success_tolerance as success_tolerance,
)
from .protocol import CONVENTION_NAMES, alpha_family
from .study_report import arm_order


def _arms(study: dict) -> list[str]:
    return arm_order(u["arm"] for u in study["units"])


def training_curves(study: dict, arms=None, figsize=(12, 3.6)):
    """Three panels per epoch: each arm's own training loss, its own validation loss, and the fair comparison (the
    noise-MSE of the EMA weights on one fixed validation draw). One line per seed (P8, P9)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=figsize)
    arms = arms or _arms(study)
    for u in study["units"]:
        if u["arm"] not in arms:
            continue
        h = u["train"]["history"]
        samples = np.asarray(h["step"], float) * u["train"]["config"]["batch_size"] / 1e6 \
            if "config" in u["train"] else np.asarray(h["step"], float)
        lab = u["arm"] if u["seed"] == min(v["seed"] for v in study["units"] if v["arm"] == u["arm"]) else None
        for ax, key in zip(axes, ("train_loss", "val_loss", "ema_val_mse")):
            ax.semilogy(samples, h[key], color=_color(u["arm"]), lw=1.2, alpha=0.85, label=lab)
    titles = ("training loss (each arm's own loss)", "validation loss (own loss, raw weights)",
              "fair: validation noise-MSE (EMA, same draw)")
    for ax, t in zip(axes, titles):
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("training samples (millions)" if "config" in study["units"][0]["train"] else "step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def scores(study: dict, sampler: str | None = None, key: str = "score", ax=None, random_score: float | None = None):
    """Bar per arm: mean over seeds of `key` (score or success_rate), each seed a dot (the inference rewards per
    arm of the paper's figure)."""
    import matplotlib.pyplot as plt

    s = sampler or study["sampler"]
    arms = _arms(study)
    if ax is None:
        fig, ax = plt.subplots(figsize=(max(5, 0.8 * len(arms) + 2), 3.4))
    else:
        fig = ax.figure
    for i, arm in enumerate(arms):
        vals = [u["eval"][s][key] for u in study["units"] if u["arm"] == arm]
        ax.bar(i, np.mean(vals), color=_color(arm), alpha=0.6)
        ax.plot(np.full(len(vals), i) + np.linspace(-0.12, 0.12, len(vals)), vals, "o", color="k", ms=4)
    if random_score is not None:
        ax.axhline(random_score, color="gray", ls="--", lw=1, label=f"random policy ({random_score:.2f})")
        ax.legend(fontsize=8)
    ax.set_xticks(range(len(arms)), arms, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel({"score": "score (mean max reward)", "success_rate": "success rate"}.get(key, key))
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{key} per arm, sampler {s} (bars: mean over seeds; dots: seeds)", fontsize=9)
    fig.tight_layout()
    return fig


def success_curves(study: dict, arms=None, sampler: str | None = None, ax=None, score_steps: int | None = None):
    """Fraction of episodes solved by step t, mean over seeds (band: min-max over seeds) (P10, P11)."""
    import matplotlib.pyplot as plt

    s = sampler or study["sampler"]
    arms = arms or _arms(study)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
    else:
        fig = ax.figure
    for arm in arms:
        cs = np.array([u["eval"][s]["success_curve"] for u in study["units"] if u["arm"] == arm], float)
        if not len(cs):
            continue
        t = np.arange(1, cs.shape[1] + 1)
        ax.plot(t, cs.mean(0), color=_color(arm), label=f"{arm} ({len(cs)} seeds)")
        if len(cs) > 1:
            ax.fill_between(t, cs.min(0), cs.max(0), color=_color(arm), alpha=0.15)
    ss = score_steps or study.get("score_steps")
    if ss:
        ax.axvline(ss, color="gray", ls=":", lw=1)
    ax.set_xlabel("env step")
    ax.set_ylabel("fraction of episodes solved")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def residual_along_rollouts(study: dict, arms, key: str = "rev_call", episodes: dict | None = None,
                            action_horizon: int = 8, nrows: int = 2, ncols: int = 3, sharey: bool = True):
    """Grid of panels, one per arm: the per-call residual along the rollout (mean over episodes and seeds, band
    25-75%), against the env step of the call (the paper's 2 x 3 grid over alpha, P2-P7, P16).

    `episodes` maps '<unit>/<key>' to (N episodes, M calls) arrays (``episodes.npz`` of the recorded study, or
    the live units' diag.npz gathered by `study_report.unit_arrays`)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.6 * nrows), sharey=sharey, squeeze=False)
    for ax, arm in zip(axes.flat, arms):
        rows = [episodes[f"{u['name']}/{key}"] for u in study["units"] if u["arm"] == arm
                and f"{u['name']}/{key}" in episodes]
        if not rows:
            ax.set_title(f"{arm}: not run", fontsize=9)
            continue
        M = max(r.shape[1] for r in rows)
        R = np.concatenate([np.pad(r.astype(float), ((0, 0), (0, M - r.shape[1])), constant_values=np.nan)
                            for r in rows])
        k = np.arange(M) * action_horizon
        with np.errstate(all="ignore"):
            med, lo, hi = np.nanmean(R, 0), np.nanpercentile(R, 25, 0), np.nanpercentile(R, 75, 0)
        n_alive = np.isfinite(R).sum(0)
        ok = n_alive >= max(3, 0.1 * len(R))
        ax.plot(k[ok], med[ok], color=_color(arm))
        ax.fill_between(k[ok], lo[ok], hi[ok], color=_color(arm), alpha=0.2)
        ax.set_title(f"{arm}: mean {np.nanmean(R):.3f}", fontsize=9)
        ax.set_xlabel("env step of the call")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel({"rev_call": r"$\Vert R_{rev}\Vert_H$", "drift_call": "inter-step drift",
                       "rev_cm_call": r"$\Vert L^{-1}R_{rev}\Vert$"}.get(key, key))
    for ax in list(axes.flat)[len(arms):]:
        ax.axis("off")
    fig.tight_layout()
    return fig


def residual_vs_alpha(alphas, stats: dict, keys=("rev_mean", "rev_cm_mean"), labels=None, ax=None):
    """Mean residual of each alpha (P7): `stats[key][alpha]` = `study_report.arm_metric` dicts; error bars: sd over
    seeds, or the episode s.e. for single-seed arms."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(5.6, 3.4))
    else:
        fig = ax.figure
    for j, key in enumerate(keys):
        m = np.array([stats[key][a]["mean"] for a in alphas])
        e = np.array([stats[key][a]["sd"] if stats[key][a]["n"] > 1 else stats[key][a]["se"] for a in alphas])
        ax.errorbar(alphas, m, yerr=e, fmt="o-", capsize=3, label=(labels or keys)[j])
    ax.set_xlabel(r"$\alpha$ (0: MSE, 1: Cameron-Martin)")
    ax.set_ylabel("mean residual along rollouts")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def failure_predictor(study: dict, key: str = "rev_episode", sampler: str | None = None, thresholds=(0.10, 0.15),
                      ax=None):
    """Each rollout's mean residual against its max reward, coloured by arm, with the paper's thresholds (P12)."""
    import matplotlib.pyplot as plt

    s = sampler or study["sampler"]
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.0, 3.8))
    else:
        fig = ax.figure
    for arm in _arms(study):
        x = np.concatenate([np.asarray(u["diag"][key], float) for u in study["units"] if u["arm"] == arm])
        y = np.concatenate([np.asarray(u["eval"][s]["max_reward"], float) for u in study["units"] if u["arm"] == arm])
        ax.scatter(x, y, s=9, alpha=0.6, color=_color(arm), label=arm)
    for t in thresholds:
        ax.axvline(t, color="gray", ls="--", lw=1)
    ax.axhline(0.5, color="gray", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("rollout's mean residual (log)")
    ax.set_ylabel("max reward of the rollout")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return fig


def score_vs_compute(runs: list[dict], ax=None, random_score: float | None = None):
    """Recipe sweep: score on the evaluated episodes against training TFLOP, one marker per run (label = name)."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
    else:
        fig = ax.figure
    for r in runs:
        if r.get("score") is None:
            continue
        arm = r.get("arm", BASELINE)
        ax.plot(r["train_tflop"], r["score"], "o" if arm == BASELINE else "s", color=_color(arm), ms=6)
        ax.annotate(r["name"], (r["train_tflop"], r["score"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    if random_score is not None:
        ax.axhline(random_score, color="gray", ls="--", lw=1, label="random policy")
        ax.legend(fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("training compute (TFLOP, forward + backward)")
    ax.set_ylabel("score")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def reward_curves(study: dict, arms, episodes: dict, ax=None):
    """Mean reward along the rollout per env step, per arm (an episode that ended keeps its last reward): the
    paper's "inference rewards" figure for the training losses."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
    else:
        fig = ax.figure
    for arm in arms:
        rows = [np.asarray(episodes[f"{u['name']}/rewards"], float) for u in study["units"]
                if u["arm"] == arm and f"{u['name']}/rewards" in episodes]
        if not rows:
            continue
        R = np.concatenate(rows)
        for r in R:  # forward-fill after the end of the episode (success ends it at reward 1)
            last = np.where(np.isfinite(r))[0]
            if len(last):
                r[last[-1] + 1:] = r[last[-1]]
        t = np.arange(1, R.shape[1] + 1)
        ax.plot(t, np.nanmean(R, 0), color=_color(arm), label=f"{arm} ({len(rows)} seeds)")
    ax.set_xlabel("env step")
    ax.set_ylabel("mean reward")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def error_by_step_figure(errors: dict):
    """Two panels over the sampler's steps t (noisiest first): the noise-prediction MSE and the clean-chunk error
    in the 3 smoothest modes of K, one line per policy; `errors` maps a label (an arm) to `error_by_step`'s dict."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    for arm, r in errors.items():
        kw = dict(color=_color(arm), label=arm, marker="o", ms=3)
        axes[0].semilogy(r["steps"], r["noise_mse"], **kw)
        axes[1].semilogy(r["steps"], r["x0_top3"], **kw)
        axes[2].semilogy(r["steps"], r["x0_rest"], **kw)
    titles = (r"noise error $E|\hat\eta-\eta|^2$", r"clean-chunk error, top-3 modes of $K$",
              r"clean-chunk error, other modes")
    for ax, ti in zip(axes, titles):
        ax.set_xlabel("diffusion step t (the sampler runs left to right)")
        ax.invert_xaxis()
        ax.set_title(ti, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def switch_figure(rows: list[dict], pure: dict[str, float]):
    """Closed-loop score of the switched samplers against the switch step s, one line per order ('A for t >= s,
    then B'), with the pure arms' scores as horizontal lines; `rows` from `error_analysis.switch_table`."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for order in dict.fromkeys(r["order"] for r in rows):
        rr = sorted((r for r in rows if r["order"] == order), key=lambda r: r["switch_t"])
        e, l = rr[0]["early"], rr[0]["late"]
        s = [r["switch_t"] for r in rr]
        se = [np.std(r["max_reward"], ddof=1) / np.sqrt(len(r["max_reward"])) for r in rr]
        ax.errorbar(s, [r["score"] for r in rr], yerr=se, marker="o", capsize=3, color=_color(e),
                    label=f"{e} for t >= s, then {l}")
    for arm, v in pure.items():
        ax.axhline(v, color=_color(arm), ls="--", lw=1, label=f"{arm} alone")
    ax.set_xlabel("switch step s")
    ax.set_ylabel("score (mean max reward)")
    ax.set_ylim(0, 1.05)
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig


def protocol_score_vs_alpha(rows: list[dict], conventions, reference: str = BASELINE, ax=None):
    """The protocol's score of the colored-noise family against the weight alpha of the CM loss (colored-MSE at 0,
    the mixed arms, colored-CM at 1): `protocol.arm_table` rows, each arm pooled over its scored seeds with its
    two-level 95% interval, one line per seed convention; the `reference` arm's pooled interval as a band."""
    import matplotlib.pyplot as plt


    if ax is None:
        fig, ax = plt.subplots(figsize=(6.2, 3.4))
    else:
        fig = ax.figure
    family = alpha_family(rows)
    ref = next((r for r in rows if r["arm"] == reference), None)
    for j, conv in enumerate(conventions):
        a = np.array([x for x, _ in family])
        s = [r[f"score_{conv}"] for _, r in family]
        m = np.array([v["mean"] for v in s])
        err = np.array([[v["mean"] - v["lo"] for v in s], [v["hi"] - v["mean"] for v in s]])
        line = ax.errorbar(a + (j - 0.5) * 0.012, m, yerr=err, fmt="o-", capsize=3, label=CONVENTION_NAMES[conv])
        if ref is not None:
            r = ref[f"score_{conv}"]
            ax.axhspan(r["lo"], r["hi"], color=line[0].get_color(), alpha=0.12)
    if ref is not None:
        ax.plot([], [], color="#7f7f7f", alpha=0.4, lw=6, label=f"{reference} (band: its interval)")
    ax.set_xlabel(r"$\alpha$ of the loss (0: colored-MSE, 1: colored-CM)")
    ax.set_ylabel("score (200 episodes per seed)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


# --- chapter 11: training ---------------------------------------------------------------------------------------


def training_pair(obs, act, executed: slice = slice(1, 9)):
    """One training pair in env units: the action chunk, its executed part, the agent's last states, the block."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    ax.plot(act[:, 0], act[:, 1], "o-", ms=3, label=f"action chunk ({len(act)} targets)")
    ax.plot(act[executed, 0], act[executed, 1], "o", ms=6, mfc="none", color="C3",
            label=f"executed part ({len(act[executed])})")
    ax.plot(obs[:, 0], obs[:, 1], "s", color="k", label=f"agent, last {len(obs)} states")
    ax.plot(obs[-1, 2], obs[-1, 3], "*", ms=12, color="C2", label="block position")
    ax.set_xlim(0, 512)
    ax.set_ylim(512, 0)
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("one training pair (env units)", fontsize=9)
    return fig


def per_mode_errors(errors: dict, keys=("rel",), arms: dict | None = None):
    """Error per eigenmode of K, one line per policy (`errors` maps a label to `train.per_mode_error`'s dict); one
    panel per key ('rel': relative to the target's variance, with the level 1 dashed; 'mode_mse': absolute)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(6.2 if len(keys) == 1 else 11, 3.4), squeeze=False)
    ylabels = {"rel": "relative error per mode", "mode_mse": "absolute error per mode (noise units)"}
    for ax, key in zip(axes[0], keys):
        for name, r in errors.items():
            arm = (arms or {}).get(name, name)
            ax.semilogy(range(1, len(r[key]) + 1), r[key], "o-", color=_color(arm), label=name)
        if key == "rel":
            ax.axhline(1.0, color="gray", ls="--", lw=1)
        ax.set_xlabel("mode k of K (largest eigenvalue first)")
        ax.set_ylabel(ylabels.get(key, key))
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


# --- chapter 12: the residual along one rollout ---------------------------------------------------------------


def one_rollout_diagnostics(call_steps, residuals: dict, drift, rewards, title: str = ""):
    """Left: the residual norms (`residuals` maps 'rev', 'rev_cm', 'fwd' to one value per policy call) and the
    inter-step drift against the env step of the call; right: the reward along the same rollout."""
    import matplotlib.pyplot as plt

    labels = {"rev": r"$\Vert R_{rev}\Vert_H$", "rev_cm": r"$\Vert L^{-1}R_{rev}\Vert$",
              "fwd": r"$\Vert R_{fwd}[\hat x_0]\Vert_H$"}
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.4))
    for key, v in residuals.items():
        ax[0].plot(call_steps, v, "o-", ms=3, label=labels.get(key, key))
    ax[0].plot(call_steps, drift, "s-", ms=3, label="inter-step drift")
    ax[0].set_xlabel("env step of the call")
    ax[0].legend(fontsize=7)
    ax[0].set_title(title, fontsize=9)
    ax[1].plot(np.arange(1, len(rewards) + 1), rewards, color="k")
    ax[1].set(xlabel="env step", ylabel="reward (coverage / 0.95)")
    ax[1].set_title("the same rollout", fontsize=9)
    fig.tight_layout()
    return fig
