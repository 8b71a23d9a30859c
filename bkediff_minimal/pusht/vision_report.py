"""What the vision chapter shows: the camera against gym-pusht's, the keypoints an encoder learns, and the two
studies (state and image observations) arm by arm.

* `camera_pairs`: frames of the project's camera and of gym-pusht's own environment after the same start and the
  same pushes, with their largest difference in grey levels (0: the same bits, `tests/test_pusht_camera.py`);
* `encoder_keypoints`: the spatial-softmax keypoints of an image policy's encoder on a frame, in the frame's pixels;
* `settings_table`: per arm, the score of the state study and of the vision study side by side, each with its seeds
  and spread, and the paired difference of the two arms the paper compares;
* `camera_figure`, `keypoint_figure`: the figures.
"""
from __future__ import annotations

import warnings

import numpy as np
import torch

from .env import PushTEnv, sample_initial_state_gym
from .gym_env import GymPushTEnv
from .study_stats import arm_metric, arm_order, arm_units


def camera_pairs(seeds=(0, 1, 2), pushes: int = 6, rng_seed: int = 0) -> list[dict]:
    """For each gym-pusht seed: the start, then `pushes` actions aimed at the block (contact likely), in both
    environments; per seed the last frames ``ours`` and ``gym`` (96 x 96 x 3), the state and ``max_diff`` (levels)
    over every frame of the sequence."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for seed in seeds:
        s = sample_initial_state_gym(int(seed))
        mine, ref = PushTEnv(obs_type="pixels"), GymPushTEnv(obs_type="pixels")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a, _ = mine.reset(options={"reset_to_state": s})
            b, _ = ref.reset(options={"reset_to_state": s})
            worst = int(np.abs(a.astype(int) - b).max())
            for _ in range(pushes):
                act = mine.state()[2:4] + rng.normal(0, 30, 2)
                a, *_ = mine.step(act)
                b, *_ = ref.step(act)
                worst = max(worst, int(np.abs(a.astype(int) - b).max()))
        out.append(dict(seed=int(seed), state=mine.state(), ours=a, gym=b, max_diff=worst))
    return out


@torch.no_grad()
def encoder_keypoints(policy, frame: np.ndarray) -> np.ndarray:
    """(K, 2) pixel coordinates (x, y) in the 96 x 96 `frame` of the K keypoints the policy's encoder puts on it:
    the expected positions of its spatial-softmax maps on the centre crop, mapped back to the frame."""
    enc = policy.model.encoder
    s, crop = policy.spec.image_size, policy.spec.crop_size
    x = torch.from_numpy(np.asarray(frame)).permute(2, 0, 1)[None].float() / 255.0
    off = (s - crop) // 2
    x = x[..., off:off + crop, off:off + crop].contiguous()
    fmap = enc.trunk(x)
    kp = enc.head.pool(fmap).reshape(-1, 2).numpy()  # in [-1, 1] over the feature map's cell centres
    h = fmap.shape[-1]
    cell = crop / h  # a feature cell spans `cell` pixels of the crop; its centres run from cell/2 to crop - cell/2
    return off + cell / 2 + (kp + 1) / 2 * (crop - cell)


def settings_table(state_study: dict | None, vision_study: dict | None, sampler: str | None = None) -> list[dict]:
    """Per arm of either study: the headline score (mean, spread, seeds) in the state study and in the vision study
    (None where a study lacks the arm). The spread is the sd over seeds, or the episode standard error of one seed
    (``one_seed`` True)."""
    def cell(study, arm):
        if study is None or not arm_units(study, arm):
            return None
        m = arm_metric(study, arm, "score", sampler)
        return dict(mean=m["mean"], spread=m["sd"] if m["se_over"] == "seeds" else m["se"],
                    one_seed=m["se_over"] != "seeds", seeds=[u["seed"] for u in arm_units(study, arm)])

    arms = arm_order([u["arm"] for s in (state_study, vision_study) if s for u in s["units"]])
    return [dict(arm=a, state=cell(state_study, a), image=cell(vision_study, a)) for a in arms]


def format_settings_table(rows: list[dict]) -> str:
    """`settings_table` as Markdown: score ± spread (seeds) per setting."""
    def f(c):
        if c is None:
            return "—"
        star = "*" if c["one_seed"] else ""
        return f"{c['mean']:.3f} ± {c['spread']:.3f}{star} (seeds {','.join(map(str, c['seeds']))})"

    lines = ["| arm | state observations | image observations |", "|---|---|---|"]
    lines += [f"| {r['arm']} | {f(r['state'])} | {f(r['image'])} |" for r in rows]
    return "\n".join(lines)


def camera_figure(pairs: list[dict]):
    """Rows of (project's frame, gym-pusht's frame, ``|difference| x 50``) for `camera_pairs`."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 3, figsize=(7.2, 2.5 * len(pairs)), squeeze=False)
    for row, p in zip(axes, pairs):
        diff = np.clip(np.abs(p["ours"].astype(int) - p["gym"]) * 50, 0, 255).astype(np.uint8)
        for ax, img, title in zip(row, (p["ours"], p["gym"], diff),
                                  (f"this project (seed {p['seed']})", "gym-pusht 0.1.8",
                                   f"|difference| x 50 (max {p['max_diff']})")):
            ax.imshow(img, interpolation="nearest")
            ax.set_title(title, fontsize=9)
            ax.axis("off")
    fig.tight_layout()
    return fig


def keypoint_figure(frame: np.ndarray, keypoints: np.ndarray, title: str = ""):
    """The frame with the encoder's keypoints on it (and the centre crop's border)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3.6, 3.6))
    ax.imshow(frame, interpolation="nearest")
    ax.scatter(keypoints[:, 0], keypoints[:, 1], s=14, c="orange", edgecolors="black", linewidths=0.5)
    off = (frame.shape[0] - 84) / 2 - 0.5
    ax.add_patch(plt.Rectangle((off, off), 84, 84, fill=False, ls="--", lw=0.8, color="gray"))
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    return fig
