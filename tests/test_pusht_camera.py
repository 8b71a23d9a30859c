"""The camera: the project's 96 x 96 frames against gym-pusht 0.1.8's ``obs_type="pixels"`` frames of the same space.

The goal is identical frames (tolerance 0 grey levels): random starts and pushes toward the block (contact points
drawn), and demonstration episodes replayed in both environments."""
import warnings

import numpy as np
import pytest

from bkediff_minimal.pusht import PushTEnv, dataset
from bkediff_minimal.pusht.env import sample_initial_state_gym

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    gym_pusht_env = pytest.importorskip("gym_pusht.envs.pusht")


def _in_contact(env: PushTEnv) -> bool:
    hits = []
    env.sim.block.each_arbiter(lambda arb: hits.append(arb))
    return any(len(a.contact_point_set.points) for a in hits)


def _compare(ref, env, frames: list, contact: list) -> None:
    o_ref = ref._render()
    o = env._obs()
    frames.append(int(np.abs(o_ref.astype(int) - o.astype(int)).max()))
    contact.append(_in_contact(env))


def test_frames_equal_gym_pusht_on_random_starts_and_pushes():
    """40 gym-seeded starts x 8 pushes aimed at the block: every frame the same bits as gym-pusht's."""
    rng = np.random.default_rng(7)
    ref = gym_pusht_env.PushTEnv(obs_type="pixels")
    env = PushTEnv(obs_type="pixels")
    diffs, contact = [], []
    for seed in range(40):
        s = sample_initial_state_gym(seed)
        ref.reset(options={"reset_to_state": s})
        env.reset(options={"reset_to_state": s})
        _compare(ref, env, diffs, contact)
        for _ in range(8):
            a = env.state()[2:4] + rng.normal(0, 30, 2)
            ref.step(a)
            env.step(a)
            _compare(ref, env, diffs, contact)
    assert len(diffs) == 360 and max(diffs) == 0, f"largest difference {max(diffs)} levels"
    assert sum(contact) >= 40, f"only {sum(contact)} frames in contact: the contact points are not tested"


def test_frames_equal_gym_pusht_along_demonstrations():
    """Three shipped demonstration episodes replayed in both environments: every frame the same bits."""
    ref = gym_pusht_env.PushTEnv(obs_type="pixels")
    env = PushTEnv(obs_type="pixels")
    demos = dataset.load()
    ends = demos["episode_ends"]
    diffs, contact = [], []
    for e in range(3):
        lo = 0 if e == 0 else ends[e - 1]
        ref.reset(options={"reset_to_state": demos["states"][lo]})
        env.reset(options={"reset_to_state": demos["states"][lo]})
        _compare(ref, env, diffs, contact)
        for a in demos["actions"][lo:ends[e]]:
            ref.step(a)
            env.step(a)
            _compare(ref, env, diffs, contact)
    assert max(diffs) == 0, f"largest difference {max(diffs)} levels over {len(diffs)} frames"
    assert sum(contact) >= 50, f"only {sum(contact)} of {len(diffs)} frames in contact"
