"""Markdown tables of the PushT chapters (10-13), built from the records they read.

Each function takes the data a chapter already holds (a study dict of `study_report`, the recorded recipe sweep,
`study_report.failure_auroc` results, the claims table of `report`) and returns Markdown text; the chapters
display it. Numbers are formatted, never changed.
"""
from __future__ import annotations

import numpy as np

from .. import report
from .arms import COLORED_CM_XI, WHITE_MSE
from .study_report import arm_difference, arm_metric, arm_units


def markdown(header: list[str], rows: list[list]) -> str:
    """A Markdown table; cells are written with `str` (pipes escaped)."""
    esc = lambda v: str(v).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(map(esc, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
    return "\n".join(lines)


def claims(ids, profile: str | None = None, images: bool = False) -> str:
    """The report's rows for the claim ids `ids` (id, claim, paper, measured, status, note; with `images`, the
    vision study's answer beside the state study's)."""
    keys = ("id", "claim", "paper", "measured", "status", *(("images",) if images else ()), "note")
    rows = [[r[k] for k in keys] for r in report.claims_table(profile) if r["id"] in set(ids)]
    return markdown(list(keys), rows)


SWEEP_COLUMNS = ("name", "arm", "down_dims", "lr", "samples", "train_tflop", "samples_per_s", "ema_val_mse", "score",
                 "success", "n_episodes")


def recipe_sweep(runs: list[dict], cols=SWEEP_COLUMNS) -> str:
    """One row per run of the recipe sweep; floats to 4 significant digits, a missing entry as a dash."""
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else ("—" if v is None else str(v))  # noqa: E731
    return markdown(list(cols), [[fmt(r.get(c)) for c in cols] for r in runs])


def jerk(study: dict, arms, arrays: dict) -> str:
    """Per arm: the mean over seeds of each seed's mean action jerk over its episodes, and the spread over seeds
    (`arrays` from `study_report.unit_arrays`)."""
    rows = []
    for arm in arms:
        per_seed = [float(np.nanmean(arrays[f"{u['name']}/jerk_episode"])) for u in study["units"] if u["arm"] == arm]
        spread = f"{np.std(per_seed, ddof=1):.1f}" if len(per_seed) > 1 else "1 seed"
        rows.append([arm, f"{np.mean(per_seed):.1f}", spread])
    return markdown(["arm", "jerk, mean over episodes (px^2)", "spread over seeds"], rows)


def arm_differences(study: dict, pairs) -> list[dict]:
    """For each (a, b, what) in `pairs` with both arms in the study: the difference of arm mean scores, its
    standard error, and whether it is clear (more than two standard errors)."""
    out = []
    for a, b, what in pairs:
        if arm_units(study, a) and arm_units(study, b):
            d, se = arm_difference(study, a, b)
            out.append(dict(a=a, b=b, what=what, diff=d, se=se, clear=bool(abs(d) > 2 * se)))
    return out


def residual_summary(study: dict, alpha_arms: dict, keys,
                     extra_arms=(WHITE_MSE.name, COLORED_CM_XI.name)) -> tuple[str, dict]:
    """Per arm of the alpha sweep (and `extra_arms`): the arm mean of each residual key; returns the Markdown table
    and the stats {key: {alpha: arm_metric}} of the alpha arms."""
    present = [a for a in sorted(alpha_arms) if arm_units(study, alpha_arms[a])]
    stats = {k: {a: arm_metric(study, alpha_arms[a], k) for a in present} for k in keys}
    rows = [[alpha_arms[a], f"{a:g}"] + [f"{stats[k][a]['mean']:.4f}" for k in keys] for a in present]
    rows += [[arm, "—"] + [f"{arm_metric(study, arm, k)['mean']:.4f}" for k in keys]
             for arm in extra_arms if arm_units(study, arm)]
    return markdown(["arm", "alpha", *keys], rows), stats


AUROC_LABELS = {"rev": "R_rev", "rev_cm": "precision-weighted", "drift": "drift"}


def failure_aurocs(fa: dict, labels: dict = AUROC_LABELS) -> str:
    """The failure-predictor table: rollouts, failures and the AUROC of every score per arm, within arms and pooled
    (`fa` maps a score key to `study_report.failure_auroc`'s result)."""
    first = next(iter(fa.values()))
    rows = [[arm, n, nf] + [f"{fa[k]['per_arm'][arm][0]:.2f}" for k in fa]
            for arm, (_, n, nf) in first["per_arm"].items()]
    rows.append(["within arms (weighted)", "", ""] + [f"{fa[k]['within']:.2f}" for k in fa])
    rows.append(["all arms pooled", len(first["failed"]), int(first["failed"].sum())]
                + [f"{fa[k]['pooled']:.2f}" for k in fa])
    header = ["arm", "rollouts", "failures (max reward < 0.5)"] + [f"AUROC {labels.get(k, k)}" for k in fa]
    return markdown(header, rows)


def switch_rows(rows: list[dict]) -> str:
    """The switched samplers of `error_analysis.switch_table`: who runs which steps, score, success, and the paired
    difference against each pure arm."""
    arms = list(rows[0]["vs"])
    body = [[r["early"], r["late"], r["switch_t"], f"{r['n_early']} of 10", f"{r['score']:.3f}",
             f"{r['success_rate']:.2f}"] + [f"{r['vs'][a][0]:+.3f} ± {r['vs'][a][1]:.3f}" for a in arms]
            for r in sorted(rows, key=lambda r: (r["order"], -r["switch_t"]))]
    return markdown(["early denoiser (t >= s)", "late denoiser", "s", "early steps", "score", "success"]
                    + [f"vs {a} alone" for a in arms], body)
