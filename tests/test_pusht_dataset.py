"""The shipped PushT demonstration dataset: layout, size, quality, and regeneration of two episodes
(bit for bit on the generating machine, within the measured libm rounding elsewhere)."""
import numpy as np
import pytest

from bkediff_minimal.pusht import dataset
from bkediff_minimal.pusht.evaluate import EVAL_SEED_START
from bkediff_minimal.pusht.geometry import coverage


@pytest.fixture(scope="module")
def data():
    return dataset.load()


def test_layout_and_size(data):
    assert dataset.DEFAULT_PATH.stat().st_size <= 10 * 2**20
    n = data["episode_ends"][-1]
    assert data["states"].shape == (n, 5) and data["actions"].shape == (n, 2) and data["coverage"].shape == (n,)
    assert len(data["seeds"]) == len(data["episode_ends"]) >= 200
    assert np.all(np.diff(np.r_[0, data["episode_ends"]]) > 0)
    assert data["meta"]["generator_version"] == dataset.GENERATOR_VERSION
    assert not set(data["seeds"]) & set(range(EVAL_SEED_START, EVAL_SEED_START + 50))


def test_only_successes_and_their_coverage(data):
    eps = dataset.episodes(data)
    for e in eps:
        assert e["coverage"][-1] > 0.95 and np.all(e["coverage"][:-1] <= 0.95)  # ends at the first success
    # Stored coverage agrees with the geometry of the next stored state of the same episode.
    e = eps[0]
    np.testing.assert_allclose(e["coverage"][:-1], [coverage(s[2:]) for s in e["states"][1:]], atol=1e-9)


def test_expert_targets_on_the_first_100_demo_seeds(data):
    seeds = data["attempt_seeds"]
    first = np.argsort(seeds)[:100]
    assert np.array_equal(seeds[first], np.arange(dataset.DEMO_SEED_START, dataset.DEMO_SEED_START + 100))
    assert data["attempt_success"][first].mean() >= 0.8
    assert data["attempt_max_reward"][first].mean() >= 0.95


def test_regenerating_two_episodes_gives_the_shipped_ones(data):
    # Bit for bit on the machine that generated the file; on another CPU within the measured libm rounding.
    from bkediff_minimal.experiments.machine import same_arithmetic

    exact = same_arithmetic(data["meta"].get("machine"))
    eps = dataset.episodes(data)
    shortest = sorted(range(len(eps)), key=lambda i: len(eps[i]["actions"]))[:2]
    for i in shortest:
        r = dataset.expert_episode(eps[i]["seed"], max_steps=data["meta"]["max_steps"])
        assert r["success"] and len(r["actions"]) == len(eps[i]["actions"])
        d = dataset.regeneration_difference(r, eps[i])
        assert d == 0.0 if exact else d <= dataset.REGENERATION_ATOL, d


def test_shipped_dataset_is_reproduced_by_todays_expert():
    from bkediff_minimal.pusht import dataset

    data = dataset.load()
    assert dataset.standing(data, n_check=1) in ("current", "verified", "verified (within tolerance)")
    tampered = dict(data, actions=data["actions"] + 1e-3, meta=dict(data["meta"], source_hash="0" * 16))
    assert dataset.standing(tampered, n_check=1) == "stale"
    assert dataset.regeneration_difference({"states": np.zeros((3, 5)), "actions": np.zeros((3, 2)),
                                            "coverage": np.zeros(3)},
                                           {"states": np.zeros((4, 5)), "actions": np.zeros((4, 2)),
                                            "coverage": np.zeros(4)}) == float("inf")
