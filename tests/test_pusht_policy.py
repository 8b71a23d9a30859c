"""Tests of the state-based PushT diffusion policy: windowing, normalizer, training, persistence, resume."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bkediff_minimal.diffusion import q_sample
from bkediff_minimal.experiments.artifacts import Checkpointer, save_state_dict
from bkediff_minimal.losses import loss_by_name
from bkediff_minimal.pusht.normalizer import MinMaxNormalizer
from bkediff_minimal.pusht.policy import DiffusionPolicy, PolicyWithInfo
from bkediff_minimal.pusht.spec import ACTION_HIGH, ACTION_LOW, PolicySpec
from bkediff_minimal.pusht.train import (
    PolicyTrainConfig,
    ema_decay,
    parse_arm,
    split_episodes,
    train_policy,
)
from bkediff_minimal.pusht.window_dataset import PushTWindowDataset
from bkediff_minimal.pusht.windows import gather_windows, window_indices
from bkediff_minimal.training import cosine_schedule

TINY = dict(down_dims=(8, 16), diffusion_step_embed_dim=8, sampler="ddim", num_inference_steps=3)


def synthetic_demos(n_episodes=6, seed=0):
    """Random-walk episodes inside the workspace (only the plumbing is tested, not the task)."""
    rng = np.random.default_rng(seed)
    lens = rng.integers(20, 40, n_episodes)
    N = int(lens.sum())
    states = np.empty((N, 5), dtype=np.float32)
    states[:, :4] = np.clip(256 + np.cumsum(rng.normal(0, 8, (N, 4)), 0), 20, 490)
    states[:, 4] = rng.uniform(0, 2 * np.pi, N)
    actions = np.clip(states[:, :2] + rng.normal(0, 5, (N, 2)), 0, 512).astype(np.float32)
    return dict(states=states, actions=actions, episode_ends=np.cumsum(lens))


def tiny_cfg(**kw):
    base = dict(TINY, batch_size=8, steps=6, warmup_steps=2, n_demos=4, n_val_episodes=2, n_val_windows=16,
                checkpoint_every=3)
    base.update(kw)
    return PolicyTrainConfig.for_profile("ci", **base)


# ------------------------------------------------------------------------------------------ windowing
def test_window_indices_hand_built():
    # two episodes of lengths 3 (rows 0..2) and 4 (rows 3..6); windows of 4, pad 1 before and 2 after
    rows = np.arange(7)[:, None] * 10.0
    idx = window_indices([3, 7], 4, pad_before=1, pad_after=2)
    got = gather_windows(rows, idx, 4)[..., 0]
    expected = np.array([
        [0, 0, 10, 20], [0, 10, 20, 20], [10, 20, 20, 20],  # episode 1: idx = -1, 0, 1
        [30, 30, 40, 50], [30, 40, 50, 60], [40, 50, 60, 60], [50, 60, 60, 60],  # episode 2: idx = -1..2
    ])
    np.testing.assert_array_equal(got, expected)


def test_windows_match_edge_padding_second_method():
    # second method: edge-pad each episode, then every window of the padded episode, in order
    rng = np.random.default_rng(1)
    lens = [5, 17, 9, 30]
    data = rng.normal(size=(sum(lens), 3))
    ends = np.cumsum(lens)
    T, pb, pa = 16, 1, 7
    ref = []
    for s, e in zip(np.r_[0, ends[:-1]], ends):
        ep = np.pad(data[s:e], ((pb, pa), (0, 0)), mode="edge")
        ref += [ep[i:i + T] for i in range(len(ep) - T + 1)]
    got = gather_windows(data, window_indices(ends, T, pb, pa), T)
    np.testing.assert_array_equal(got, np.stack(ref))


def test_dataset_pairs_align_action_with_latest_observation():
    d = synthetic_demos()
    ds = PushTWindowDataset(d["states"], d["actions"], d["episode_ends"], episodes=[0, 2])
    L0 = int(d["episode_ends"][0])
    assert ds.obs.shape[1:] == (2, 5) and ds.action.shape[1:] == (16, 2)
    assert len(ds) == sum(L - 16 + 1 + 1 + 7 for L in np.diff(np.r_[0, d["episode_ends"]])[[0, 2]])
    # first window of episode 0 (idx = -1): history (s0, s0), chunk (a0, a0, a1, ...)
    np.testing.assert_array_equal(ds.obs[0].numpy(), d["states"][[0, 0]])
    np.testing.assert_array_equal(ds.action[0, :3].numpy(), d["actions"][[0, 0, 1]])
    # window idx = k - 1 pairs history (s_{k-1}, s_k) with the executed action a_k at position obs_horizon - 1
    k = 5
    np.testing.assert_array_equal(ds.obs[k].numpy(), d["states"][[k - 1, k]])
    np.testing.assert_array_equal(ds.action[k, 1].numpy(), d["actions"][k])
    # the last window of episode 0 repeats its last action
    last = L0 - 16 + 7 + 1
    np.testing.assert_array_equal(ds.action[last, -1].numpy(), d["actions"][L0 - 1])
    with pytest.raises(ValueError, match="episodes"):
        PushTWindowDataset(d["states"], d["actions"], d["episode_ends"], episodes=[99])


# ------------------------------------------------------------------------------------------ normalizer
def test_normalizer_round_trip_and_limits():
    rng = np.random.default_rng(2)
    x = rng.uniform([0, 100, -3], [512, 300, 3], size=(200, 3)).astype(np.float32)
    x[:, 2] = 1.5  # a constant dimension must not divide by zero
    n = MinMaxNormalizer(3).fit(x)
    y = n.normalize(x)
    np.testing.assert_allclose(y[:, :2].min(0).values.numpy(), -1, atol=1e-6)
    np.testing.assert_allclose(y[:, :2].max(0).values.numpy(), 1, atol=1e-6)
    assert torch.isfinite(y).all() and torch.allclose(y[:, 2], torch.zeros(200))
    np.testing.assert_allclose(n.unnormalize(y).numpy(), x, rtol=1e-5, atol=1e-3)
    with pytest.raises(ValueError, match="last axis"):
        n.normalize(np.zeros((4, 2)))


# ------------------------------------------------------------------------------------------ training
@pytest.mark.parametrize("arm", ["white-mse", "colored-cm", "colored-cm-xi"])
def test_training_steps_decrease_loss_on_a_repeated_batch(arm):
    torch.manual_seed(0)
    d = synthetic_demos()
    a = parse_arm(arm)
    spec = PolicySpec(noise=a["noise"], prediction=a["prediction"], **TINY)
    policy = DiffusionPolicy(spec).fit_normalizers(d["states"], d["actions"])
    ds = PushTWindowDataset(d["states"], d["actions"], d["episode_ends"])
    obs, act = ds.normalized(policy.obs_normalizer, policy.action_normalizer)
    g = torch.Generator().manual_seed(0)
    x0, cond = act[:16], obs[:16]
    t = torch.randint(0, 100, (16,), generator=g)
    xt, eta = q_sample(x0, t, policy.noise, policy.schedule, generator=g)
    loss_fn = loss_by_name(a["loss"], policy.noise)
    opt = torch.optim.AdamW(policy.model.parameters(), lr=3e-3)
    losses = []
    for _ in range(8):
        loss = loss_fn(policy.eps(xt, t, cond), eta)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[1] < losses[0] and losses[-1] < 0.8 * losses[0], losses


def test_schedule_and_ema_decay_closed_forms():
    f = cosine_schedule(110, 10)
    assert f(0) == 0 and f(5) == 0.5 and f(10) == 1.0 and abs(f(60) - 0.5) < 1e-12 and abs(f(110)) < 1e-12
    assert ema_decay(0) == 0.0 and abs(ema_decay(1) - (1 - 2 ** -0.75)) < 1e-12 and ema_decay(10**9) == 0.9999


def test_parse_arm_and_config_validation():
    assert parse_arm("colored-mixed0.25") == dict(noise="colored", loss="mixed", alpha=0.25, prediction="eta")
    assert parse_arm("white-mse")["alpha"] == 0.0 and parse_arm("colored-cm")["alpha"] == 1.0
    for bad in ("red-mse", "colored-cm0.5", "colored-mixed1.5", "colored"):
        with pytest.raises(ValueError, match="arm"):
            parse_arm(bad)
    with pytest.raises(ValueError, match="batch_size"):
        tiny_cfg(batch_size=0)
    with pytest.raises(ValueError, match="n_val_episodes"):
        split_episodes(5, 5)


def test_train_resume_continues_the_step_counter_and_matches_one_run(tmp_path):
    d = synthetic_demos()
    cfg = tiny_cfg(arm="colored-mixed0.5")
    r1 = train_policy(cfg, tmp_path / "a", data=d, show_progress=False, max_steps_this_call=3)
    assert all(s <= 3 for s in r1.history["step"])
    step, state = Checkpointer(tmp_path / "a").load()
    assert step == 3 and state["config"]["arm"] == "colored-mixed0.5"
    r_t = train_policy(cfg, tmp_path / "a", data=d, show_progress=False, max_wall_s=0.0)  # one step, then stop
    assert r_t.step == 4 and Checkpointer(tmp_path / "a").load()[0] == 4
    r2 = train_policy(cfg, tmp_path / "a", data=d, show_progress=False)
    assert r2.step == cfg.steps
    assert r2.history["step"][-1] == cfg.steps
    ref = train_policy(cfg, tmp_path / "b", data=d, show_progress=False)
    assert ref.history["step"] == r2.history["step"]
    for (k, v), (_, w) in zip(r2.policy.state_dict().items(), ref.policy.state_dict().items()):
        assert torch.allclose(v.float(), w.float(), atol=1e-6), k
    np.testing.assert_allclose(r2.history["train_loss"], ref.history["train_loss"], rtol=1e-5)
    # a checkpoint of another config is refused with a clear message
    with pytest.raises(ValueError, match="another config"):
        train_policy(tiny_cfg(arm="white-mse"), tmp_path / "a", data=d, show_progress=False)


# ------------------------------------------------------------------------------------------ persistence
def _fitted_policy(**kw):
    torch.manual_seed(0)
    d = synthetic_demos()
    return DiffusionPolicy(PolicySpec(**{**TINY, **kw})).fit_normalizers(d["states"], d["actions"]), d


def test_save_load_round_trip_identical_predictions(tmp_path):
    policy, d = _fitted_policy(noise="colored")
    path = policy.save(tmp_path / "p.pt")
    raw = torch.load(path, weights_only=True)  # plain tensors only
    assert all(torch.is_tensor(v) for v in raw.values())
    loaded = DiffusionPolicy.load(path)
    assert loaded.spec == policy.spec
    obs = d["states"][10:12]
    a1 = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    a2 = loaded.predict_action(obs, generator=torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(a1, a2)
    # reset(seed) makes the evaluator's calls reproducible
    loaded.reset(seed=7)
    b1 = loaded(obs)
    loaded.reset(seed=7)
    np.testing.assert_array_equal(b1, loaded(obs))


def test_wrong_shape_checkpoint_raises_clear_error(tmp_path):
    small, _ = _fitted_policy()
    path = small.save(tmp_path / "small.pt")
    wide, _ = _fitted_policy(down_dims=(16, 32))
    with pytest.raises(ValueError, match="down_dims"):
        wide.load_weights(path)
    # a file whose tensors do not fit the network (same spec, corrupted weights)
    sd = torch.load(path, weights_only=True)
    key = next(k for k in sd if k.startswith("model.") and sd[k].ndim == 3)
    sd[key] = torch.zeros(sd[key].shape[0] + 1, *sd[key].shape[1:])
    save_state_dict(sd, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="shape"):
        DiffusionPolicy.load(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError, match="path"):
        DiffusionPolicy.load(tmp_path / "missing.pt")


def test_predict_action_shape_and_bounds():
    policy, d = _fitted_policy()
    a = policy.predict_action(d["states"][:2], generator=torch.Generator().manual_seed(0))
    assert a.shape == (8, 2)
    lo, hi = policy.action_normalizer.lo.numpy(), policy.action_normalizer.hi.numpy()
    assert np.all(a >= lo - 1e-3) and np.all(a <= hi + 1e-3)
    assert np.all(a >= ACTION_LOW) and np.all(a <= ACTION_HIGH)
    out = policy.sample(np.stack([d["states"][:2]] * 3), return_chain=True, generator=torch.Generator().manual_seed(0))
    assert out["chunk"].shape == (3, 16, 2) and out["action"].shape == (3, 8, 2)
    np.testing.assert_array_equal(out["action"], out["chunk"][:, 1:9])
    assert out["x0_hat"].shape == (3, 3, 16, 2) and out["drift"].shape == (2, 3)
    with pytest.raises(ValueError, match="obs_history"):
        policy.predict_action(np.zeros((3, 5)))
    acts, info = policy.predict_action_with_info(d["states"][:2])  # with the chain's inter-step drift
    assert acts.shape == (8, 2) and np.isfinite(info["drift_mean"]) and info["drift_mean"] >= 0
    wrapped = policy.with_info()  # the evaluator's (actions, info) callable
    assert isinstance(wrapped, PolicyWithInfo) and wrapped.spec is policy.spec
    wrapped.reset(seed=3)
    a1, i1 = wrapped(d["states"][:2])
    policy.reset(seed=3)
    a2, i2 = policy.predict_action_with_info(d["states"][:2])
    np.testing.assert_array_equal(a1, a2)
    assert i1 == i2 and isinstance(policy(d["states"][:2]), np.ndarray)


def test_cli_trains_and_writes_a_loadable_policy(tmp_path, capsys):
    from bkediff_minimal.cli import COMMANDS

    d = synthetic_demos()
    npz = tmp_path / "demos.npz"
    np.savez(npz, **d, meta=np.array(json.dumps({"synthetic": True})))
    add, run = COMMANDS["pusht-train"].functions()
    import argparse

    p = argparse.ArgumentParser()
    add(p)
    out = tmp_path / "policy.pt"
    args = p.parse_args(["--arm", "colored-cm", "--profile", "ci", "--out", str(out), "--dataset", str(npz),
                         "--steps", "2", "--no-progress"])
    assert run(args) == 0
    printed = capsys.readouterr().out
    assert "PolicyTrainConfig" in printed and "colored-cm" in printed
    pol = DiffusionPolicy.load(out)
    assert pol.spec.noise == "colored"
    hist = json.loads((tmp_path / "policy.pt.history.json").read_text())
    assert hist["history"]["step"][-1] == 2


def test_train_cached_runs_once_and_returns_a_loadable_policy():
    from bkediff_minimal.pusht.train import train_cached

    d = synthetic_demos()
    cfg = tiny_cfg(steps=2)
    r1 = train_cached(cfg, data=d, show_progress=False)
    r2 = train_cached(cfg, data=d, show_progress=False)
    assert r1["_meta"]["key"] == r2["_meta"]["key"] and r1["policy_path"] == r2["policy_path"]
    np.testing.assert_array_equal(r1["step"], [2])
    assert DiffusionPolicy.load(r2["policy_path"]).spec.down_dims == (8, 16)
    d2 = dict(d, actions=d["actions"] + 1)  # other data, other key
    assert train_cached(cfg, data=d2, show_progress=False)["_meta"]["key"] != r1["_meta"]["key"]


# --------------------------------------------------------------------- xi parameterization (eta_hat = L xi_hat)
def test_xi_parameterization_cm_loss_is_mse_on_xi_and_survives_save_load(tmp_path):
    from bkediff_minimal.losses import cameron_martin_loss, mse_loss

    policy, d = _fitted_policy(noise="colored", prediction="xi")
    assert parse_arm("colored-cm-xi")["prediction"] == "xi" and parse_arm("colored-cm")["prediction"] == "eta"
    assert tiny_cfg(arm="colored-cm-xi").policy_spec().prediction == "xi"
    # the policy's predicted noise is L times the network's output
    g = torch.Generator().manual_seed(0)
    x = torch.randn(4, 16, 2, generator=g)
    t = torch.randint(0, 100, (4,), generator=g)
    obs = torch.randn(4, 2, 5, generator=g)
    out = policy.model(x, t, *policy.condition(obs))
    eta_hat = policy.eps(x, t, obs)
    torch.testing.assert_close(eta_hat, policy.noise.L @ out)
    # whitening identity: CM(L xi_hat, L xi) == MSE(xi_hat, xi) (independent: no triangular solve on the right)
    xi = torch.randn(4, 16, 2, generator=g)
    torch.testing.assert_close(cameron_martin_loss(eta_hat, policy.noise.color(xi), policy.noise),
                               mse_loss(out, xi), rtol=1e-4, atol=1e-5)
    # save / load keeps the parameterization, and the loaded policy samples the same chunks
    loaded = DiffusionPolicy.load(policy.save(tmp_path / "xi.pt"))
    assert loaded.spec.prediction == "xi"
    o = d["states"][10:12]
    np.testing.assert_array_equal(policy.predict_action(o, generator=torch.Generator().manual_seed(3)),
                                  loaded.predict_action(o, generator=torch.Generator().manual_seed(3)))
    eta_pol, _ = _fitted_policy(noise="colored")  # same weights (same seed), literal parameterization
    with pytest.raises(ValueError, match="prediction"):
        eta_pol.load_weights(tmp_path / "xi.pt")
    with pytest.raises(ValueError, match="prediction"):
        PolicySpec(prediction="x0")
    with pytest.raises(ValueError, match="arm"):
        parse_arm("colored-cm-x")


def test_per_mode_error_sums_to_the_validation_mse():
    from bkediff_minimal.pusht.train import per_mode_error

    d = synthetic_demos()
    cfg = tiny_cfg(arm="colored-cm-xi", steps=1)
    policy, _ = _fitted_policy(noise="colored", prediction="xi")
    policy.fit_normalizers(d["states"], d["actions"])
    r = per_mode_error(policy, cfg, data=d)
    assert len(r["lam"]) == 16 and r["lam"][0] == max(r["lam"])
    # Parseval: the per-mode errors add up to the plain MSE computed directly (second method)
    from bkediff_minimal.pusht.train import split_episodes, validation_draw
    _, ve = split_episodes(len(d["episode_ends"]), cfg.n_val_episodes, cfg.n_demos, cfg.split_seed)
    vds = PushTWindowDataset(d["states"], d["actions"], d["episode_ends"], ve)
    obs, x0, t, eta = validation_draw(cfg, policy, vds)
    xt, _ = q_sample(x0, t, policy.noise, policy.schedule, eta=eta)
    with torch.no_grad():
        direct = float(((policy.eps(xt, t, obs) - eta) ** 2).mean())
    assert r["mse"] == pytest.approx(direct, rel=1e-4)


def test_train_config_takes_the_spec_fields_from_policy_spec():
    import dataclasses
    import json

    from bkediff_minimal.pusht.train import SPEC_FIELDS

    spec_fields = {f.name: f for f in dataclasses.fields(PolicySpec)}
    cfg_fields = {f.name: f for f in dataclasses.fields(PolicyTrainConfig)}
    assert set(SPEC_FIELDS) == set(spec_fields) - {"noise", "prediction", "meta"}
    for name in SPEC_FIELDS:
        assert cfg_fields[name].default == spec_fields[name].default, name
    cfg = PolicyTrainConfig.for_profile("ci", arm="colored-cm-xi", nu=2.5, ddim_eta=1.0, clip_sample=2.0)
    spec = cfg.policy_spec()
    assert (spec.nu, spec.ddim_eta, spec.clip_sample, spec.noise, spec.prediction) == (2.5, 1.0, 2.0, "colored", "xi")
    keys = set(json.loads(PolicyTrainConfig.for_profile("ci").to_json()))
    assert not keys & {"nu", "ddim_eta", "clip_sample"} and {"pred_horizon", "sampler", "down_dims"} <= keys
    assert {"nu", "ddim_eta", "clip_sample"} <= set(json.loads(cfg.to_json()))
