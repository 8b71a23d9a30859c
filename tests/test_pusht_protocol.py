"""The evaluation protocol: bootstrap intervals (coverage against a known mean), paired differences, ci run."""
import numpy as np
import pytest

from bkediff_minimal.pusht.protocol import (
    ProtocolConfig,
    bootstrap_ci,
    evaluate_protocol,
    format_table,
    paired_difference,
    pairwise,
    pooled_ci,
    pooled_difference,
    protocol_table,
    scored_policies,
)


def test_bootstrap_interval_covers_the_true_mean_about_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    hits = 0
    for i in range(300):
        x = rng.beta(2, 5, size=200)  # true mean 2/7, a skewed score-like law on [0, 1]
        ci = bootstrap_ci(x, n_boot=2000, seed=i)
        hits += ci["lo"] <= 2 / 7 <= ci["hi"]
        assert ci["lo"] <= ci["mean"] <= ci["hi"]
    assert 0.91 <= hits / 300 <= 0.98  # binomial 95% band around 0.95 for 300 trials


def test_paired_difference_separates_only_what_the_episodes_support():
    rng = np.random.default_rng(1)
    base = rng.uniform(0, 1, 200)
    clear = paired_difference(base + 0.05 + rng.normal(0, 0.02, 200), base)
    assert clear["clear"] and clear["lo"] > 0
    unclear = paired_difference(base + rng.normal(0, 0.3, 200), base)
    assert not unclear["clear"] and unclear["lo"] < 0 < unclear["hi"]
    with pytest.raises(ValueError, match="paired"):
        paired_difference(base, base[:10])
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci([0.1, float("nan")])


def test_pooled_interval_carries_the_seed_spread_that_an_episode_bootstrap_misses():
    """Crossed seeds x episodes (a seed effect, an episode effect shared by every seed, noise): the two-level
    interval covers the true mean near its level; resampling the episodes of the seed-averaged scores alone does
    not, because it ignores how much another draw of training seeds would move the arm."""
    rng = np.random.default_rng(2)
    pooled = episodes_only = 0
    trials = 300
    for i in range(trials):
        x = 0.5 + rng.normal(0, 0.05, (6, 1)) + rng.normal(0, 0.15, (1, 100)) + rng.normal(0, 0.1, (6, 100))
        c = pooled_ci(x, n_boot=2000, seed=i)
        pooled += c["lo"] <= 0.5 <= c["hi"]
        e = bootstrap_ci(x.mean(axis=0), n_boot=2000, seed=i)
        episodes_only += e["lo"] <= 0.5 <= e["hi"]
    assert 0.88 <= pooled / trials <= 0.99
    assert episodes_only / trials < 0.88


def test_pooled_interval_with_one_seed_is_the_episode_bootstrap_and_differences_pair_the_episodes():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, 200)
    one, plain = pooled_ci(x[None, :]), bootstrap_ci(x)
    assert one["n_seeds"] == 1 and one["seed_means"] == [pytest.approx(plain["mean"])]
    assert (one["lo"], one["hi"]) == pytest.approx((plain["lo"], plain["hi"]))
    base = rng.uniform(0, 1, (1, 200))  # episode difficulty, shared by both arms' seeds
    a = base + 0.05 + rng.normal(0, 0.01, (3, 200))
    b = base + rng.normal(0, 0.01, (2, 200))
    d = pooled_difference(a, b)
    assert d["clear"] and d["lo"] > 0 and (d["n_seeds_a"], d["n_seeds_b"]) == (3, 2)
    assert d["mean"] == pytest.approx(a.mean() - b.mean())
    with pytest.raises(ValueError, match="same episodes"):
        pooled_difference(a, b[:, :50])
    with pytest.raises(ValueError, match="seeds, episodes"):
        pooled_ci(np.zeros((2, 3, 4)))


