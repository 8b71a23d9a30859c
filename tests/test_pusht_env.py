"""PushT environment: parity with the reference package gym-pusht 0.1.8, geometry against shapely, the API."""
import warnings

import numpy as np
import pytest

from bkediff_minimal.pusht import PushTEnv, sample_initial_state
from bkediff_minimal.pusht.geometry import GOAL_POSE, T_AREA, coverage, keypoints, t_polygons

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    gym_pusht_env = pytest.importorskip("gym_pusht.envs.pusht")


def _random_state(rng):
    return np.array([*rng.uniform(50, 450, 2), *rng.uniform(100, 400, 2), rng.uniform(-np.pi, np.pi)])


def test_parity_with_gym_pusht_on_random_states_and_actions():
    """100 random start states, 12 random actions each: same next states and rewards as the reference (1e-6)."""
    rng = np.random.default_rng(1234)
    ref = gym_pusht_env.PushTEnv(obs_type="state")
    env = PushTEnv()
    moved = 0
    for _ in range(100):
        s = _random_state(rng)
        o_ref, _ = ref.reset(options={"reset_to_state": s})
        o, _ = env.reset(options={"reset_to_state": s})
        np.testing.assert_allclose(o, o_ref, atol=1e-6)
        start_block = o[2:].copy()
        # Aim near the block so that most sequences push it (parity of the contact dynamics, not only free motion).
        a = s[2:4] + rng.normal(0, 40, 2)
        for _ in range(12):
            a = np.clip(a + rng.normal(0, 25, 2), 0, 512)
            o_ref, r_ref, term_ref, _, info_ref = ref.step(a)
            o, r, term, trunc, info = env.step(a)
            np.testing.assert_allclose(o, o_ref, atol=1e-6)
            assert abs(r - r_ref) < 1e-6
            assert abs(info["coverage"] - info_ref["coverage"]) < 1e-6
            assert term == term_ref and trunc is False
        moved += np.linalg.norm(o[2:4] - start_block[:2]) > 1.0
    assert moved >= 30, f"only {moved} of 100 sequences moved the block: parity of contacts untested"


def test_seeded_reset_is_diffusion_policy_convention():
    """reset(seed) draws with RandomState(seed): randint(50,450) x2, randint(100,400) x2, randn()*2pi - pi."""
    ref = gym_pusht_env.PushTEnv(obs_type="state")
    env = PushTEnv()
    for seed in (0, 1, 100000, 100049):
        rs = np.random.RandomState(seed)
        expect = [rs.randint(50, 450), rs.randint(50, 450), rs.randint(100, 400), rs.randint(100, 400),
                  rs.randn() * 2 * np.pi - np.pi]
        np.testing.assert_array_equal(sample_initial_state(seed), expect)
        o, _ = env.reset(seed=seed)
        o_ref, _ = ref.reset(options={"reset_to_state": np.array(expect)})
        np.testing.assert_allclose(o, o_ref, atol=1e-9)


def test_gym_seed_convention_matches_gym_pusht_reset_seed():
    """seed_convention='gym': the start state gym-pusht's own reset(seed) draws (gymnasium's seeded np_random)."""
    ref = gym_pusht_env.PushTEnv(obs_type="state")
    env = PushTEnv()
    for seed in (0, 1, 1000, 100000, 100049):
        o_ref, _ = ref.reset(seed=seed)
        o, _ = env.reset(seed=seed, options={"seed_convention": "gym"})
        np.testing.assert_allclose(o, o_ref, atol=1e-9)
        for a in ([300.0, 200.0], [250.0, 260.0], [100.0, 400.0]):  # and the episode goes on identically
            o_ref, r_ref, *_ = ref.step(np.array(a))
            o, r, *_ = env.step(np.array(a))
            np.testing.assert_allclose(o, o_ref, atol=1e-6)
            assert abs(r - r_ref) < 1e-6
    assert not np.allclose(sample_initial_state(7, "gym"), sample_initial_state(7, "dp"))
    with pytest.raises(ValueError, match="seed_convention"):
        sample_initial_state(7, "lerobot")


