"""PushT scripted expert: geometry helpers, closed-loop success on fixed seeds, smooth actions."""
import numpy as np
import pytest

from bkediff_minimal.pusht.expert import (
    T_HULL,
    PushTExpert,
    _dist_to_t,
    _inflated_hull,
    _inside_convex,
    contact_candidates,
    pose_error,
    route_around,
    run_expert_episode,
)
from bkediff_minimal.pusht.geometry import AGENT_RADIUS, GOAL_POSE


def test_contact_candidates_are_on_the_outline_and_reachable():
    cands = contact_candidates(12.0, 2.0)
    assert len(cands) >= 30
    for c, n in cands:
        assert _dist_to_t(c) == 0.0 and _dist_to_t(c + 0.5 * n) > 0.0  # on the boundary, n points outward
        assert _dist_to_t(c + n * (AGENT_RADIUS + 2.0)) >= AGENT_RADIUS  # the disc fits beside the contact


def test_route_around_avoids_the_inflated_hull():
    hull = _inflated_hull(AGENT_RADIUS + 12.0)
    for v in T_HULL:
        assert _inside_convex(v, hull)
    a, w = np.array([0.0, -80.0]), np.array([0.0, 200.0])  # straight line crosses the T
    path = route_around(a, w, hull)
    assert len(path) > 2 and np.allclose(path[0], a) and np.allclose(path[-1], w)
    for p, q in zip(path[:-1], path[1:]):
        for t in np.linspace(0.02, 0.98, 50):
            assert _dist_to_t(p + t * (q - p)) >= AGENT_RADIUS + 5.0
    free = route_around(np.array([-200.0, 0.0]), np.array([-200.0, 100.0]), hull)
    assert len(free) == 2


def test_pose_error_is_zero_at_the_goal():
    assert pose_error(GOAL_POSE) == pytest.approx(0.0, abs=1e-9)
    assert pose_error(GOAL_POSE + [10, 0, 0]) == pytest.approx(10.0)


@pytest.mark.parametrize("seed", [8, 9])
def test_expert_solves_fixed_seeds_smoothly(seed):
    r = run_expert_episode(seed=seed, max_steps=300)
    assert r["success"] and r["max_reward"] == 1.0 and r["coverage"][-1] > 0.95
    jumps = np.linalg.norm(np.diff(r["actions"], axis=0), axis=1)
    assert np.median(jumps) < 15.0 and jumps.max() < 120.0  # targets move smoothly, no teleporting commands


def test_expert_is_deterministic_and_takes_history():
    e1, e2 = PushTExpert(), PushTExpert()
    hist = np.array([[100.0, 100.0, 300.0, 300.0, 0.5]] * 2)
    a1, a2 = e1(hist), e2(hist)
    assert a1.shape == (1, 2) and np.array_equal(a1, a2)
    with pytest.raises(ValueError, match="obs_history"):
        e1(np.zeros((2, 4)))
