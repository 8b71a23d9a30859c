"""PushT evaluator: protocol (history padding, action horizon, step limit), aggregation, parallel = serial."""
import numpy as np
import pytest

from bkediff_minimal.pusht.evaluate import (EVAL_SEED_START, PushTEvalConfig, RandomPolicy, evaluate, run_episode,
                                            run_episodes, summarize)
from bkediff_minimal.pusht.dataset import DEMO_SEED_START


class _Recorder:
    """Holds still at the agent's position, logs the histories it was given, reports a diagnostic."""

    def __init__(self, k=5):
        self.k, self.histories = k, []

    def __call__(self, hist):
        self.histories.append(np.array(hist))
        return np.repeat(hist[-1:, :2], self.k, axis=0), {"calls": len(self.histories)}


def test_history_padding_action_horizon_and_step_limit():
    pol = _Recorder(k=5)
    res = run_episode(pol, seed=EVAL_SEED_START, max_steps=23, obs_horizon=2, action_horizon=3)
    assert res["length"] == 23 and not res["success"]
    assert len(pol.histories) == 8  # ceil(23 / 3) calls: only 3 of the 5 actions of each chunk are executed
    first = pol.histories[0]
    assert first.shape == (2, 5) and np.array_equal(first[0], first[1])  # padded by repeating the first obs
    assert [d["calls"] for d in res["diagnostics"]] == list(range(1, 9))


def test_episode_ends_at_success():
    from bkediff_minimal.pusht.geometry import GOAL_POSE

    pol = _Recorder(k=8)
    res = run_episode(pol, state=[60.0, 60.0, *GOAL_POSE], max_steps=50, action_horizon=8)
    assert res["success"] and res["success_step"] == 1 and res["length"] == 1 and res["max_reward"] == 1.0


def test_summary_success_curve_score_and_rate():
    results = [dict(seed=i, rewards=np.array(r), max_reward=max(r), success=s > 0, success_step=s, length=len(r),
                    diagnostics=[]) for i, (r, s) in enumerate([([0.2, 1.0], 2), ([0.5, 0.9, 0.7, 0.6], -1),
                                                                ([1.0], 1), ([0.1] * 4, -1)])]
    out = summarize(results, max_steps=4, wall_s=2.0)
    np.testing.assert_allclose(out["success_curve"], [0.25, 0.5, 0.5, 0.5])
    assert out["mean_score"] == pytest.approx((1.0 + 0.9 + 1.0 + 0.1) / 4)
    assert out["success_rate"] == 0.5 <= out["mean_score"]
    assert np.isnan(out["rewards"][0, 2]) and out["episodes_per_minute"] == pytest.approx(120.0)


def test_parallel_equals_serial_and_seeds_are_disjoint():
    cfg = PushTEvalConfig(n_episodes=3, max_steps=16, n_workers=1)
    serial = evaluate(RandomPolicy, cfg)
    parallel = evaluate(RandomPolicy, PushTEvalConfig(n_episodes=3, max_steps=16, n_workers=2))
    np.testing.assert_array_equal(serial["rewards"], parallel["rewards"])
    assert list(serial["seeds"]) == [EVAL_SEED_START + i for i in range(3)]
    assert serial["success_curve"].shape == (16,)
    assert DEMO_SEED_START + 10_000 <= EVAL_SEED_START  # demonstrations never use the evaluation start states


def test_profiles_and_bad_config():
    assert PushTEvalConfig.for_profile("book").n_episodes == 50
    assert PushTEvalConfig.for_profile("ci").n_episodes <= 2
    with pytest.raises(ValueError, match="max_steps"):
        evaluate(RandomPolicy, PushTEvalConfig(max_steps=0))
    with pytest.raises(ValueError, match="empty action chunk"):
        run_episode(lambda h: np.zeros((0, 2)), seed=0, max_steps=3)


class _TorchThreads:
    """A 'torch policy' that reports how many threads torch uses in the worker."""

    def __call__(self, hist):
        import torch

        return hist[-1:, :2], {"threads": torch.get_num_threads()}


def test_torch_policies_use_one_thread_in_workers():
    pytest.importorskip("torch")
    res = evaluate(_TorchThreads, PushTEvalConfig(n_episodes=2, max_steps=2, n_workers=2))
    assert all(d["threads"] == 1 for ep in res["diagnostics"] for d in ep)


def _ci_policy_factory(tmp_path):
    from bkediff_minimal.pusht.policy import policy_factory
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    r = train_policy(PolicyTrainConfig.for_profile("ci", arm="colored-cm"), tmp_path / "p", show_progress=False,
                     log=lambda s: None)
    return policy_factory(r.policy_path, "ddim", 3, 1.0, return_info=True)


def test_lockstep_batches_reproduce_one_by_one_evaluation(tmp_path):
    """The same seeds and per-episode generators: a batch of one is bit-identical, a batch of N agrees to float
    rounding of the batched network (actions to 1e-3 px over short rollouts, rewards to 1e-4)."""
    import torch

    torch.set_num_threads(1)
    factory = _ci_policy_factory(tmp_path)
    base = dict(n_episodes=5, max_steps=24, n_workers=1)
    one = evaluate(factory, PushTEvalConfig(**base), record_states=True)
    solo = evaluate(factory, PushTEvalConfig(**base, batch_size=1), record_states=True)
    pol = factory()
    batch_of_one = [run_episodes(pol, [s], max_steps=24, record_states=True)[0] for s in one["seeds"]]
    for a, b in zip(one["actions"], [r["actions"] for r in batch_of_one]):
        np.testing.assert_array_equal(a, b)
    many = evaluate(factory, PushTEvalConfig(**base, batch_size=5), record_states=True)
    two_workers = evaluate(factory, PushTEvalConfig(**{**base, "n_workers": 2}, batch_size=5), record_states=True)
    for r in (many, two_workers):
        np.testing.assert_array_equal(r["seeds"], one["seeds"])
        for a, b in zip(one["actions"], r["actions"]):
            np.testing.assert_allclose(a, b, atol=1e-3)
        np.testing.assert_allclose(r["max_reward"], one["max_reward"], atol=1e-4)
        assert len(r["diagnostics"][0]) == len(one["diagnostics"][0])
    np.testing.assert_array_equal(solo["max_reward"], one["max_reward"])


def test_lockstep_needs_a_batchable_policy():
    from bkediff_minimal.pusht.evaluate import RandomPolicy, batchable

    assert not batchable(RandomPolicy())
    with pytest.raises(TypeError, match="batch_size"):
        evaluate(RandomPolicy, PushTEvalConfig(n_episodes=2, max_steps=5, n_workers=1, batch_size=2))
    with pytest.raises(ValueError, match="seed_convention"):
        evaluate(RandomPolicy, PushTEvalConfig(n_episodes=2, max_steps=5, n_workers=1, seed_convention="x"))