def test_exact_reset_places_the_block_at_the_given_pose():
    env = PushTEnv()
    s = np.array([60.0, 60.0, 300.0, 250.0, 1.0])
    o, _ = env.reset(options={"reset_to_state": s, "exact": True})
    np.testing.assert_allclose(o, s, atol=1e-9)
    o_legacy, _ = env.reset(options={"reset_to_state": s})
    assert np.linalg.norm(o_legacy[2:4] - s[2:4]) > 10  # the legacy setter rotates about the centre of gravity


def test_coverage_matches_shapely():
    sg = pytest.importorskip("shapely.geometry")
    rng = np.random.default_rng(0)
    goal = sg.MultiPolygon([sg.Polygon(p) for p in t_polygons(GOAL_POSE)])
    for i in range(300):
        if i < 150:  # near the goal, where coverage matters
            pose = GOAL_POSE + rng.normal(0, [15, 15, 0.3])
        else:
            pose = np.array([*rng.uniform(100, 400, 2), rng.uniform(-np.pi, np.pi)])
        block = sg.MultiPolygon([sg.Polygon(p) for p in t_polygons(pose)])
        expect = goal.intersection(block).area / goal.area
        assert abs(coverage(pose) - expect) < 1e-9
    assert abs(coverage(GOAL_POSE) - 1.0) < 1e-12
    assert abs(goal.area - T_AREA) < 1e-6


def test_reward_and_success_at_the_goal():
    env = PushTEnv()
    s = np.array([60.0, 60.0, *GOAL_POSE])
    env.reset(options={"reset_to_state": s, "exact": True})
    _, r, term, _, info = env.step([60.0, 60.0])
    assert r == 1.0 and term and info["is_success"] and info["coverage"] > 0.999
    # A small shift: coverage below 0.95 gives reward coverage / 0.95 and no success.
    env.reset(options={"reset_to_state": s + [0, 0, 6, 0, 0], "exact": True})
    _, r, term, _, info = env.step([60.0, 60.0])
    assert not term and abs(r - info["coverage"] / 0.95) < 1e-12


def test_keypoints_are_the_corners():
    kp = keypoints([0.0, 0.0, 0.0])
    assert kp.shape == (8, 2)
    assert {tuple(p) for p in kp} >= {(-60.0, 0.0), (60.0, 0.0), (15.0, 120.0), (-15.0, 120.0)}


def test_observations_and_rendering():
    env = PushTEnv(obs_type="both", render_size=128)
    obs, info = env.reset(seed=3)
    assert obs["state"].shape == (5,) and 0 <= obs["state"][4] < 2 * np.pi
    assert obs["pixels"].shape == (96, 96, 3) and obs["pixels"].dtype == np.uint8
    env.step([100.0, 100.0])
    frame = env.render()
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    # The frame shows the agent (blue) and the block (grey).
    assert (frame[..., 2] > 200).any() and (np.abs(frame.astype(int) - [119, 136, 153]).sum(-1) < 10).any()


def test_bad_input_raises():
    env = PushTEnv()
    with pytest.raises(RuntimeError):
        env.step([0, 0])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="reset_to_state"):
        env.reset(options={"reset_to_state": [1, 2, 3]})
    with pytest.raises(ValueError, match="obs_type"):
        PushTEnv(obs_type="rgb")


def test_gif_and_rollout_grid(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from PIL import Image

    from bkediff_minimal.pusht.render import episode_frames, rollout_grid, save_gif

    states = np.array([[100.0 + 5 * t, 100.0, 300.0, 300.0, 0.1 * t] for t in range(6)])
    actions = states[:, :2] + 10
    path = save_gif(episode_frames(states, actions, size=64), tmp_path / "ep.gif")
    with Image.open(path) as im:
        assert im.n_frames == 6 and im.size == (64, 64)
    # written beside the path and renamed onto it: a second write replaces the file whole, nothing left behind
    save_gif(episode_frames(states[:3], actions[:3], size=64), path)
    with Image.open(path) as im:
        assert im.n_frames == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]
    fig = rollout_grid(states, actions, rows=3, cols=4, size=48)
    assert len(fig.axes) == 12
    with pytest.raises(ValueError, match="frames"):
        save_gif([], tmp_path / "none.gif")
