"""Tests of `pusht.error_analysis`: the error per diffusion step and the switched sampler.

Independent truths: Parseval in the orthonormal eigenbasis of K (mode errors average to the plain error); the
exact linear relation x0_hat - x0 = -sqrt((1 - abar_t)/abar_t) (eta_hat - eta) when nothing is clipped; the two
wrapped denoisers themselves (the switched policy must return exactly one of them, step by step); a real
closed-loop episode; the paired standard error by hand.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bkediff_minimal.pusht import error_analysis as ea
from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
from bkediff_minimal.pusht.policy import DiffusionPolicy
from bkediff_minimal.pusht.train import PolicyTrainConfig


def _policy(arm="colored-mse", seed=0, **spec_kw):
    torch.manual_seed(seed)
    spec = PolicyTrainConfig.for_profile("ci", arm=arm).policy_spec()
    spec = dataclasses.replace(spec, **spec_kw) if spec_kw else spec
    rng = np.random.default_rng(0)  # normalizer ranges covering the workspace
    states = np.c_[rng.uniform(0, 512, (64, 4)), rng.uniform(0, 2 * np.pi, 64)]
    return DiffusionPolicy(spec).fit_normalizers(states, rng.uniform(0, 512, (64, 2)))


def test_eigenbasis_is_orthonormal_and_sorted():
    lam, U = ea.eigenbasis(16, 0.3)
    assert np.all(np.diff(lam) <= 0) and lam[-1] > 0
    np.testing.assert_allclose(U.T @ U, np.eye(16), atol=1e-10)


@pytest.mark.parametrize("arm", ["white-mse", "colored-cm"])
def test_error_by_step_parseval_and_exact_scaling(arm):
    cfg = PolicyTrainConfig.for_profile("ci", arm=arm)
    p = _policy(arm, clip_sample=0.0)  # no clipping: x0 error is an exact multiple of the noise error
    r = ea.error_by_step(p, cfg, steps=[90, 50, 10, 0])
    assert list(r["steps"]) == [90, 50, 10, 0]
    np.testing.assert_allclose(r["x0_mode_mse"].mean(1), r["x0_mse"], rtol=1e-5)  # Parseval
    ab = p.schedule.alphas_cumprod.numpy()[r["steps"]]
    np.testing.assert_allclose(r["x0_mse"], (1 - ab) / ab * r["noise_mse"], rtol=1e-4)
    np.testing.assert_allclose(r["x0_top3"], r["x0_mode_mse"][:, :3].mean(1))
    # the default steps are the 10-step DDIM sampler's; the draw is reproducible
    d = ea.error_by_step(p, cfg, n_windows=16)
    assert list(d["steps"]) == list(range(90, -1, -10))
    np.testing.assert_array_equal(d["noise_mse"], ea.error_by_step(p, cfg, n_windows=16)["noise_mse"])


def test_error_by_step_rejects_bad_arguments():
    cfg = PolicyTrainConfig.for_profile("ci")
    p = _policy()
    with pytest.raises(ValueError, match=r"steps must lie in \[0, 99\]"):
        ea.error_by_step(p, cfg, steps=[100])
    with pytest.raises(ValueError, match="n_windows"):
        ea.error_by_step(p, cfg, n_windows=0)


def test_switched_policy_uses_each_denoiser_on_its_steps():
    a, b = _policy(seed=1), _policy(seed=2)
    sw = ea.SwitchedPolicy(a, b, switch_t=40)
    x = torch.randn(6, 16, 2)
    obs = torch.randn(6, 2, 5)
    t = torch.tensor([0, 39, 40, 41, 90, 10])
    with torch.no_grad():
        out = sw.eps(x, t, obs)
        ea_, eb = a.eps(x, t, obs), b.eps(x, t, obs)
    hi = (t >= 40)[:, None, None]
    torch.testing.assert_close(out, torch.where(hi, ea_, eb), rtol=1e-5, atol=1e-6)
    assert not torch.allclose(ea_, eb)  # the two denoisers differ, so the test can tell them apart
    # switch 0: early everywhere, i.e. the same samples as the early policy itself
    s0 = ea.SwitchedPolicy(a, b, switch_t=0)
    h = np.full((2, 5), 256.0)
    np.testing.assert_allclose(s0.predict_action(h, generator=torch.Generator().manual_seed(3)),
                               a.predict_action(h, generator=torch.Generator().manual_seed(3)), atol=1e-6)


def test_switched_policy_refuses_incompatible_pairs():
    a = _policy("colored-mse")
    with pytest.raises(ValueError, match="noise"):
        ea.SwitchedPolicy(a, _policy("white-mse"), 10)
    c = _policy("colored-cm")
    c.action_normalizer.hi.add_(1.0)
    with pytest.raises(ValueError, match="action_normalizer"):
        ea.SwitchedPolicy(a, c, 10)
    with pytest.raises(ValueError, match=r"switch_t must lie in \[0, 100\]"):
        ea.SwitchedPolicy(a, _policy("colored-cm"), 101)


def test_switched_factory_runs_closed_loop(tmp_path):
    pa, pb = _policy(seed=1).save(tmp_path / "a.pt"), _policy(seed=2).save(tmp_path / "b.pt")
    f = ea.switched_factory(pa, pb, 50, "ddim", 3, 1.0)
    r = evaluate(f, PushTEvalConfig(n_episodes=1, max_steps=16, n_workers=1))
    assert r["max_reward"].shape == (1,) and 0.0 <= r["mean_score"] <= 1.0
    sw = f()
    assert sw.spec.num_inference_steps == 3 and sw.spec.ddim_eta == 1.0 and sw.switch_t == 50


def test_switch_study_scores_its_pure_arms_with_the_same_evaluator(tmp_path, monkeypatch):
    monkeypatch.setenv("BKEDIFF_ARTIFACTS", str(tmp_path / "artifacts"))
    wdir = tmp_path / "weights"
    wdir.mkdir()
    _policy(seed=1).save(wdir / "colored-cm.pt")
    _policy(seed=2).save(wdir / "colored-mse.pt")
    cfg = ea.SwitchStudyConfig(switch_steps=(50, 100), n_episodes=3, max_steps=16, n_workers=1, batch_size=3,
                               sampler="ddim3-eta1")
    res = ea.switch_study(cfg, wdir)
    # each pure arm is the lockstep evaluation of that policy alone, with the study's protocol
    from bkediff_minimal.pusht.policy import policy_factory

    ecfg = PushTEvalConfig(n_episodes=3, max_steps=16, n_workers=1, batch_size=3)
    for arm in ("colored-cm", "colored-mse"):
        alone = evaluate(policy_factory(wdir / f"{arm}.pt", "ddim", 3, 1.0), ecfg)
        np.testing.assert_array_equal(res["pure"][arm], alone["max_reward"])
    rows = ea.switch_table(res, num_inference_steps=3)
    assert [(r["order"], r["switch_t"]) for r in rows] == [("a->b", 50), ("b->a", 50), ("a->b", 100), ("b->a", 100)]
    for r in rows:
        d, se = r["vs"][r["late"]]
        assert d == pytest.approx(np.mean(r["max_reward"] - res["pure"][r["late"]]))
        assert r["late_score"] == pytest.approx(np.mean(res["pure"][r["late"]]))
    # switch step 100 is above every sampler step: the late arm alone, so the same episodes as its pure run
    for r in rows[2:]:
        assert r["n_early"] == 0
        np.testing.assert_array_equal(r["max_reward"], res["pure"][r["late"]])
        assert r["vs"][r["late"]] == (0.0, 0.0)


def test_paired_difference_by_hand():
    a, b = np.array([0.9, 0.5, 1.0, 0.2]), np.array([0.8, 0.6, 0.7, 0.2])
    d = a - b
    m, se = ea.paired_difference(a, b)
    assert m == pytest.approx(d.mean()) and se == pytest.approx(np.std(d, ddof=1) / 2)
    with pytest.raises(ValueError, match="equal-length"):
        ea.paired_difference(a, b[:3])


def test_live_and_recorded_switch_runs_agree_bitwise_on_the_recording_machine_and_in_means_elsewhere():
    from bkediff_minimal.experiments.machine import machine_description

    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1, 50)

    def study(shift, chaos=0):
        r = base.copy()
        r[:chaos] = rng.uniform(0, 1, chaos)  # chaotic episodes: redrawn
        return {"runs": [{"order": "a->b", "switch_t": 40, "max_reward": r + shift}],
                "pure": {"x": base + shift, "y": base}}

    here, other = machine_description(), dict(machine_description(), cpu="another CPU")
    rec = dict(study(0.0), machine=here)
    assert ea.agreement_with_recorded(study(0.0), rec)["agree"]
    # on the recording machine one changed episode is a failure, however small
    assert not ea.agreement_with_recorded(study(0.0, chaos=1), rec)["agree"]
    # elsewhere: a few chaotic episodes pass, a shift of every mean does not
    rec = dict(rec, machine=other)
    a = ea.agreement_with_recorded(study(0.0, chaos=5), rec)
    assert a["agree"] and not a["same_machine"] and a["n_matched"] == 3, a
    assert a["z_limit"] == pytest.approx(2.394, abs=1e-3)  # Phi^-1(1 - 0.05 / 6)
    assert not ea.agreement_with_recorded(study(0.05), rec)["agree"]
    with pytest.raises(ValueError, match="level"):
        ea.agreement_with_recorded(study(0.0), rec, level=1.5)


def test_switch_config_validates():
    with pytest.raises(ValueError, match="switch_steps"):
        ea.SwitchStudyConfig(switch_steps=())
    with pytest.raises(ValueError, match=r"batch_size must lie in \[1, 10000\]"):
        ea.SwitchStudyConfig(batch_size=0)
    assert ea.SwitchStudyConfig.for_profile("full").switch_steps[0] == 80


def test_denoiser_gap_zero_for_identical_denoisers():
    cfg = PolicyTrainConfig.for_profile("ci", arm="colored-mse")
    a, b = _policy(seed=1), _policy(seed=2)
    same = ea.denoiser_gap(a, a, cfg, n_windows=8)
    assert list(same["steps"]) == list(range(90, -1, -10))
    for k in ("chain_top3", "chain_rest", "forward_top3", "forward_rest"):
        np.testing.assert_allclose(same[k], 0.0, atol=1e-12)
    diff = ea.denoiser_gap(a, b, cfg, n_windows=8)
    assert np.all(diff["chain_top3"] > 0) and np.all(diff["forward_top3"] > 0)


def _row(early, late, n_early, score, good_alone=0.9, bad_alone=0.3, se=0.01):
    return dict(early=early, late=late, n_early=n_early,
                vs={"g": (score - good_alone, se), "b": (score - bad_alone, se)})


def test_damage_shares_on_synthetic_rows():
    rows = [_row("g", "b", 9, 0.45), _row("g", "b", 8, 0.3), _row("b", "g", 8, 0.84), _row("b", "g", 2, 0.9)]
    sh = {(x["where"], x["k"]): x for x in ea.damage_shares(rows, bad="b", good="g")}
    assert sh[("last", 1)]["share"] == pytest.approx(0.75)  # (0.9 - 0.45) / (0.9 - 0.3)
    assert sh[("last", 2)]["share"] == pytest.approx(1.0)
    assert sh[("first", 8)]["share"] == pytest.approx(0.1)
    assert sh[("first", 2)]["share"] == pytest.approx(0.0)
    assert sh[("last", 1)]["share_se"] == pytest.approx(0.01 / 0.6)


def test_switch_config_round_trip_and_recorded_run_loads():
    import json

    cfg = ea.SwitchStudyConfig.for_profile("full")
    assert ea.config_from_dict(json.loads(cfg.to_json())) == cfg
    rec = ea.recorded_switch_study()  # the committed record, if any, loads with its config
    if rec is not None:
        assert rec["config"].switch_steps and all(len(r["max_reward"]) == rec["config"].n_episodes for r in rec["runs"])
        assert sorted(rec["pure"]) == sorted((rec["config"].arm_a, rec["config"].arm_b))
        assert all(len(v) == rec["config"].n_episodes for v in rec["pure"].values())
