"""Data-parallel training (`experiments.distributed`) on the CPU: two gloo processes under torchrun against one.

The equivalence: 2 ranks with a global batch of B (16 rows each) take the optimizer steps of one process with
batch B, so their weights, EMA and history match to float rounding. A 2-rank run killed with SIGKILL mid-training
resumes from rank 0's checkpoint, on 2 ranks or on 1, to the same result. The CONWIP forecasters' loop follows the
same rule. The study's device placement is checked as a function of the GPU count (no GPU needed).

Run as a script (``torchrun ... tests/test_distributed.py <out>``) this file is the worker of the first test.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from bkediff_minimal.experiments import distributed

ROOT = Path(__file__).resolve().parents[1]
ARM, STEPS = "colored-cm", 30  # ci size: 70k parameters, batch 32, a checkpoint every 3 steps
TRAIN_ARGS = ["pusht-train", "--profile", "ci", "--arm", ARM, "--steps", str(STEPS), "--no-progress",
              "--device", "cpu"]
TOL = dict(rtol=1e-4, atol=1e-5)  # float rounding of a gradient averaged over ranks, after 30 AdamW steps


def _train_cfg():
    from bkediff_minimal.pusht.train import PolicyTrainConfig

    return PolicyTrainConfig.for_profile("ci", arm=ARM, steps=STEPS)


def _conwip_cfg():
    from bkediff_minimal.conwip.configs import ForecastConfig

    return ForecastConfig.for_profile("ci", train_steps=8, lstm_steps=8, val_every=4)


def _conwip_run(workdir: Path) -> dict:
    """Both forecasters of the ci config, a few steps (the same in one process and in each rank)."""
    from bkediff_minimal.conwip.forecasters import make_splits, train_infdiff, train_lstm

    cfg = _conwip_cfg()
    splits, _ = make_splits(cfg)
    out = {}
    for name, fn in (("infdiff", train_infdiff), ("lstm", train_lstm)):
        torch.manual_seed(0)  # the networks' initialization (DDP sends rank 0's weights to the others anyway)
        model, info = fn(cfg, splits, workdir)
        out[name] = {"weights": model.state_dict(), "history": info["history"]}
    return out


def _worker(out: str) -> int:
    """Under torchrun: pusht-train through the command line, then the CONWIP forecasters, on 2 gloo ranks."""
    from bkediff_minimal.cli import main

    out = Path(out)
    rc = main(TRAIN_ARGS + ["--out", str(out / "policy_out.pt"), "--workdir", str(out / "pusht")])
    ctx = distributed.current()
    res = _conwip_run(out / "conwip")
    if ctx.is_main:
        torch.save(res, out / "conwip.pt")
    return rc


def _torchrun(nproc: int, args: list[str], niceness: int = 0) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", str(nproc),
           "--master-addr", "127.0.0.1", "--master-port", str(distributed.free_port()), *args]
    env = {"GLOO_SOCKET_IFNAME": "lo", **os.environ, "OMP_NUM_THREADS": "1", "BKEDIFF_PROGRESS": "0"}  # loopback
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=(lambda: os.nice(niceness)) if niceness else None)


def _finish(p: subprocess.Popen, timeout: float = 120) -> str:
    out, _ = p.communicate(timeout=timeout)
    assert p.returncode == 0, out[-3000:]
    return out


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _state(workdir: Path) -> dict:
    return torch.load(workdir / "ckpt.pt", map_location="cpu", weights_only=True)


def _assert_same_run(workdir: Path, ref: Path) -> None:
    """The run in `workdir` took the steps of the single-process run in `ref`: raw weights, EMA, the optimizer's
    moments, the generator's state and the history."""
    a, b = _state(workdir), _state(ref)
    assert a["step"] == b["step"] == STEPS
    assert torch.equal(a["generator"], b["generator"])  # the same draws of steps and noise
    for part in ("model", "ema"):
        worst = max((float((a[part][k] - v).abs().max() / (v.abs().max() + 1e-12)), k) for k, v in b[part].items())
        print(part, worst)
        for k, v in b[part].items():
            torch.testing.assert_close(a[part][k], v, **TOL, msg=f"{part}.{k}")
    for i, st in b["optimizer"]["state"].items():
        torch.testing.assert_close(a["optimizer"]["state"][i]["exp_avg"], st["exp_avg"], **TOL)
    for k in ("epoch", "step"):
        assert a["history"][k] == b["history"][k]
    for k in ("train_loss", "val_loss", "val_mse", "ema_val_loss", "ema_val_mse", "lr"):
        torch.testing.assert_close(torch.tensor(a["history"][k]), torch.tensor(b["history"][k]), **TOL)
    pa = torch.load(workdir / "policy.pt", map_location="cpu", weights_only=True)
    pb = torch.load(ref / "policy.pt", map_location="cpu", weights_only=True)
    for k, v in pb.items():
        if v.is_floating_point():
            torch.testing.assert_close(pa[k], v, **TOL, msg=k)


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    """The reference: one process, global batch 32, 30 steps."""
    from bkediff_minimal.pusht.train import train_policy

    work = tmp_path_factory.mktemp("single")
    r = train_policy(_train_cfg(), work, show_progress=False)
    assert r.step == STEPS
    return work


