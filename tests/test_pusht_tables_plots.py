"""The PushT chapters' tables and figures (bkediff_minimal.pusht.tables, .plots) on real inputs: the recorded
study, the environment, the shipped demonstrations and evaluator results."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bkediff_minimal.pusht import plots, study_report, tables  # noqa: E402
from bkediff_minimal.pusht.geometry import SUCCESS_THRESHOLD  # noqa: E402


@pytest.fixture(scope="module")
def rec():
    r = study_report.recorded_study()
    if r is None:
        pytest.skip("no recorded study")
    return r


def _cells(md: str) -> list[list[str]]:
    lines = md.splitlines()
    assert set(lines[1]) <= set("|-")
    return [[c.strip() for c in line.strip("|").split(" | ")] for line in lines[2:]]


def test_markdown_escapes_pipes_and_counts_columns():
    md = tables.markdown(["a", "b"], [[1, "x|y"], [2.5, None]])
    assert md.splitlines()[0] == "| a | b |" and md.splitlines()[1] == "|---|---|"
    assert "x\\|y" in md and len(md.splitlines()) == 4


def test_recipe_sweep_formats_and_marks_missing():
    md = tables.recipe_sweep([dict(name="r1", lr=0.001, score=0.123456)], cols=("name", "lr", "score", "samples"))
    assert _cells(md) == [["r1", "0.001", "0.1235", "—"]]


def test_jerk_and_differences_follow_the_study(rec):
    arrays = study_report.unit_arrays(rec)
    arm = "white-mse"
    cells = _cells(tables.jerk(rec, [arm], arrays))[0]
    per_seed = [np.nanmean(arrays[f"{u['name']}/jerk_episode"]) for u in study_report.arm_units(rec, arm)]
    assert cells[0] == arm and float(cells[1]) == pytest.approx(np.mean(per_seed), abs=0.051)
    diffs = tables.arm_differences(rec, [("colored-cm", "colored-mse", "loss"), ("nope", "white-mse", "absent")])
    assert [d["what"] for d in diffs] == ["loss"]
    d, se = study_report.arm_difference(rec, "colored-cm", "colored-mse")
    assert diffs[0]["diff"] == d and diffs[0]["clear"] == (abs(d) > 2 * se)


def test_residual_summary_and_failure_table(rec):
    keys = ("rev_mean", "drift_mean")
    md, stats = tables.residual_summary(rec, study_report.ALPHA_ARMS, keys)
    rows = _cells(md)
    alphas = list(stats[keys[0]])
    assert [r[0] for r in rows[:len(alphas)]] == [study_report.ALPHA_ARMS[a] for a in alphas]
    a0 = alphas[0]
    assert float(rows[0][2]) == pytest.approx(stats["rev_mean"][a0]["mean"], abs=5e-5)
    fa = {k: study_report.failure_auroc(rec, k, failure="max_reward") for k in ("rev", "drift")}
    rows = _cells(tables.failure_aurocs(fa))
    assert rows[-1][0] == "all arms pooled" and int(rows[-1][1]) == len(fa["rev"]["failed"])
    assert float(rows[-2][3]) == pytest.approx(fa["rev"]["within"], abs=0.005)
    assert sum(int(r[2]) for r in rows[:-2]) == int(fa["rev"]["failed"].sum())


def test_claims_table_holds_the_ids_asked_for():
    rows = _cells(tables.claims(("P1", "P12")))
    assert sorted(r[0] for r in rows) == ["P1", "P12"]


def test_success_tolerance_brackets_the_threshold():
    tol = plots.success_tolerance()
    i = int(np.argmax(tol["coverage_shift"] <= SUCCESS_THRESHOLD))
    assert i > 0 and tol["coverage_shift"][i - 1] > SUCCESS_THRESHOLD and tol["tol_px"] == tol["shift_px"][i]
    assert tol["coverage_shift"][0] == pytest.approx(1.0) and 0 < tol["tol_deg"] < tol["tol_px"]


def test_chapter_10_figures_and_table(tmp_path):
    from bkediff_minimal.pusht import PushTEnv, dataset as demos
    from bkediff_minimal.pusht.env import sample_initial_state
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig

    eps = demos.episodes(demos.load())[:5]
    starts = {c: np.array([sample_initial_state(100_000 + i, c) for i in range(20)]) for c in ("dp", "gym")}
    curves = {"a": dict(mean_score=0.5, success_rate=0.25, length=[10, 20], episodes_per_minute=3.0,
                        success_curve=np.linspace(0, 0.25, 30))}
    figs = [plots.start_states(PushTEnv(render_size=64), [100000, 100001]),
            plots.reward_and_tolerance(plots.success_tolerance(max_shift=5, n=6)),
            plots.demonstrations_figure(eps), plots.start_state_laws(starts),
            plots.evaluation_success_curves(curves, 30)]
    assert [len(f.axes) for f in figs] == [2, 2, 4, 3, 1]
    cfg = PushTEvalConfig(n_episodes=2, max_steps=30, n_workers=1)
    assert _cells(plots.evaluation_table(curves, cfg, "ci").split("\n\n")[1]) == [["a", "0.500", "0.25", "15", "3.0"]]
    gif = tmp_path / "x.gif"
    gif.write_bytes(b"GIF89a-test")
    assert plots.gif_html([gif, gif]).count("data:image/gif;base64,R0lGODlh") == 2
    plt.close("all")


def test_protocol_score_vs_alpha_draws_the_colored_family_per_convention():
    iv = lambda m: {"mean": m, "lo": m - 0.05, "hi": m + 0.05}  # noqa: E731
    rows = [{"arm": a, "score_dp": iv(m), "score_gym": iv(m - 0.01)} for a, m in
            (("white-mse", 0.9), ("colored-cm", 0.4), ("colored-mse", 0.85), ("colored-mixed0.5", 0.7),
             ("colored-cm-xi", 0.75))]
    ax = plots.protocol_score_vs_alpha(rows, ("dp", "gym")).axes[0]
    lines = [c.lines[0] for c in ax.containers]  # one error-bar line per convention
    assert len(lines) == 2
    np.testing.assert_allclose(lines[0].get_ydata(), [0.85, 0.7, 0.4])  # the family: alpha 0, 0.5, 1
    np.testing.assert_allclose(lines[1].get_ydata(), [0.84, 0.69, 0.39])
    assert len(ax.patches) == 2  # white-MSE's interval, once per convention
    plt.close("all")


def test_chapter_11_12_figures():
    rng = np.random.default_rng(0)
    errs = {"white-mse": dict(rel=rng.uniform(0.1, 1, 16), mode_mse=rng.uniform(0.01, 1, 16))}
    figs = [plots.training_pair(rng.uniform(0, 512, (2, 5)), rng.uniform(0, 512, (16, 2))),
            plots.per_mode_errors(errs), plots.per_mode_errors(errs, keys=("rel", "mode_mse")),
            plots.one_rollout_diagnostics(np.arange(0, 40, 8), {"rev": rng.uniform(size=5)}, rng.uniform(size=5),
                                          rng.uniform(size=40))]
    assert [len(f.axes) for f in figs] == [1, 1, 2, 2]
    assert len(figs[1].axes[0].lines) == 2  # the policy's curve and the level 1
    plt.close("all")
