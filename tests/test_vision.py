"""Vision PushT: the encoders (shapes, sizes, the spatial softmax, the crops), image policies (the API, bad input,
training and resume), the demonstrations' frames, and evaluation in gym-pusht's own environment."""
import warnings

import numpy as np
import pytest
import torch

from bkediff_minimal.nets.vision import ResNet18Encoder, SmallCNNEncoder, SpatialSoftmax, crop_frames
from bkediff_minimal.pusht import dataset
from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
from bkediff_minimal.pusht.frames import demonstration_frames, replay_frames
from bkediff_minimal.pusht.policy import DiffusionPolicy, policy_factory
from bkediff_minimal.pusht.spec import PolicySpec
from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

SMALL = dict(down_dims=(16, 32), diffusion_step_embed_dim=16, sampler="ddim", num_inference_steps=3)


@pytest.fixture(scope="module")
def demos():
    """Eight shipped demonstration episodes (about 1,000 steps: frames render in seconds)."""
    return dataset.subset(dataset.load(), range(8))


def test_encoders_give_features_and_have_the_published_sizes():
    x = torch.rand(3, 3, 84, 84)
    for enc in (SmallCNNEncoder(), ResNet18Encoder()):
        assert enc(x).shape == (3, 64)
    small = sum(p.numel() for p in SmallCNNEncoder().parameters())
    assert small < 500_000
    r = ResNet18Encoder()
    trunk = sum(p.numel() for n, p in r.named_parameters() if not n.startswith("head"))
    assert not any(n.endswith("keypoints.bias") for n, _ in r.named_parameters())  # a softmax ignores a bias
    # torchvision's resnet18 has 11,689,512 parameters with its 512 x 1000 classifier (GroupNorm has BatchNorm's
    # affine parameters, so the count is the same)
    assert trunk + 512 * 1000 + 1000 == 11_689_512
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in r.modules())


def test_spatial_softmax_finds_a_peak_at_its_image_coordinates():
    """One very bright pixel at row 2, column 6 of a 5 x 9 map: the keypoint is (x, y) = (6/8 * 2 - 1, 2/4 * 2 - 1)."""
    ss = SpatialSoftmax(1, num_keypoints=1)
    with torch.no_grad():
        ss.keypoints.weight.fill_(1.0)
    fmap = torch.zeros(1, 1, 5, 9)
    fmap[0, 0, 2, 6] = 100.0
    np.testing.assert_allclose(ss(fmap)[0].detach().numpy(), [6 / 8 * 2 - 1, 2 / 4 * 2 - 1], atol=1e-6)