# ------------------------------------------------------------------------------------------- helpers
def test_shards_cover_a_batch_disjointly():
    for world in (1, 2, 4, 8):
        rows = [distributed.shard(32, r, world) for r in range(world)]
        got = torch.cat([torch.arange(32)[s] for s in rows])
        assert torch.equal(got, torch.arange(32))
    with pytest.raises(ValueError, match="divisible"):
        distributed.shard(30, 0, 4)
    with pytest.raises(ValueError):
        distributed.shard(32, 2, 2)


def test_sharded_sampler_splits_each_epoch_permutation():
    perm = lambda e: torch.randperm(100, generator=torch.Generator().manual_seed(e))  # noqa: E731
    samplers = [distributed.ShardedEpochSampler(perm, 100, 32, r, 4) for r in range(4)]
    assert samplers[0].steps_per_epoch == 3
    for epoch in (0, 1):
        seen = []
        for pos in range(3):
            parts = [s.local_batch(epoch, pos) for s in samplers]
            assert all(len(p) == 8 for p in parts)
            assert torch.equal(torch.cat(parts), perm(epoch)[pos * 32:(pos + 1) * 32])
            seen += torch.cat(parts).tolist()
        assert len(set(seen)) == 96  # disjoint within the epoch


def test_environment_and_device_resolution():
    assert distributed.env_world({}) == (0, 1, 0)
    assert distributed.env_world({"RANK": "3", "WORLD_SIZE": "8", "LOCAL_RANK": "1"}) == (3, 8, 1)
    with pytest.raises(ValueError):
        distributed.env_world({"RANK": "2", "WORLD_SIZE": "2"})
    assert distributed.resolve_device("auto", 3, cuda_available=False) == torch.device("cpu")
    assert distributed.resolve_device("auto", 3, cuda_available=True) == torch.device("cuda:3")
    assert distributed.resolve_device("cuda", 1, cuda_available=True) == torch.device("cuda:1")
    with pytest.raises(ValueError, match="no CUDA"):
        distributed.resolve_device("cuda", 0, cuda_available=False)
    assert distributed.backend_for(torch.device("cpu")) == "gloo"
    assert distributed.backend_for(torch.device("cuda:0")) == "nccl"
    ctx = distributed.current()
    assert (ctx.rank, ctx.world_size, ctx.is_main, ctx.distributed) == (0, 1, True, False)


