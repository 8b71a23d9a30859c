"""The PushT study: unit pipeline, plan runner with locks, summaries, claims and the recorded result."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bkediff_minimal import report
from bkediff_minimal.experiments import jobs
from bkediff_minimal.pusht import study, study_report
from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
from bkediff_minimal.pusht.policy import DiffusionPolicy, policy_factory
from bkediff_minimal.pusht.study import PushTStudyConfig


def test_parse_sampler_and_unit():
    assert study.parse_sampler("ddpm100") == dict(sampler="ddpm", num_inference_steps=100, ddim_eta=0.0)
    assert study.parse_sampler("ddim10-eta1") == dict(sampler="ddim", num_inference_steps=10, ddim_eta=1.0)
    assert study.parse_sampler("ddim20-eta0.5")["ddim_eta"] == 0.5
    for bad in ("ddim", "ddpm100-eta1", "ddim10-eta2", "euler10"):
        with pytest.raises(ValueError, match="sampler"):
            study.parse_sampler(bad)
    assert study.parse_unit("colored-mixed0.25:3") == ("colored-mixed0.25", 3)
    for bad in ("white-mse", "white-mse:x", "purple-mse:0"):
        with pytest.raises(ValueError):
            study.parse_unit(bad)


def test_config_validation():
    with pytest.raises(ValueError, match="score_steps"):
        PushTStudyConfig.for_profile("ci", score_steps=100, max_steps=24)
    with pytest.raises(ValueError, match="samplers"):
        PushTStudyConfig.for_profile("ci", samplers=())
    with pytest.raises(ValueError):
        PushTStudyConfig.for_profile("ci", plan=("white-mse",))
    full = PushTStudyConfig.for_profile("full")
    # the minimum: >= 3 seeds of white-MSE and colored-CM, >= 1 of every other arm, mixed alphas listed
    seeds = {a: sum(1 for u in full.plan if study.parse_unit(u)[0] == a) for a in full.arms}
    assert seeds["white-mse"] >= 3 and seeds["colored-cm"] >= 3 and seeds["colored-mse"] >= 1
    assert all(seeds[f"colored-mixed{a}"] >= 1 for a in study.MIXED_ALPHAS)
    assert len(set(full.plan)) == len(full.plan)


def test_episode_metrics_truncates_to_protocol():
    rewards = np.full((3, 10), np.nan)
    rewards[0, :10] = np.linspace(0, 0.9, 10)  # never succeeds, best reward late
    rewards[1, :4] = [0.1, 0.5, 0.9, 1.0]  # succeeds at step 4
    rewards[2, :8] = [0.2] * 7 + [1.0]  # succeeds at step 8, after the protocol's 6 steps
    ev = dict(rewards=rewards, success_step=np.array([-1, 4, 8]))
    m = study.episode_metrics(ev, score_steps=6)
    np.testing.assert_allclose(m["max_reward"], [0.5, 1.0, 0.2])
    assert m["success"].tolist() == [False, True, False]
    assert m["score_long"] == pytest.approx((0.9 + 1.0 + 1.0) / 3)
    assert m["success_rate_long"] == pytest.approx(2 / 3)


def test_claim_lock(tmp_path):
    w = tmp_path / "unit"
    lock = jobs.try_claim(w)
    assert lock is not None and jobs.is_claimed(w)
    assert jobs.try_claim(w) is None  # held (another lock object on the same folder)
    lock.release()
    assert not jobs.is_claimed(w)
    # a claim dies with its process: a holder that is killed leaves the folder free
    code = ("import sys, time; from bkediff_minimal.experiments import jobs; "
            "lock = jobs.try_claim(sys.argv[1]); print('held', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(w)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        assert jobs.try_claim(w) is None and jobs.is_claimed(w)
    finally:
        p.kill()
        p.wait()
    lock = jobs.try_claim(w)
    assert lock is not None
    lock.release()


def test_run_claimed_skips_done_and_held_items(tmp_path):
    folders = {k: tmp_path / k for k in "abcd"}
    folders["a"].mkdir()
    (folders["a"] / "done").write_text("")
    held = jobs.try_claim(folders["b"])
    seen = []

    def run(item, folder, left):
        seen.append((item, left))
        return item != "d"  # d: out of time, stop

    n = jobs.run_claimed("abcd", folders.__getitem__, lambda f: (f / "done").exists(), run, max_wall_s=100.0)
    held.release()
    assert n == 1 and [i for i, _ in seen] == ["c", "d"] and all(0 < left <= 100 for _, left in seen)
    assert not any(jobs.is_claimed(f) for f in folders.values())  # every claim released


@pytest.fixture(scope="module")
def ci_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    cfg = PushTStudyConfig.for_profile("ci")
    n = study.run_plan(cfg, root, log=lambda s: None)
    return cfg, root, n


def test_run_plan_finishes_and_resumes(ci_study):
    cfg, root, n = ci_study
    assert n == len(cfg.plan)
    assert study.run_plan(cfg, root, log=lambda s: None) == 0  # everything done: nothing to redo
    assert [r["state"] for r in study.plan_status(cfg, root)] == ["done"] * len(cfg.plan)
    for u in cfg.plan:
        w = root / study.unit_name(*study.parse_unit(u))
        for f in ("policy.pt", "train.json", "diag.json", "diag.npz", "done", *(f"eval_{s}.npz" for s in cfg.samplers)):
            assert (w / f).exists(), f
        d = study.load_unit(w)
        ev = d["eval"][cfg.samplers[0]]
        assert len(ev["max_reward"]) == cfg.n_episodes
        assert 0.0 <= ev["score"] <= ev["score_long"] <= 1.0
        assert len(d["diag"]["rev_episode"]) == cfg.n_episodes
        assert np.all(np.asarray(d["diag"]["rev_episode"]) >= 0)
        t = d["train"]
        assert t["samples"] == t["config"]["steps"] * t["config"]["batch_size"]
        assert 0 < t["fraction_of_peak"] < 1.5 and t["flops_per_sample"] > 0


def test_lockstep_study_batches_the_residuals_of_its_episodes_to_the_same_values(ci_study, tmp_path):
    """A lockstep study (eval_batch_size > 1) computes the residual diagnostics of all its episodes in shared
    network calls; the values are those of one episode per call (the recorded study's way) up to rounding."""
    import dataclasses
    import shutil

    cfg, root, _ = ci_study
    unit = root / study.unit_name(*study.parse_unit(cfg.plan[0]))
    work = tmp_path / unit.name
    shutil.copytree(unit, work, ignore=shutil.ignore_patterns("diag.*"))
    batched = study._diag_stage(dataclasses.replace(cfg, eval_batch_size=2), work, cfg.samplers[0])
    one_by_one = np.load(unit / "diag.npz")
    again = np.load(work / "diag.npz")
    for k in ("rev", "rev_cm", "fwd"):
        np.testing.assert_allclose(again[k], one_by_one[k], rtol=1e-4, atol=1e-6)
    assert batched["rev_mean"] == pytest.approx(study.load_unit(unit)["diag"]["rev_mean"], rel=1e-4)


def test_collect_and_claims(ci_study):
    cfg, root, _ = ci_study
    s = study_report.collect(cfg, root)
    assert s["complete"] and len(s["units"]) == len(cfg.plan)
    table = study_report.arm_table(s)
    assert [r["arm"] for r in table] == ["white-mse", "colored-cm"]
    st = table[0]["score"]
    assert st["n"] == 1 and st["se_over"] == "episodes" and np.isfinite(st["se"])
    cl = study_report.claims(s)
    ids = [c["id"] for c in cl]
    assert {"P1", "P8", "P9", "P10", "P11", "P12"} <= set(ids)
    assert not {"P2", "P7", "P16"} & set(ids)  # no mixed arms in this plan: not answerable, so not claimed
    for c in cl:
        assert c["status"] in report.STATUSES
    assert "|" in study_report.format_arm_table(s)


def test_record_round_trip(ci_study, tmp_path, monkeypatch):
    cfg, root, _ = ci_study
    monkeypatch.setenv("BKEDIFF_RESULTS", str(tmp_path / "results"))
    msg = study_report.record(cfg, root, profile="ci")
    assert "2/2 units" in msg
    out = tmp_path / "results" / "pusht"
    for f in ("summary.json", "curves.json", "episodes.npz", "provenance.json", "weights/white-mse.pt",
              "weights/colored-cm.pt", "claims/P1.json"):
        assert (out / f).exists(), f
    rec = study_report.recorded_study()
    live = study_report.collect(cfg, root)
    for a, b in zip(study_report.arm_table(rec), study_report.arm_table(live)):
        assert a["arm"] == b["arm"] and a["score"]["mean"] == pytest.approx(b["score"]["mean"])
        assert a["rev_mean"]["mean"] == pytest.approx(b["rev_mean"]["mean"])
    assert [c["id"] for c in study_report.claims(rec)] == [c["id"] for c in study_report.claims(live)]
    # the shipped weights load with the Python API and reproduce their recorded episode rewards
    w = rec["weights"]["white-mse"]
    path = out / w["file"]
    pol = DiffusionPolicy.load(path)
    assert pol.predict_action(np.full((2, 5), 256.0)).shape == (8, 2)
    sp = study.parse_sampler(w["sampler"])
    res = evaluate(policy_factory(path, sp["sampler"], sp["num_inference_steps"], sp["ddim_eta"]),
                   PushTEvalConfig(n_episodes=cfg.n_episodes, max_steps=cfg.score_steps, n_workers=1))
    unit = next(u for u in rec["units"] if u["name"] == w["unit"])
    np.testing.assert_allclose(res["max_reward"], unit["eval"][w["sampler"]]["max_reward"], atol=1e-5)


def test_a_unit_trained_again_compares_identical_with_the_record(ci_study, tmp_path, monkeypatch):
    """Training a recorded unit again (same config, one thread) reproduces it bit for bit, which is what lets the
    protocol re-evaluate recorded units whose weights were not shipped; a changed reading is reported."""
    import dataclasses
    import json

    from bkediff_minimal.pusht.study_record import compare_recorded, format_comparison

    cfg, root, _ = ci_study
    monkeypatch.setenv("BKEDIFF_RESULTS", str(tmp_path / "results"))
    study_report.record(cfg, root, profile="ci")
    rows = compare_recorded(cfg, root)
    assert [r["unit"] for r in rows] == ["white-mse-s0", "colored-cm-s0"]
    assert all(r["identical"] and r["state"] == "done" for r in rows), format_comparison(rows)
    assert {"history", f"max_reward {cfg.samplers[0]}", "rev_episode"} <= set(rows[0]["diffs"])

    again = tmp_path / "again"  # one unit trained again in another work folder
    assert study.run_plan(dataclasses.replace(cfg, plan=("colored-cm:0",)), again, log=lambda s: None) == 1
    (row,) = compare_recorded(cfg, again)
    assert row["unit"] == "colored-cm-s0" and row["identical"], format_comparison([row])

    tj = again / "colored-cm-s0" / "train.json"
    t = json.loads(tj.read_text())
    t["history"]["val_mse"][-1] += 1e-3
    tj.write_text(json.dumps(t))
    (row,) = compare_recorded(cfg, again)
    assert not row["identical"] and row["diffs"]["history"] > 0
    assert "DIFFERS (largest: history" in format_comparison([row])


def test_record_refuses_empty(tmp_path):
    with pytest.raises(ValueError, match="no finished unit"):
        study_report.record(PushTStudyConfig.for_profile("ci"), tmp_path, profile="ci")


def test_action_jerk_closed_form():
    k = np.arange(10, dtype=float)
    lin = np.stack([3 * k, -k], -1)[None]  # constant velocity: zero second difference
    quad = np.stack([k ** 2, k ** 2], -1)[None]  # second difference (2, 2): squared norm 8
    padded = np.concatenate([quad, np.full((1, 5, 2), np.nan)], axis=1)
    np.testing.assert_allclose(study_report.action_jerk(lin, [10]), [0.0], atol=1e-12)
    np.testing.assert_allclose(study_report.action_jerk(padded, [10]), [8.0])
    assert np.isnan(study_report.action_jerk(quad, [2])[0])  # too short for a second difference


def test_unit_arrays_and_figures(ci_study):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bkediff_minimal.pusht import plots

    cfg, root, _ = ci_study
    s = study_report.collect(cfg, root)
    arr = study_report.unit_arrays(s)
    for u in s["units"]:
        for k in ("rev_call", "rev_cm_call", "drift_call", "rewards", "jerk_episode"):
            assert len(arr[f"{u['name']}/{k}"]) == cfg.n_episodes
    arms = [u["arm"] for u in s["units"]]
    figs = [plots.training_curves(s), plots.scores(s, random_score=0.1), plots.success_curves(s),
            plots.residual_along_rollouts(s, arms, episodes=arr, nrows=1, ncols=2),
            plots.reward_curves(s, arms, arr), plots.failure_predictor(s),
            plots.residual_vs_alpha([0.0, 1.0], {"rev_mean": {0.0: study_report.arm_metric(s, arms[0], "rev_mean"),
                                                              1.0: study_report.arm_metric(s, arms[1], "rev_mean")}},
                                    keys=("rev_mean",))]
    assert all(len(f.axes) >= 1 for f in figs)
    plt.close("all")


def test_failure_auroc_and_difference(ci_study):
    from bkediff_minimal.pusht.diagnostics import auroc

    cfg, root, _ = ci_study
    s = study_report.collect(cfg, root)
    fa = study_report.failure_auroc(s, "rev")
    assert set(fa["per_arm"]) == {"white-mse", "colored-cm"}
    assert len(fa["scores"]) == len(fa["failed"]) == cfg.n_episodes * len(cfg.plan)
    np.testing.assert_equal(fa["pooled"], auroc(fa["scores"], fa["failed"]))
    d, se = study_report.arm_difference(s, "white-mse", "colored-cm")
    m = {a: study_report.arm_metric(s, a, "score") for a in ("white-mse", "colored-cm")}
    assert d == pytest.approx(m["white-mse"]["mean"] - m["colored-cm"]["mean"])
    assert se == pytest.approx(np.hypot(m["white-mse"]["se"], m["colored-cm"]["se"]))


def test_missing_units_names_the_unfinished_ones():
    st = {"units": [{"arm": "white-mse", "seed": 0}, {"arm": "colored-cm", "seed": 1}],
          "planned": ["white-mse:0", "colored-cm:0", "colored-cm:1", "colored-cm-xi:2"]}
    assert study_report.missing_units(st) == ["colored-cm:0", "colored-cm-xi:2"]


def _alpha_study(residuals: dict) -> dict:
    """A minimal study holding only what the residual-over-alpha claims read (one seed per arm)."""
    units = []
    for a, r in residuals.items():
        ep = np.full(10, r) + np.linspace(-0.01, 0.01, 10)
        units.append(dict(arm=study_report.ALPHA_ARMS[a], seed=0, diag={"rev_mean": r, "rev_episode": ep.tolist()},
                          eval={"ddim10": {"success": [True, False] * 5}}))  # read by P12 only
    return {"units": units, "sampler": "ddim10", "score_steps": 300, "planned": []}


@pytest.mark.parametrize("res, status", [
    # steep fall across 0.5 (per unit alpha), flat elsewhere: the paper's bifurcation
    ({0.0: 0.41, 0.15: 0.40, 0.25: 0.39, 0.5: 0.38, 0.75: 0.20, 0.85: 0.19, 1.0: 0.18}, "reproduced"),
    # the same shape rising: a sharp change near 0.5, but not the paper's direction
    ({0.0: 0.18, 0.15: 0.19, 0.25: 0.20, 0.5: 0.21, 0.75: 0.40, 0.85: 0.41, 1.0: 0.42}, "partly"),
    # a steady linear fall: no interval stands out once the uneven spacing is accounted for
    ({0.0: 0.40, 0.15: 0.37, 0.25: 0.35, 0.5: 0.30, 1.0: 0.20}, "not reproduced"),
])
def test_p16_uses_slopes_per_unit_alpha(res, status):
    c = {x["id"]: x for x in study_report.claims(_alpha_study(res))}
    assert c["P16"]["status"] == status
    if status == "reproduced":
        assert c["P7"]["status"] == "reproduced"  # strictly decreasing too


def test_arm_order_reads_by_alpha():
    arms = ["colored-cm-xi", "colored-mixed0.5", "white-mse", "colored-cm", "colored-mixed0.15", "colored-mse"]
    assert study_report.arm_order(arms) == ["white-mse", "colored-mse", "colored-mixed0.15", "colored-mixed0.5",
                                            "colored-cm", "colored-cm-xi"]


def test_run_unit_cached_names_the_unit_not_the_cache_folder():
    from bkediff_minimal.pusht.study import PushTStudyConfig, run_unit_cached

    cfg = PushTStudyConfig.for_profile("ci")
    u = run_unit_cached(cfg, "white-mse", 0, show_progress=False)
    assert u["name"] == "white-mse-s0" and u["done"] is not None
    assert run_unit_cached(cfg, "white-mse", 0, show_progress=False)["dir"] == u["dir"]  # a cache hit


def test_units_option_trains_only_the_named_units(tmp_path, capsys):
    from bkediff_minimal.cli import main

    root = tmp_path / "study"
    assert main(["pusht-study", "--profile", "ci", "--root", str(root), "--units", "colored-cm:0"]) == 0
    out = capsys.readouterr().out
    assert "units of this call: colored-cm:0" in out
    assert (root / "colored-cm-s0" / "done").exists() and not (root / "white-mse-s0").exists()
    assert not (tmp_path / "results" / "pusht").exists()  # not recorded: the plan's other unit is not done
