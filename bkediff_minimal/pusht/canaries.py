"""Canaries of the recorded PushT experiments (`experiments.canary`): `ci`-size, fixed-seed runs of their code.

Each function returns ordered stages ``{stage: {name: array}}``. They are loaded by file path and run in a fresh
process against any checkout (`experiments.canary.run_canary`), so they use absolute imports and only the public
functions the recorded runs called; ``BKEDIFF_RESULTS`` points at that checkout's ``results/``.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

CANARY_ARMS = ("white-mse", "colored-cm", "colored-cm-xi", "colored-mixed0.5")
TIMING = ("wall_s", "samples_per_s", "time")  # measured times are not outputs


def _history(hist: dict) -> dict[str, np.ndarray]:
    return {f"history.{k}": np.asarray(v, float) for k, v in sorted(hist.items()) if k not in TIMING}


def _weights(path: Path) -> dict[str, np.ndarray]:
    sd = torch.load(path, map_location="cpu", weights_only=True)
    model = sd.get("model", sd) if isinstance(sd, dict) else sd
    # parameters only: the file's spec (JSON bytes) gains fields over time, and what it changes shows in the rollouts
    return {f"w.{k}": v.detach().numpy() for k, v in model.items() if hasattr(v, "detach") and k != "spec_json"}


def _study_units(cfg, arms, prefix: str) -> dict:
    """`run_unit` of each arm (seed 0) in a temporary folder: its training history and weights, both samplers'
    rollouts and the residuals, as canary stages."""
    from bkediff_minimal.pusht.study import run_unit

    stages: dict = {"train": {}, "evaluate": {}, "residual": {}}
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        for arm in arms:
            work = Path(tmp) / arm
            run_unit(cfg, arm, 0, work)
            hist = json.loads((work / "train.json").read_text())["history"]
            stages["train"].update({f"{arm}/{k}": v for k, v in _history(hist).items()})
            weights = _weights(work / "policy.pt")
            if cfg.obs == "image":  # the encoder as a function (see `_encoder_features`), not its raw weights
                weights = {k: v for k, v in weights.items() if not k.startswith("w.model.encoder.")}
                weights["encoder_features"] = _encoder_features(work / "policy.pt")
            stages["train"].update({f"{arm}/{k}": v for k, v in weights.items()})
            for s in cfg.samplers:
                with np.load(work / f"eval_{s}.npz") as z:
                    stages["evaluate"].update({f"{arm}/{s}/{k}": z[k] for k in z.files})
            with np.load(work / "diag.npz") as z:
                stages["residual"].update({f"{arm}/{k}": z[k] for k in z.files})
    return stages


def _encoder_features(path: Path) -> np.ndarray:
    """An image policy's encoder on fixed frames: its output, which is what the canary compares. Its raw weights
    are not: a spatial softmax ignores a constant added to its maps, so the GroupNorm shifts before it get round-off
    gradients that Adam's normalized step turns into lr-sized moves, which differ between kernels that round
    differently while the function stays the same (the measured tolerance would be meaningless)."""
    from bkediff_minimal.pusht.policy import DiffusionPolicy

    policy = DiffusionPolicy.load(path)
    frames = torch.rand(4, policy.spec.obs_horizon, 3, 96, 96, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        return policy.model.encode(frames, torch.zeros(4, policy.spec.obs_horizon, 2)).numpy()


def study_canary() -> dict:
    """The recorded study's unit (`pusht.study.run_unit`) in its `ci` size for four arms (white/colored noise,
    MSE/CM/mixed loss, the xi parameterization): training, both samplers' rollouts, residuals along them."""
    from bkediff_minimal.pusht.study import PushTStudyConfig

    return _study_units(PushTStudyConfig.for_profile("ci"), CANARY_ARMS, "canary_study_")


def vision_canary() -> dict:
    """The vision study's unit (`pusht.study.run_unit` with image observations) in its `ci` size for the white-MSE
    and colored-CM arms: frames of the demonstrations, training, both samplers' rollouts from the camera, residuals
    along them (on replayed frames)."""
    from bkediff_minimal.pusht.study import PushTStudyConfig

    return _study_units(PushTStudyConfig.for_profile("ci", obs="image"), ("white-mse", "colored-cm"), "canary_vision_")


def switch_canary() -> dict:
    """The switch study's code path on the shipped colored-CM and colored-MSE weights: one switched rollout per
    order with recorded actions, then `switch_study` in its `ci` size."""
    from bkediff_minimal.pusht.error_analysis import SwitchStudyConfig, switch_study, switched_factory
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate

    wdir = Path(os.environ["BKEDIFF_RESULTS"]) / "pusht" / "weights"
    a, b = wdir / "colored-cm.pt", wdir / "colored-mse.pt"
    rollout = {}
    for order, (e, l) in (("a->b", (a, b)), ("b->a", (b, a))):
        r = evaluate(switched_factory(e, l, 10, "ddim", 10, 1.0), PushTEvalConfig(n_episodes=1, max_steps=24,
                     n_workers=1), record_states=True, desc="canary")
        rollout[f"{order}/actions"] = np.asarray(r["actions"][0], float)
        rollout[f"{order}/rewards"] = np.asarray(r["rewards"], float)
    cfg = SwitchStudyConfig(switch_steps=(10,), n_episodes=2, max_steps=24, n_workers=1)  # its ci size
    res = switch_study(cfg, wdir)
    study = {f"{r['order']}/{r['switch_t']}/max_reward": np.asarray(r["max_reward"], float) for r in res["runs"]}
    return {"switched_rollout": rollout, "switch_study": study}


def sweep_canary() -> dict:
    """The recipe sweep's code path (`train_policy`, then a DDIM-10 rollout) in `ci` size for two arms."""
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import policy_factory
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    stages: dict = {"train": {}, "evaluate": {}}
    with tempfile.TemporaryDirectory(prefix="canary_sweep_") as tmp:
        for arm in ("white-mse", "colored-cm-xi"):
            cfg = PolicyTrainConfig.for_profile("ci", arm=arm, seed=0, lr=1e-3)  # lr as in the sweep runs
            r = train_policy(cfg, Path(tmp) / arm, show_progress=False, log=lambda s: None)
            stages["train"].update({f"{arm}/{k}": v for k, v in _history(r.history).items()})
            stages["train"].update({f"{arm}/{k}": v for k, v in _weights(Path(r.policy_path)).items()})
            ev = evaluate(policy_factory(r.policy_path, "ddim", 10), PushTEvalConfig(n_episodes=1, max_steps=24,
                          n_workers=1), record_states=True, desc="canary")
            stages["evaluate"][f"{arm}/actions"] = np.asarray(ev["actions"][0], float)
            stages["evaluate"][f"{arm}/rewards"] = np.asarray(ev["rewards"], float)
    return stages


def protocol_canary() -> dict:
    """The evaluation protocol's code path (`pusht.protocol.evaluate_protocol`: the episodes of
    `protocol_rollouts`, lockstep batches, both seed conventions) in its `ci` size on the shipped weights."""
    from bkediff_minimal.pusht.protocol import ProtocolConfig, evaluate_protocol

    res = evaluate_protocol(ProtocolConfig.for_profile("ci"))
    return {"rollouts": {k: np.asarray(v, float) for k, v in res.items() if k.endswith(("max_reward", "success"))}}