def test_study_placement_maps_units_to_devices():
    from bkediff_minimal.pusht.study import placement, unit_command

    cpu = placement("per-device", 0, jobs=2)
    assert [(w.device, w.nproc, w.env) for w in cpu] == [("cpu", 1, {})] * 2
    gpus = placement("per-device", 4)
    assert [w.env["CUDA_VISIBLE_DEVICES"] for w in gpus] == ["0", "1", "2", "3"]
    assert all(w.device == "cuda:0" and w.nproc == 1 for w in gpus)  # each worker sees its own GPU only
    (across,) = placement("across", 8)
    assert (across.device, across.nproc, across.env["CUDA_VISIBLE_DEVICES"]) == ("cuda", 8, "0,1,2,3,4,5,6,7")
    assert [(w.device, w.nproc) for w in placement("across", 0, jobs=2)] == [("cpu", 2)]
    assert [(w.device, w.nproc) for w in placement("across", 0, jobs=1)] == [("cpu", 1)]
    with pytest.raises(ValueError):
        placement("everywhere", 2)
    cmd = unit_command("paper", "/r", "colored-cm:1", across)
    assert cmd[1:6] == ["-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "8"]
    assert cmd[cmd.index("--unit") + 1] == "colored-cm:1" and cmd[cmd.index("--device") + 1] == "cuda"
    assert "torch.distributed.run" not in unit_command("ci", "/r", "white-mse:0", cpu[0])


# ------------------------------------------------------------------------------------------ 2 ranks
def test_two_gloo_ranks_take_the_single_process_steps(single, tmp_path):
    out = _finish(_torchrun(2, [str(Path(__file__)), str(tmp_path)]))
    assert out.count("\n  arm = ") == 1  # the config printed once
    assert "keeps rows 0:16" in out and "keeps rows 16:32" in out  # seeds and shard stated by each rank
    _assert_same_run(tmp_path / "pusht", single)
    ref = _conwip_run(tmp_path / "conwip_single")
    ddp = torch.load(tmp_path / "conwip.pt", weights_only=False)
    for name in ("infdiff", "lstm"):
        for k, v in ref[name]["weights"].items():
            torch.testing.assert_close(ddp[name]["weights"][k], v, **TOL, msg=f"{name}.{k}")
        torch.testing.assert_close(torch.tensor(ddp[name]["history"]["val"]),
                                   torch.tensor(ref[name]["history"]["val"]), **TOL)


def test_a_killed_two_rank_run_resumes_to_the_same_result(single, tmp_path):
    work = tmp_path / "killed"
    # niced, so that this process notices the first checkpoint at once even on busy cores
    p = _torchrun(2, ["-m", "bkediff_minimal", *TRAIN_ARGS, "--out", str(tmp_path / "p.pt"), "--workdir", str(work)],
                  niceness=10)
    t0 = time.time()
    while not (work / "ckpt.pt").exists():  # kill the job (every process, SIGKILL) after its first checkpoint
        assert p.poll() is None and time.time() - t0 < 120, p.communicate()[0][-3000:]
        time.sleep(0.005)
    for pid in _children(p.pid):
        os.kill(pid, signal.SIGKILL)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate()
    step = _state(work)["step"]
    assert 0 < step < STEPS and not (work / "policy.pt").exists(), f"not killed mid-run (step {step})"
    shutil.copytree(work, tmp_path / "resume1")

    out = _finish(_torchrun(2, ["-m", "bkediff_minimal", *TRAIN_ARGS, "--out", str(tmp_path / "p.pt"),
                                "--workdir", str(work)]))
    assert f"resuming at step {_state(tmp_path / 'resume1')['step']}" in out
    _assert_same_run(work, single)

    from bkediff_minimal.pusht.train import train_policy  # the same checkpoint resumed by one process

    train_policy(_train_cfg(), tmp_path / "resume1", show_progress=False)
    _assert_same_run(tmp_path / "resume1", single)
    hist = json.loads((tmp_path / "p.pt.history.json").read_text())
    assert hist["step"] == STEPS


if __name__ == "__main__":
    sys.exit(_worker(sys.argv[1]))


def test_image_policy_on_two_gloo_ranks_takes_the_single_process_steps(tmp_path):
    """The paper profile's path for images (data parallel, encoder inside the DDP module, every rank cropping its
    shard as one process crops the whole batch), at ci size on a small demonstration file: the same weights."""
    from bkediff_minimal.experiments.artifacts import atomic_savez
    from bkediff_minimal.pusht import dataset
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    demos = dataset.subset(dataset.load(), range(8))
    path = tmp_path / "demos.npz"
    atomic_savez(path, **{k: v for k, v in demos.items() if k != "meta"}, meta=np.array(json.dumps(demos["meta"])))
    args = ["pusht-train", "--profile", "ci", "--obs", "image", "--arm", "colored-cm", "--steps", "6",
            "--no-progress", "--device", "cpu", "--dataset", str(path)]
    _finish(_torchrun(2, ["-m", "bkediff_minimal", *args, "--out", str(tmp_path / "p.pt"), "--workdir",
                          str(tmp_path / "ddp")]), timeout=300)
    cfg = PolicyTrainConfig.for_profile("ci", obs="image", arm="colored-cm", steps=6, dataset=str(path))
    train_policy(cfg, tmp_path / "one", show_progress=False)
    a, b = _state(tmp_path / "ddp"), _state(tmp_path / "one")
    assert a["step"] == b["step"] == 6 and torch.equal(a["crop_generator"], b["crop_generator"])
    for k in ("train_loss", "val_mse", "ema_val_mse"):
        torch.testing.assert_close(torch.tensor(a["history"][k]), torch.tensor(b["history"][k]), **TOL)
    # the U-Net's weights to float rounding; the encoder as a function: a spatial softmax ignores a constant added
    # to its maps, so the biases before it get round-off gradients, which Adam's normalized step turns into
    # lr-sized moves that differ between one process and two ranks without changing what the encoder computes
    from bkediff_minimal.pusht.policy import DiffusionPolicy

    pa, pb = DiffusionPolicy.load(tmp_path / "p.pt"), DiffusionPolicy.load(tmp_path / "one" / "policy.pt")
    for k, v in pb.model.unet.state_dict().items():
        torch.testing.assert_close(pa.model.unet.state_dict()[k], v, **TOL, msg=k)
    frames = torch.rand(4, 2, 3, 96, 96, generator=torch.Generator().manual_seed(0))
    pos = torch.zeros(4, 2, 2)
    with torch.no_grad():
        torch.testing.assert_close(pa.model.encode(frames, pos), pb.model.encode(frames, pos), rtol=1e-3, atol=1e-4)