def test_protocol_ci_run_both_conventions(monkeypatch):
    from bkediff_minimal.paths import repo_root

    monkeypatch.setenv("BKEDIFF_RESULTS", str(repo_root() / "results"))  # the shipped weights
    cfg = ProtocolConfig.for_profile("ci")
    res = evaluate_protocol(cfg)
    rows = protocol_table(res, cfg)
    assert [r["arm"] for r in rows] == list(cfg.arms)
    for conv in cfg.conventions:
        assert res[f"white-mse/{conv}/max_reward"].shape == (cfg.n_episodes,)
    assert not np.array_equal(res["white-mse/dp/max_reward"], res["white-mse/gym/max_reward"])
    assert "gym-pusht reset(seed)" in format_table(rows, cfg.conventions)
    assert len(pairwise(res, cfg, "dp")) == 1
    with pytest.raises(ValueError, match="arms"):
        ProtocolConfig(arms=("nope",))


def test_units_trained_again_are_scored_and_each_policy_is_cached_alone(tmp_path, monkeypatch):
    """A recorded unit without shipped weights is scored from weights trained again once they compare identical
    with the record; a unit not trained again is named with the command that trains it; adding a unit evaluates
    only that unit (the other policies' episodes come from the cache)."""
    import dataclasses

    from bkediff_minimal.pusht import protocol, protocol_rollouts, study, study_report
    from bkediff_minimal.pusht.study_plan import PushTStudyConfig

    monkeypatch.setenv("BKEDIFF_RESULTS", str(tmp_path / "results"))
    scfg = dataclasses.replace(PushTStudyConfig.for_profile("ci"), plan=("white-mse:0", "colored-cm:0", "white-mse:1"),
                               samplers=("ddim3-eta1",), residual_steps=(10,))
    root = tmp_path / "study"
    assert study.run_plan(scfg, root, log=lambda s: None) == 3
    study_report.record(scfg, root, profile="ci")
    shipped = {w["unit"] for w in study_report.load_recorded()["weights"].values()}
    extra = next(u for u in ("white-mse-s0", "white-mse-s1") if u not in shipped)  # the white-MSE seed not shipped

    base = dataclasses.replace(ProtocolConfig.for_profile("ci"), n_episodes=2, max_steps=16, sampler="ddim3-eta1")
    with pytest.raises(FileNotFoundError, match=f"{extra}.*pusht-study --profile full --units white-mse:"):
        protocol.unit_weights(dataclasses.replace(base, units=("all",)), tmp_path / "empty")
    assert protocol.unit_weights(dataclasses.replace(base, units=("all",)), root) == {extra: root / extra / "policy.pt"}

    calls = []
    real = protocol_rollouts.evaluate
    monkeypatch.setattr(protocol_rollouts, "evaluate", lambda *a, **k: calls.append(k["desc"]) or real(*a, **k))
    arms_only = evaluate_protocol(base)
    assert len(calls) == len(base.arms) * len(base.conventions)
    calls.clear()
    with_unit = evaluate_protocol(dataclasses.replace(base, units=("all",)), work_root=root)
    assert sorted(calls) == sorted(f"{extra} ({c} seeds)" for c in base.conventions)  # only the new unit ran
    for k, v in arms_only.items():
        if k != "wall_s":
            np.testing.assert_array_equal(with_unit[k], v)
    rows = protocol_table(with_unit, dataclasses.replace(base, units=("all",)))
    assert [r["arm"] for r in rows] == ["white-mse", extra, "colored-cm"]  # a unit beside its arm
    assert f"| {extra} |" in format_table(rows, base.conventions)

    # per arm, pooled over its seeds: white-MSE has its shipped seed and the unit trained again
    all_cfg = dataclasses.replace(base, units=("all",))
    units = protocol.policy_units(protocol.scored_policies(with_unit, all_cfg))
    assert {units["white-mse"]["seed"], units[extra]["seed"]} == {0, 1}
    table = {r["arm"]: r for r in protocol.arm_table(with_unit, all_cfg, units)}
    assert table["white-mse"]["seeds"] == [0, 1] and table["colored-cm"]["seeds"] == [0]
    for conv in base.conventions:
        both = np.concatenate([with_unit[f"white-mse/{conv}/max_reward"], with_unit[f"{extra}/{conv}/max_reward"]])
        assert table["white-mse"][f"score_{conv}"]["mean"] == pytest.approx(both.mean())
        assert table["white-mse"][f"score_{conv}"]["n_seeds"] == 2
    (pair,) = protocol.arm_pairs(with_unit, all_cfg, units, "dp")
    assert (pair["a"], pair["b"], pair["n_seeds_a"], pair["n_seeds_b"]) == ("white-mse", "colored-cm", 2, 1)
    assert "| white-mse | 0,1 |" in protocol.format_arm_table(list(table.values()), base.conventions)
    with pytest.raises(ValueError, match="neither a shipped arm nor a unit"):
        protocol.policy_units(["bogus-s9"])

    out = protocol.record(all_cfg, profile="ci", work_root=root)  # every policy from the cache
    import json

    rec = json.loads((out / "runs.json").read_text())
    assert rec["policies"] == units and [r["arm"] for r in rec["arm_table"]] == ["white-mse", "colored-cm"]
    assert {(p["convention"], p["what"]) for p in rec["arm_pairs"]} == {
        (c, k) for c in base.conventions for k in ("max_reward", "success")}
    back = protocol.recorded_protocol()  # what chapter 10 and the claims read: config and units come back too
    assert back["cfg"] == all_cfg and back["policies"] == units
    np.testing.assert_array_equal(back["episodes"]["white-mse/dp/max_reward"], with_unit["white-mse/dp/max_reward"])