def test_crops_centre_in_evaluation_and_random_within_the_frame_in_training():
    frames = torch.arange(2 * 3 * 96 * 96, dtype=torch.float32).reshape(2, 3, 96, 96)
    c = crop_frames(frames, 84)
    assert torch.equal(c, frames[..., 6:90, 6:90])
    g = torch.Generator().manual_seed(0)
    r = crop_frames(frames, 84, g)
    for b in range(2):  # each crop is a window of its own frame
        top = int((r[b, 0, 0, 0] - frames[b, 0, 0, 0]) // 96)
        left = int((r[b, 0, 0, 0] - frames[b, 0, 0, 0]) % 96)
        assert 0 <= top <= 12 and 0 <= left <= 12
        assert torch.equal(r[b], frames[b, :, top:top + 84, left:left + 84])
    assert torch.equal(r, crop_frames(frames, 84, torch.Generator().manual_seed(0)))
    with pytest.raises(ValueError, match="crop size must lie in"):
        crop_frames(frames, 97)


def test_image_policy_api_and_one_line_refusals():
    torch.manual_seed(0)
    p = DiffusionPolicy(PolicySpec(obs="image", **SMALL))
    obs = {"pixels": np.zeros((2, 96, 96, 3), np.uint8), "agent_pos": np.full((2, 2), 200.0)}
    assert p.observation == "image"
    p.reset(seed=1)
    assert p.predict_action(obs).shape == (8, 2)
    batch = {k: np.stack([v, v, v]) for k, v in obs.items()}
    p.reset(seed=[1, 2, 3])
    assert p.predict_action(batch).shape == (3, 8, 2)
    bad = [({"pixels": np.zeros((2, 64, 64, 3), np.uint8), "agent_pos": obs["agent_pos"]}, r"must have shape \(2, 96"),
           ({"pixels": obs["pixels"].astype(np.float32), "agent_pos": obs["agent_pos"]}, "must be uint8"),
           (np.zeros((2, 5)), "this policy reads images"),
           ({"pixels": obs["pixels"]}, "this policy reads images")]
    for o, msg in bad:
        with pytest.raises(ValueError, match=msg) as e:
            p.predict_action(o, generator=torch.Generator())
        assert "\n" not in str(e.value)
    state_policy = DiffusionPolicy(PolicySpec(**SMALL))
    with pytest.raises(ValueError, match="this policy reads state observations") as e:
        state_policy.predict_action(obs)
    assert "\n" not in str(e.value)
    assert "obs" not in state_policy.spec.to_dict()  # a state policy's file has the fields it had before images


def test_frames_replay_the_recorded_states_and_refuse_another_episode(demos):
    buf = demonstration_frames(demos)
    frames = buf[np.arange(len(demos["states"]))]
    assert frames.shape == (len(demos["states"]), 96, 96, 3) and frames.dtype == np.uint8
    again = demonstration_frames(demos)  # the cache's copy
    assert np.array_equal(again[np.arange(len(frames))], frames)
    some = demonstration_frames(demos, episodes=[2, 5])  # two episodes only: the same frames at the same rows
    rows = np.arange(demos["episode_ends"][1], demos["episode_ends"][2])
    assert np.array_equal(some[rows], frames[rows])
    with pytest.raises(IndexError):
        some[[0]]
    broken = dict(demos, actions=demos["actions"].copy())
    broken["actions"][5] += 40.0
    with pytest.raises(ValueError, match="replays to another state at step"):
        replay_frames(broken, episodes=[0], show_progress=False)


def test_image_training_resumes_to_the_same_weights_and_scores_the_same_in_gym_pusht(demos, tmp_path):
    cfg = PolicyTrainConfig.for_profile("ci", obs="image", arm="colored-cm", n_val_episodes=2, steps=6)
    whole = train_policy(cfg, tmp_path / "a", data=demos, show_progress=False)
    train_policy(cfg, tmp_path / "b", data=demos, show_progress=False, max_steps_this_call=4)
    resumed = train_policy(cfg, tmp_path / "b", data=demos, show_progress=False)
    a, b = whole.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(k.startswith("model.encoder.") for k in a)  # the encoder is trained and saved with the U-Net
    loaded = DiffusionPolicy.load(whole.policy_path)
    assert loaded.spec.obs == "image" and loaded.spec.encoder == "small-cnn"
    # the same policy in the project's environment and in gym-pusht's (pixels): the same episodes
    scores = {}
    for env in ("project", "gym-pusht"):
        ev = PushTEvalConfig(n_episodes=2, max_steps=16, n_workers=1, batch_size=2, env=env)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scores[env] = evaluate(policy_factory(whole.policy_path), ev)["max_reward"]
    np.testing.assert_allclose(scores["project"], scores["gym-pusht"], atol=1e-9)


def _write_replay_zarr(path, demos, float_frames: bool = True):
    """A small replay buffer in Diffusion Policy's layout (zarr v2: data/img float32 0-255, data/state,
    data/action, meta/episode_ends), its frames rendered by the camera."""
    zarr = pytest.importorskip("zarr")
    frames = replay_frames(demos, show_progress=False)
    root = zarr.open_group(str(path), mode="w")
    root.create_dataset("data/img", data=frames.astype(np.float32) if float_frames else frames, chunks=(64, 96, 96, 3))
    root.create_dataset("data/state", data=demos["states"].astype(np.float32))
    root.create_dataset("data/action", data=demos["actions"].astype(np.float32))
    root.create_dataset("meta/episode_ends", data=np.asarray(demos["episode_ends"], np.int64))
    return frames


def test_replay_zarr_reader_reads_diffusion_policys_layout_and_trains(tmp_path):
    from bkediff_minimal.errors import InputFileError
    from bkediff_minimal.pusht.replay_buffer import read_replay_zarr
    from bkediff_minimal.pusht.train import load_demonstrations

    demos = dataset.subset(dataset.load(), range(6))
    path = tmp_path / "pusht_small_replay.zarr"
    frames = _write_replay_zarr(path, demos)
    data = read_replay_zarr(path)
    assert np.array_equal(data["frames"], frames) and data["frames"].dtype == np.uint8
    np.testing.assert_allclose(data["states"], demos["states"], atol=1e-4)
    assert np.array_equal(data["episode_ends"], demos["episode_ends"])
    cfg = PolicyTrainConfig.for_profile("ci", obs="image", dataset=str(path), n_demos=0, n_val_episodes=2, steps=2)
    r = train_policy(cfg, tmp_path / "run", data=load_demonstrations(str(path)), show_progress=False)
    assert r.step == 2
    # a buffer of another layout: one line naming the file
    zarr = pytest.importorskip("zarr")
    bad = zarr.open_group(str(tmp_path / "bad.zarr"), mode="w")
    bad.create_dataset("data/state", data=np.zeros((3, 5)))
    with pytest.raises(InputFileError, match="not a PushT replay buffer") as e:
        read_replay_zarr(tmp_path / "bad.zarr")
    assert "\n" not in str(e.value)
    small = zarr.open_group(str(tmp_path / "small.zarr"), mode="w")
    small.create_dataset("data/img", data=np.zeros((3, 64, 64, 3), np.uint8))
    small.create_dataset("data/state", data=np.zeros((3, 5)))
    small.create_dataset("data/action", data=np.zeros((3, 2)))
    small.create_dataset("meta/episode_ends", data=np.array([3]))
    with pytest.raises(InputFileError, match=r"data/img is \(3, 64, 64, 3\)"):
        read_replay_zarr(tmp_path / "small.zarr")
