"""Forecasting windows: shapes, time split without overlap, training-only normalization, starvation events."""
import numpy as np
import pytest

from bkediff_minimal.conwip.datasets import make_windows, split_windows, starvation_events


def test_windows_are_consecutive_snapshots():
    q = np.arange(40 * 2).reshape(40, 2)
    w = make_windows(q, past=3, horizon=4, stride=2)
    assert w.past.shape == (17, 3, 2) and w.future.shape == (17, 4, 2)
    np.testing.assert_array_equal(w.past[1, :, 0], q[2:5, 0])
    np.testing.assert_array_equal(w.future[1, :, 0], q[5:9, 0])


def test_splits_do_not_overlap_in_time_and_normalize_with_train_stats():
    rng = np.random.default_rng(0)
    q = rng.poisson(3.0, size=(2000, 6)).astype(float)
    q[1500:] += 100  # the future differs: train statistics must not see it
    s = split_windows(q, past=8, horizon=16)
    last_train = s.train.start.max() + 24
    assert s.val.start.min() >= last_train + 24 - 24  # a whole gap of 24 between the blocks
    assert s.val.start.min() - (s.train.start.max() + 23) > 24 - 1
    assert s.test.start.min() - (s.val.start.max() + 23) > 24 - 1
    tr_b = s.bounds["train"]
    np.testing.assert_allclose(s.mean, q[tr_b[0]:tr_b[1]].mean(0))
    np.testing.assert_allclose(s.denormalize(s.normalize(q[:5])), q[:5])
    with pytest.raises(ValueError, match="gap"):
        split_windows(q, gap=5)


def test_starvation_events():
    paths = np.zeros((2, 16, 2))
    paths[0, :, 1] = 1.0
    paths[0, 3:8, 1] = 0.2  # 5 consecutive empty (rounded) snapshots
    paths[1, :, :] = 1.0
    paths[1, ::2, 0] = 0.0  # empty every other step: never 2 in a row
    ev = starvation_events(paths, min_run=5)
    np.testing.assert_array_equal(ev, [[True, True], [False, False]])
    np.testing.assert_array_equal(starvation_events(paths, min_run=1), [[True, True], [True, False]])
    with pytest.raises(ValueError, match="min_run"):
        starvation_events(paths, 0)