def test_policies_are_grouped_by_arm_and_mixed_arms_ordered_by_alpha():
    cfg = ProtocolConfig.for_profile("ci")  # arms: white-mse, colored-cm
    names = ["colored-mixed0.5-s0", "colored-cm-s1", "white-mse-s2", "colored-mixed0.15-s0", "white-mse-s1"]
    res = {f"{n}/{c}/max_reward": np.zeros(2) for n in [*cfg.arms, *names] for c in cfg.conventions}
    assert scored_policies(res, cfg) == ["white-mse", "white-mse-s1", "white-mse-s2", "colored-cm", "colored-cm-s1",
                                         "colored-mixed0.15-s0", "colored-mixed0.5-s0"]


def test_the_cached_episodes_do_not_depend_on_the_statistics_code():
    """Editing how episodes are summarised (tables, bootstrap) must keep the cached episodes: the rollouts'
    import closure, which keys their cache, holds neither `pusht.protocol` nor `pusht.bootstrap`."""
    from bkediff_minimal.experiments.provenance import current_tree

    closure = current_tree().closure(["bkediff_minimal.pusht.protocol_rollouts"])
    assert "bkediff_minimal.pusht.evaluate" in closure
    assert not {"bkediff_minimal.pusht.protocol", "bkediff_minimal.pusht.bootstrap"} & set(closure)


def test_record_command_names_units_only_where_they_are_not_the_profiles():
    import dataclasses

    from bkediff_minimal.pusht.protocol import record_command

    full = ProtocolConfig.for_profile("full")
    assert full.units == ("all",)
    assert record_command(full, "full") == "python -m bkediff_minimal pusht-protocol --profile full --record"
    assert record_command(dataclasses.replace(full, units=("white-mse:1",)), "full").endswith(
        "--profile full --units white-mse:1 --record")
    assert "--units none" in record_command(dataclasses.replace(full, units=()), "full")


def test_the_alpha_family_is_the_colored_eta_arms_by_alpha():
    from bkediff_minimal.pusht.protocol import alpha_family

    rows = [{"arm": a} for a in ("white-mse", "colored-cm", "colored-mixed0.5", "colored-cm-xi", "colored-mse",
                                 "colored-mixed0.15")]
    assert [(a, r["arm"]) for a, r in alpha_family(rows)] == [
        (0.0, "colored-mse"), (0.15, "colored-mixed0.15"), (0.5, "colored-mixed0.5"), (1.0, "colored-cm")]
