"""Bad input never hangs, corrupts or passes silently.

`CLI_CASES` is the table of every command of ``python -m bkediff_minimal`` against every class of bad input: each
row runs the command in a subprocess (all rows side by side, `_results`) and asserts the exit code, one line on
stderr that starts with ``error:`` and names the argument, no traceback, no output left behind, and an end within
`ROW_TIMEOUT_S` (a hang would be killed there and fail its row). `LIB_CASES` does the same for the library's
public API: a specific exception (a ``ValueError`` subclass with the same message format), no NaN result.
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch

from bkediff_minimal.errors import (BudgetExhausted, DivergedError, InputFileError, OutputPathError, UserError,
                                    check_int, check_number, check_output_path)

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "results" / "pusht" / "weights"
ROW_TIMEOUT_S = 90  # a hang is killed here (with its pool workers) and fails its row
ROW_CPU_MAX_S = 10  # "ends within a few seconds": a row's own CPU time (a torch import is ~3 s of it)


# ---------------------------------------------------------------------------------------------- fixtures
def _synthetic_demos(n_episodes: int = 8, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    lens = rng.integers(20, 40, n_episodes)
    n = int(lens.sum())
    states = np.empty((n, 5), dtype=np.float32)
    states[:, :4] = np.clip(256 + np.cumsum(rng.normal(0, 8, (n, 4)), 0), 20, 490)
    states[:, 4] = rng.uniform(0, 2 * np.pi, n)
    actions = np.clip(states[:, :2] + rng.normal(0, 5, (n, 2)), 0, 512).astype(np.float32)
    return dict(states=states, actions=actions, episode_ends=np.cumsum(lens))


def _tiny_policy(path: Path, prediction: str = "eta") -> Path:
    from bkediff_minimal.pusht.policy import DiffusionPolicy

    d = _synthetic_demos()
    torch.manual_seed(0)
    p = DiffusionPolicy(down_dims=(8, 16), diffusion_step_embed_dim=8, sampler="ddim", num_inference_steps=2,
                        prediction=prediction)
    p.fit_normalizers(d["states"], d["actions"])
    return p.save(path)


def _make_files(root: Path) -> dict[str, Path]:
    """Inputs of the table: good ones (a tiny policy, a small dataset) and broken ones of every kind."""
    f = {}
    root.mkdir(parents=True, exist_ok=True)
    f["policy"] = _tiny_policy(root / "tiny.pt")
    raw = f["policy"].read_bytes()
    (root / "trunc.pt").write_bytes(raw[: len(raw) // 3])
    f["trunc"] = root / "trunc.pt"
    (root / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    f["random"] = root / "random.pt"
    (root / "empty.pt").write_bytes(b"")
    f["empty"] = root / "empty.pt"
    torch.save({"w": torch.zeros(3)}, root / "notpolicy.pt")
    sd = torch.load(f["policy"], weights_only=True)  # a policy whose first weight matrix has another shape
    sd[next(k for k, v in sd.items() if getattr(v, "ndim", 0) == 2)] = torch.zeros(3, 3)
    torch.save(sd, root / "wrongshape.pt")
    f["wrongshape"] = root / "wrongshape.pt"
    f["notpolicy"] = root / "notpolicy.pt"
    d = _synthetic_demos()
    np.savez(root / "demos.npz", **d, meta=np.array(json.dumps({"synthetic": True})))
    f["demos"] = root / "demos.npz"
    (root / "random.npz").write_bytes(np.random.default_rng(1).bytes(4096))
    f["random_npz"] = root / "random.npz"
    np.savez(root / "other.npz", foo=np.arange(3))
    f["other_npz"] = root / "other.npz"
    (root / "afile").write_text("a file, not a folder")
    f["afile"] = root / "afile"
    # shipped weights for pusht-switch: colored-cm truncated, colored-mse intact
    w = root / "results_trunc" / "pusht" / "weights"
    w.mkdir(parents=True)
    cm = (WEIGHTS / "colored-cm.pt").read_bytes() if (WEIGHTS / "colored-cm.pt").exists() else raw
    (w / "colored-cm.pt").write_bytes(cm[: len(cm) // 2])
    _tiny_policy(w / "colored-mse.pt")
    (root / "results_empty").mkdir()
    # where weights belong: a text file starting with a pickle opcode; a policy whose spec_json is a string
    (root / "text.pt").write_text("this is not a policy")
    f["text_pt"] = root / "text.pt"
    sd = torch.load(f["policy"], weights_only=True)
    torch.save({**sd, "spec_json": "not the spec's bytes"}, root / "strspec.pt")
    f["strspec"] = root / "strspec.pt"
    # demonstrations with NaN states, and with episode_ends that go down
    bad = dict(d, states=d["states"].copy())
    bad["states"][3, 1] = np.nan
    np.savez(root / "nan_demos.npz", **bad, meta=np.array(json.dumps({"synthetic": True})))
    f["nan_demos"] = root / "nan_demos.npz"
    ends = d["episode_ends"].copy()
    ends[[0, 1]] = ends[[1, 0]]
    np.savez(root / "ends_demos.npz", **dict(d, episode_ends=ends), meta=np.array(json.dumps({"synthetic": True})))
    f["ends_demos"] = root / "ends_demos.npz"
    return f


# --------------------------------------------------------------------------------------------- the table
# (id, argv, extra env, expected exit code, text the error line must contain, outputs that must not exist)
# Paths: {tmp} the row's own folder (its working directory), {f:name} a file of `_make_files`.
E = {}
PT = "pusht-train --profile ci --no-progress --dataset {f:demos} --out {tmp}/p.pt"
PE = "pusht-policy-eval --episodes 2 --max-steps 8 --workers 2 --out {tmp}/s.json"
OUT_T = ("{tmp}/p.pt", "{tmp}/p.pt.work", "{tmp}/p.pt.history.json")
CLI_CASES = [
    # pusht-policy-eval: bad policy files with 2 workers (used to hang), bad numbers, unwritable output
    ("eval-policy-missing", PE + " --policy {tmp}/nope.pt", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-truncated", PE + " --policy {f:trunc}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-random-bytes", PE + " --policy {f:random}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-empty", PE + " --policy {f:empty}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-not-a-policy", PE + " --policy {f:notpolicy}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-folder", PE + " --policy {tmp}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-wrong-shape", PE + " --policy {f:wrongshape}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-episodes-0", PE + " --policy {f:policy} --episodes 0", E, 2, "--episodes", ("{tmp}/s.json",)),
    ("eval-max-steps-0", PE + " --policy {f:policy} --max-steps 0", E, 2, "--max-steps", ("{tmp}/s.json",)),
    ("eval-workers-0", PE + " --policy {f:policy} --workers 0", E, 2, "--workers", ("{tmp}/s.json",)),
    ("eval-seed-negative", PE + " --policy {f:policy} --seed-start -1", E, 2, "--seed-start", ("{tmp}/s.json",)),
    ("eval-seed-too-large", PE + " --policy {f:policy} --seed-start 4294967295", E, 2, "--seed-start",
     ("{tmp}/s.json",)),
    ("eval-inference-steps-0", PE + " --policy {f:policy} --inference-steps 0", E, 2, "--inference-steps",
     ("{tmp}/s.json",)),
    ("eval-sampler-bogus", PE + " --policy {f:policy} --sampler bogus", E, 2, "--sampler", ("{tmp}/s.json",)),
    ("eval-out-unwritable", "pusht-policy-eval --episodes 2 --max-steps 8 --policy {f:policy} --out {f:afile}/s.json",
     E, 2, "--out", ()),
    ("eval-episodes-not-int", PE + " --policy {f:policy} --episodes 2.5", E, 2, "--episodes", ("{tmp}/s.json",)),
    ("eval-env-bogus", PE + " --policy {f:policy} --env gym", E, 2, "--env", ("{tmp}/s.json",)),
    ("eval-batch-0", PE + " --policy {f:policy} --batch 0", E, 2, "--batch", ("{tmp}/s.json",)),
    ("eval-ddim-eta-2", PE + " --policy {f:policy} --sampler ddim --ddim-eta 2", E, 2, "--ddim-eta",
     ("{tmp}/s.json",)),
    ("eval-ddim-eta-with-ddpm", PE + " --policy {f:policy} --sampler ddpm --ddim-eta 1", E, 2, "--ddim-eta",
     ("{tmp}/s.json",)),
    # pusht-evaluate (expert / random)
    ("evaluate-episodes-0", "pusht-evaluate --episodes 0", E, 2, "--episodes", ()),
    ("evaluate-seed-negative", "pusht-evaluate --seed-start -3", E, 2, "--seed-start", ()),
    ("evaluate-workers-1000", "pusht-evaluate --workers 1000", E, 2, "--workers", ()),
    ("evaluate-policy-bogus", "pusht-evaluate --policy bogus", E, 2, "--policy", ()),
    # pusht-dataset: a budget the expert cannot meet (used to retry forever), bad numbers, unwritable output
    ("dataset-budget-unmeetable", "pusht-dataset --episodes 2 --max-steps 5 --workers 2 --out {tmp}/d.npz", E, 2,
     "--max-steps", ("{tmp}/d.npz",)),
    ("dataset-episodes-0", "pusht-dataset --episodes 0 --out {tmp}/d.npz", E, 2, "--episodes", ("{tmp}/d.npz",)),
    ("dataset-max-steps-negative", "pusht-dataset --max-steps -3 --out {tmp}/d.npz", E, 2, "--max-steps",
     ("{tmp}/d.npz",)),
    ("dataset-workers-0", "pusht-dataset --workers 0 --out {tmp}/d.npz", E, 2, "--workers", ("{tmp}/d.npz",)),
    ("dataset-out-unwritable", "pusht-dataset --episodes 1 --out {f:afile}/d.npz", E, 2, "--out", ()),
    ("dataset-out-is-folder", "pusht-dataset --episodes 1 --out {tmp}", E, 2, "--out", ()),
    # the shipped demonstrations are written only when named: no --out, or an empty one, is refused
    ("dataset-out-missing", "pusht-dataset --episodes 1", E, 2, "--out", ()),
    ("dataset-out-empty", "pusht-dataset --episodes 1 --out ''", E, 2, "--out", ()),
    # pusht-train: every argument, the dataset, outputs; stopped early without --save-partial
    ("train-arm-bogus", PT + " --arm bogus", E, 2, "--arm", OUT_T),
    ("train-alpha-2", PT + " --arm colored-mixed --alpha 2", E, 2, "--alpha", OUT_T),
    ("train-alpha-nan", PT + " --arm colored-mixed --alpha nan", E, 2, "--alpha", OUT_T),
    ("train-arm-alpha-suffix-2", PT + " --arm colored-mixed2", E, 2, "--arm", OUT_T),
    ("train-steps-0", PT + " --steps 0", E, 2, "--steps", OUT_T),
    ("train-seed-negative", PT + " --seed -1", E, 2, "--seed", OUT_T),
    ("train-batch-size-0", PT + " --batch-size 0", E, 2, "--batch-size", OUT_T),
    ("train-stop-after-negative", PT + " --stop-after -1", E, 2, "--stop-after", OUT_T),
    ("train-stop-after-0", PT + " --stop-after 0", E, 2, "--stop-after", OUT_T),
    ("train-max-minutes-negative", PT + " --max-minutes -1", E, 2, "--max-minutes", OUT_T),
    ("train-max-minutes-nan", PT + " --max-minutes nan", E, 2, "--max-minutes", OUT_T),
    ("train-max-minutes-inf", PT + " --max-minutes inf", E, 2, "--max-minutes", OUT_T),
    ("train-threads-0", PT + " --threads 0", E, 2, "--threads", OUT_T),
    ("train-profile-bogus", PT + " --profile bogus", E, 2, "--profile", OUT_T),
    ("train-env-profile-bogus", "pusht-train --no-progress --out {tmp}/p.pt", {"BKEDIFF_PROFILE": "bogus"}, 2,
     "BKEDIFF_PROFILE", OUT_T),
    ("train-dataset-missing", "pusht-train --profile ci --no-progress --dataset {tmp}/nope.npz --out {tmp}/p.pt", E, 2,
     "--dataset", OUT_T),
    ("train-dataset-random-bytes", "pusht-train --profile ci --no-progress --dataset {f:random_npz} --out {tmp}/p.pt",
     E, 2, "--dataset", OUT_T),
    ("train-dataset-wrong-arrays", "pusht-train --profile ci --no-progress --dataset {f:other_npz} --out {tmp}/p.pt",
     E, 2, "--dataset", OUT_T),
    ("train-n-demos-too-many", PT + " --n-demos 1000", E, 2, "--n-demos", OUT_T),
    # image policies: the observation kind, the encoder, demonstrations without frames or seeds, a missing zarr
    ("train-obs-bogus", PT + " --obs pixels", E, 2, "--obs", OUT_T),
    ("train-encoder-without-image", PT + " --encoder resnet18", E, 2, "--encoder", OUT_T),
    ("train-image-no-seeds", PT + " --obs image", E, 2, "--dataset", OUT_T),
    ("train-image-zarr-missing", "pusht-train --profile ci --obs image --no-progress --dataset {tmp}/none.zarr "
     "--out {tmp}/p.pt", E, 2, "--dataset", OUT_T),
    ("train-out-unwritable", "pusht-train --profile ci --no-progress --dataset {f:demos} --out {f:afile}/p.pt", E, 2,
     "--out", ()),
    ("train-workdir-unwritable", PT + " --workdir {f:afile}/w", E, 2, "--workdir", OUT_T),
    ("train-stopped-early", PT + " --steps 6 --stop-after 3", E, 3, "--stop-after",
     ("{tmp}/p.pt", "{tmp}/p.pt.history.json")),
    # pusht-study
    ("study-jobs-0", "pusht-study --profile ci --jobs 0 --root {tmp}/study", E, 2, "--jobs", ("{tmp}/study",)),
    ("study-obs-bogus", "pusht-study --profile ci --obs pixels --root {tmp}/study", E, 2, "--obs", ("{tmp}/study",)),
    ("study-max-minutes-nan", "pusht-study --profile ci --max-minutes nan --root {tmp}/study", E, 2, "--max-minutes",
     ("{tmp}/study",)),
    ("study-profile-bogus", "pusht-study --profile bogus", E, 2, "--profile", ()),
    ("study-units-bogus", "pusht-study --profile ci --units white-mse:0,bogus:1 --root {tmp}/study", E, 2, "--units",
     ("{tmp}/study",)),
    ("study-units-empty", "pusht-study --profile ci --units , --root {tmp}/study", E, 2, "--units", ("{tmp}/study",)),
    ("protocol-units-bogus", "pusht-protocol --profile ci --units bogus", E, 2, "--units", ()),
    ("protocol-units-empty", "pusht-protocol --profile ci --units ,", E, 2, "--units", ()),
    # pusht-switch: a truncated shipped weight with 2 workers (used to hang), missing weights, bad profile
    ("switch-weights-truncated", "pusht-switch --profile ci", {"BKEDIFF_RESULTS": "{f:results_trunc}"}, 2,
     "colored-cm.pt", ()),
    ("switch-weights-missing", "pusht-switch --profile ci", {"BKEDIFF_RESULTS": "{f:results_empty}"}, 2,
     "colored-cm.pt", ()),
    ("switch-profile-bogus", "pusht-switch --profile bogus", E, 2, "--profile", ()),
    ("protocol-profile-bogus", "pusht-protocol --profile bogus", E, 2, "--profile", ()),
    ("protocol-env-profile-bogus", "pusht-protocol", {"BKEDIFF_PROFILE": "bogus"}, 2, "BKEDIFF_PROFILE", ()),
    # hj-envelope: horizons that never end or give NaN, grids that silently truncate
    ("hj-horizon-inf", "hj-envelope --horizon inf", E, 2, "--horizon", ()),
    ("hj-horizon-1e9", "hj-envelope --horizon 1e9", E, 2, "--horizon", ()),
    ("hj-horizon-nan", "hj-envelope --horizon nan", E, 2, "--horizon", ()),
    ("hj-horizon-negative", "hj-envelope --horizon -1", E, 2, "--horizon", ()),
    ("hj-n-not-int", "hj-envelope --n 3.7", E, 2, "--n", ()),
    ("hj-n-2", "hj-envelope --n 2", E, 2, "--n", ()),
    ("hj-n-huge", "hj-envelope --n 100000", E, 2, "--n", ()),
    ("hj-dynamics-bogus", "hj-envelope --dynamics bogus", E, 2, "--dynamics", ()),
    # CONWIP
    ("conwip-bench-steps-0", "conwip-bench --steps 0", E, 2, "--steps", ()),
    ("conwip-bench-steps-huge", "conwip-bench --steps 1000000000000", E, 2, "--steps", ()),
    ("conwip-bench-seed-negative", "conwip-bench --seed -1", E, 2, "--seed", ()),
    ("conwip-forecast-profile-bogus", "conwip-forecast --profile bogus", E, 2, "--profile", ()),
    ("conwip-detect-env-profile-bogus", "conwip-detect", {"BKEDIFF_PROFILE": "bogus"}, 2, "BKEDIFF_PROFILE", ()),
    # report, canary, the top level
    ("report-profile-bogus", "report --profile bogus", E, 2, "--profile", ()),
    ("report-env-profile-bogus", "report", {"BKEDIFF_PROFILE": "bogus"}, 2, "BKEDIFF_PROFILE", ()),
    ("claims-profile-bogus", "claims --profile bogus", E, 2, "--profile", ()),
    ("claims-env-profile-bogus", "claims", {"BKEDIFF_PROFILE": "bogus"}, 2, "BKEDIFF_PROFILE", ()),
    ("execute-jobs-0", "execute --jobs 0 --cache {tmp}/c", E, 2, "--jobs", ("{tmp}/c",)),
    ("execute-timeout-0", "execute --timeout 0 --cache {tmp}/c", E, 2, "--timeout", ("{tmp}/c",)),
    ("execute-profile-bogus", "execute --profile bogus --cache {tmp}/c", E, 2, "--profile", ("{tmp}/c",)),
    ("execute-env-profile-bogus", "execute --cache {tmp}/c", {"BKEDIFF_PROFILE": "bogus"}, 2, "BKEDIFF_PROFILE",
     ("{tmp}/c",)),
    ("execute-chapters-bogus", "execute --chapters no_such_chapter --cache {tmp}/c", E, 2, "--chapters",
     ("{tmp}/c",)),
    ("execute-cache-a-file", "execute --profile ci --chapters 00_intro --cache {f:afile}", E, 2, "--cache", ()),
    ("execute-times-in-a-file", "execute --profile ci --chapters 00_intro --cache {tmp}/c --times {f:afile}/t.json",
     E, 2, "--times", ("{tmp}/c",)),
    ("canary-record-bogus", "canary --record bogus", E, 2, "--record", ()),
    ("canary-tree-without-record", "canary --tree {tmp}", E, 2, "--tree", ()),
    ("canary-measure-bogus", "canary --measure-tolerances bogus", E, 2, "--measure-tolerances", ()),
    ("canary-measure-with-record", "canary --measure-tolerances --record pusht", E, 2, "--measure-tolerances", ()),
    ("command-unknown", "no-such-command", E, 2, "no-such-command", ()),
    # argparse's own refusals, through its hooks (cli.ArgumentParser): an unknown option, a value missing, a
    # required option missing, a list with one bad item
    ("eval-option-unknown", PE + " --policy {f:policy} --bogus 3", E, 2, "--bogus", ("{tmp}/s.json",)),
    ("eval-policy-no-value", PE + " --policy", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-not-given", PE, E, 2, "--policy", ("{tmp}/s.json",)),
    ("hj-horizon-one-bad", "hj-envelope --horizon 1 x", E, 2, "--horizon", ()),
    # crafted weights, device typos, unusable demonstrations, options checked before the study starts
    ("eval-policy-text-file", PE + " --policy {f:text_pt}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("eval-policy-spec-a-string", PE + " --policy {f:strspec}", E, 2, "--policy", ("{tmp}/s.json",)),
    ("train-device-bogus", PT + " --device bogus", E, 2, "--device", OUT_T),
    ("train-device-cpu-x", PT + " --device cpu:x", E, 2, "--device", OUT_T),
    ("train-dataset-nan-states", PT.replace("{f:demos}", "{f:nan_demos}"), E, 2, "--dataset", OUT_T),
    ("train-dataset-ends-down", PT.replace("{f:demos}", "{f:ends_demos}"), E, 2, "--dataset", OUT_T),
    ("study-gpus-negative", "pusht-study --profile ci --gpus -1 --root {tmp}/study", E, 2, "--gpus", ()),
    ("study-compare-missing-root", "pusht-study --profile full --compare-recorded --root {tmp}/nothing", E, 2,
     "--root", ()),
]


def _fill(text: str, tmp: Path, files: dict) -> str:
    out = text.replace("{tmp}", str(tmp))
    for k, v in files.items():
        out = out.replace("{f:" + k + "}", str(v))
    return out


def _run_row(case, root: Path, files: dict, base_env: dict, extra_args=()) -> dict:
    """Run one row in a subprocess; returns exit code ('timeout' if killed), stdout, stderr, wall and CPU seconds
    (the CPU of the command itself, measured with wait4: on a loaded machine the wall time says little)."""
    rid, argv, env_extra, *_ = case
    tmp = root / rid
    tmp.mkdir(parents=True, exist_ok=True)
    env = dict(base_env, **{k: _fill(v, tmp, files) for k, v in env_extra.items()})
    cmd = [sys.executable, "-m", "bkediff_minimal", *shlex.split(_fill(argv, tmp, files)), *extra_args]
    logs = root / f"{rid}.log"
    logs.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    with open(logs / "out", "w") as fo, open(logs / "err", "w") as fe:
        p = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=fo, stderr=fe, start_new_session=True)
        timer = threading.Timer(ROW_TIMEOUT_S, lambda: os.killpg(p.pid, signal.SIGKILL))
        timer.start()
        try:
            _, status, usage = os.wait4(p.pid, 0)
        finally:
            timer.cancel()
        p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    rc = "timeout" if p.returncode == -signal.SIGKILL and wall >= ROW_TIMEOUT_S - 1 else p.returncode
    return dict(rc=rc, stdout=(logs / "out").read_text(), stderr=(logs / "err").read_text(), wall=wall,
                cpu=usage.ru_utime + usage.ru_stime, tmp=tmp)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    """Every row of `CLI_CASES`, run side by side (3 at a time on 2 cores: most rows wait on imports)."""
    root = tmp_path_factory.mktemp("bad_input")
    files = _make_files(root / "files")
    files["results_trunc"] = root / "files" / "results_trunc"
    files["results_empty"] = root / "files" / "results_empty"
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("BKEDIFF_")}
    base_env.update(BKEDIFF_PROGRESS="0", BKEDIFF_ARTIFACTS=str(root / "artifacts"),
                    BKEDIFF_RESULTS=str(root / "results"), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=3) as ex:
        futures = {c[0]: ex.submit(_run_row, c, root / "rows", files, base_env) for c in CLI_CASES}
        results = {k: f.result() for k, f in futures.items()}
    results["_wall"] = time.perf_counter() - t0
    results["_files"], results["_env"], results["_root"] = files, base_env, root
    return results


@pytest.mark.parametrize("case", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_command_refuses_bad_input(table, case):
    rid, argv, _, code, names, leftovers = case
    r = table[rid]
    assert r["rc"] != "timeout", f"{rid}: no end within {ROW_TIMEOUT_S} s (a hang); stderr: {r['stderr'][-500:]}"
    lines = [ln for ln in r["stderr"].splitlines() if ln.strip()]
    assert r["rc"] == code, f"{rid}: exit {r['rc']}, expected {code}; stderr: {r['stderr'][-800:]}"
    assert "Traceback" not in r["stderr"] + r["stdout"], f"{rid}: a traceback\n{r['stderr'][-2000:]}"
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{rid}: not one error line: {lines[:5]}"
    if code == 2:  # a refusal comes before any work, so before the config printout (exit 3: stopped during work)
        assert not r["stdout"].strip(), f"{rid}: printed before refusing: {r['stdout'][:300]}"
    assert names in lines[0], f"{rid}: the message does not name {names!r}: {lines[0]}"
    for p in leftovers:
        assert not Path(_fill(p, r["tmp"], table["_files"])).exists(), f"{rid}: left {p} behind"
    assert r["cpu"] < ROW_CPU_MAX_S, f"{rid}: took {r['cpu']:.1f} s of CPU"


def test_messages_follow_the_format(table):
    """``error: <what> (<argument> = <value>; expected <range>)`` for every argument error the package raises."""
    import re

    fmt = re.compile(r"^error: .+ \(([^;=]+?)( = .+)?; expected .+\)$")
    for case in CLI_CASES:
        line = table[case[0]]["stderr"].strip()
        if case[0] == "command-unknown":
            continue
        assert fmt.match(line), f"{case[0]}: {line}"


def test_usage_errors_come_from_argparse_hooks_not_from_its_text():
    """The parser converts and range-checks through ``type=`` (`cli.Converter`) and reads argparse's structured
    `ArgumentError`; it parses no argparse message and touches no private attribute."""
    import argparse
    import ast

    from bkediff_minimal import cli

    tree = ast.parse(Path(cli.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    private = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr.startswith("_")
               and not n.attr.startswith("__")}
    assert "re" not in imported and not private, (imported, private)
    conv = cli.Converter(int, (1, 2))
    assert conv("2") == 2
    for text, expected in (("x", "expected an integer"), ("3", "expected one of 1, 2")):
        with pytest.raises(argparse.ArgumentTypeError, match=expected):
            conv(text)


def test_debug_flag_and_variable_show_the_traceback(table):
    case = next(c for c in CLI_CASES if c[0] == "hj-horizon-nan")
    root, files, env = table["_root"], table["_files"], table["_env"]
    r = _run_row(("debug-flag",) + case[1:], root / "rows", files, env, extra_args=["--debug"])
    assert r["rc"] != 0 and "Traceback" in r["stderr"] and "UserError" in r["stderr"]
    r = _run_row(("debug-env", case[1], {"BKEDIFF_DEBUG": "1"}) + case[3:], root / "rows", files, env)
    assert r["rc"] != 0 and "Traceback" in r["stderr"]


def test_stopped_training_saves_a_partial_policy_only_when_asked(table):
    from bkediff_minimal.pusht.policy import DiffusionPolicy

    root, files, env = table["_root"], table["_files"], table["_env"]
    stopped = table["train-stopped-early"]
    assert (stopped["tmp"] / "p.pt.work" / "ckpt.pt").exists()  # the checkpoint stays, to resume from
    case = ("train-save-partial", PT + " --steps 6 --stop-after 3 --save-partial", E)
    r = _run_row(case, root / "rows", files, env)
    assert r["rc"] == 0, r["stderr"][-1000:]
    spec = DiffusionPolicy.read_spec(r["tmp"] / "p.pt")
    assert spec.meta["partial"] == {"step": 3, "steps": 6}
    assert "PARTIAL" in r["stdout"]
    # evaluating it says so (one warning line), and the run completes
    ev = _run_row(("eval-partial", f"pusht-policy-eval --policy {r['tmp'] / 'p.pt'} --episodes 1 --max-steps 4 "
                   "--workers 1", E), root / "rows", files, env)
    assert ev["rc"] == 0 and "partly trained" in ev["stderr"], ev["stderr"][-500:]


def test_every_row_ends_quickly(table):
    rows = {k: v for k, v in table.items() if not k.startswith("_")}
    slow = {k: round(v["cpu"], 1) for k, v in rows.items() if v["cpu"] > ROW_CPU_MAX_S}
    assert not slow, slow
    print(f"{len(rows)} rows in {table['_wall']:.1f} s wall, {sum(v['cpu'] for v in rows.values()):.1f} s CPU")


# --------------------------------------------------------------------------------------- library checks
def _env_huge_action():
    from bkediff_minimal.pusht.env import PushTEnv

    env = PushTEnv()
    env.reset(seed=0)
    for a in ([1e308, 1e308], [-1e308, 5.0], [3e4, -2e6]):
        obs, r, *_ = env.step(a)
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
    env.step([np.nan, 0.0])


def _line_inf():
    from bkediff_minimal.conwip.line import LineConfig, simulate_line

    simulate_line(LineConfig(arrival_rate=float("inf")), 100, 0)


def _line(**kw):
    from bkediff_minimal.conwip.line import LineConfig

    return lambda: LineConfig(**kw)


def _grid(lo, hi, shape):
    from bkediff_minimal.hj.grid import Grid

    return lambda: Grid(lo, hi, shape)


def _cfg(mod, cls, **kw):
    import importlib

    return lambda: getattr(importlib.import_module(mod), cls)(**kw)


def _envelope(h):
    from bkediff_minimal.hj.dispatch import envelope

    return lambda: envelope([h], n=11)


def _singular_noise():
    from bkediff_minimal.noise import GaussianNoise

    GaussianNoise(np.diag([1.0, 0.0, 1.0]))


def _predict(obs_value):
    def f():
        from bkediff_minimal.pusht.policy import DiffusionPolicy

        p = DiffusionPolicy.load(_tiny_policy(Path(os.environ["BKEDIFF_ARTIFACTS"]) / "p.pt"))
        p.predict_action(np.full((2, 5), obs_value))
    return f


def _train_lr_1e8():
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    cfg = PolicyTrainConfig.for_profile("ci", lr=1e8, steps=8, warmup_steps=0, n_demos=4, n_val_episodes=2,
                                        n_val_windows=16, batch_size=8, down_dims=(8, 16), diffusion_step_embed_dim=8)
    work = Path(os.environ["BKEDIFF_ARTIFACTS"]) / "lr"
    try:
        train_policy(cfg, work, data=_synthetic_demos(), show_progress=False)
    finally:
        assert not (work / "policy.pt").exists()  # no NaN policy written


def _train_budget(**kw):
    def f():
        from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

        cfg = PolicyTrainConfig.for_profile("ci", n_demos=4, n_val_episodes=2, n_val_windows=16, batch_size=8)
        train_policy(cfg, Path(os.environ["BKEDIFF_ARTIFACTS"]) / "w", data=_synthetic_demos(), show_progress=False,
                     **kw)
    return f


def _dataset_budget():
    from bkediff_minimal.pusht import dataset

    path = Path(os.environ["BKEDIFF_ARTIFACTS"]) / "d.npz"
    try:
        dataset.generate(n_episodes=2, max_steps=5, n_workers=1, path=path, max_failures=3)
    finally:
        assert not path.exists() and not list(path.parent.glob(".d.npz*"))


def _dataset_load_random():
    from bkediff_minimal.pusht import dataset

    path = Path(os.environ["BKEDIFF_ARTIFACTS"]) / "r.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.random.default_rng(0).bytes(2048))
    dataset.load(path)


def _load_truncated_policy():
    from bkediff_minimal.pusht.policy import DiffusionPolicy

    p = _tiny_policy(Path(os.environ["BKEDIFF_ARTIFACTS"]) / "t.pt")
    p.write_bytes(p.read_bytes()[:500])
    DiffusionPolicy.load(p)


def _evaluate_failing_factory():
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import policy_factory

    evaluate(policy_factory("/nonexistent/policy.pt"), PushTEvalConfig(n_episodes=4, max_steps=5, n_workers=2))


def _evaluate_bad_seed():
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, RandomPolicy, evaluate

    evaluate(RandomPolicy, PushTEvalConfig(n_episodes=2, max_steps=5, n_workers=1, seed_start=-1))


LIB_CASES = [
    ("env-step-huge-then-nan", _env_huge_action, UserError, "action"),
    ("line-arrival-inf", _line_inf, UserError, "arrival_rate"),
    ("line-arrival-nan", _line(arrival_rate=float("nan")), UserError, "arrival_rate"),
    ("line-other-rates-nan", _line(other_rates=(1.0, float("nan"), 1.0, 1.0, 1.0)), UserError, "other_rates"),
    ("line-gamma-inf", _line(gamma_shape=float("inf")), UserError, "gamma_shape"),
    ("grid-nan-bound", _grid((0.0, float("nan")), (1.0, 1.0), (5, 5)), UserError, "lo"),
    ("grid-inf-bound", _grid((0.0, 0.0), (1.0, float("inf")), (5, 5)), UserError, "hi"),
    ("grid-shape-3.7", _grid((0.0,), (1.0,), (3.7,)), UserError, "shape"),
    ("forecast-config-nan", _cfg("bkediff_minimal.conwip.configs", "ForecastConfig", lr=float("nan")), UserError,
     "lr"),
    ("forecast-config-length-inf", _cfg("bkediff_minimal.conwip.configs", "ForecastConfig",
                                        length_scale=float("inf")), UserError, "length_scale"),
    ("toy-config-nan", _cfg("bkediff_minimal.toy", "ToyDiffusionConfig", length_scale=float("nan")), UserError,
     "length_scale"),
    ("filter-config-nan", _cfg("bkediff_minimal.hj.line_filter", "FilterConfig", margin=float("nan")), UserError,
     "margin"),
    ("envelope-config-nan", _cfg("bkediff_minimal.hj.dispatch", "EnvelopeConfig", horizon_max=float("nan")),
     UserError, "horizon_max"),
    ("dispatch-model-nan", _cfg("bkediff_minimal.hj.dispatch", "DispatchModel", mu_c=float("nan")), UserError,
     "mu_c"),
    ("train-config-lr-inf", _cfg("bkediff_minimal.pusht.train", "PolicyTrainConfig", lr=float("inf")), UserError,
     "lr"),
    ("envelope-horizon-inf", _envelope(float("inf")), UserError, "horizon"),
    ("envelope-horizon-nan", _envelope(float("nan")), UserError, "horizon"),
    ("envelope-horizon-1e9", _envelope(1e9), UserError, "horizon"),
    ("noise-singular-factor", _singular_noise, UserError, "diag"),
    ("predict-nan-obs", _predict(np.nan), UserError, "obs_history"),
    ("predict-huge-obs", _predict(1e30), UserError, "obs_history"),
    ("train-lr-1e8-diverges", _train_lr_1e8, DivergedError, "at step"),
    ("train-stop-after-negative", _train_budget(max_steps_this_call=-1), UserError, "max_steps_this_call"),
    ("train-max-wall-nan", _train_budget(max_wall_s=float("nan")), UserError, "max_wall_s"),
    ("dataset-budget", _dataset_budget, BudgetExhausted, "max_failures = 3"),
    ("dataset-load-random-bytes", _dataset_load_random, InputFileError, "path"),
    ("policy-load-truncated", _load_truncated_policy, ValueError, "truncated"),
    ("evaluate-failing-factory-2-workers", _evaluate_failing_factory, FileNotFoundError, "nonexistent"),
    ("evaluate-seed-negative", _evaluate_bad_seed, UserError, "seed"),
]


@pytest.mark.parametrize("case", LIB_CASES, ids=[c[0] for c in LIB_CASES])
def test_library_refuses_bad_input(case):
    _, fn, exc, text = case
    t0 = time.perf_counter()
    with pytest.raises(exc) as info:
        fn()
    assert text in str(info.value) and "\n" not in str(info.value)
    assert time.perf_counter() - t0 < 30


# ------------------------------------------------------------------------------------------ the helpers
def test_checks_refuse_nan_inf_and_non_integers():
    for v in (float("nan"), float("inf"), -float("inf"), "3", None, True):
        with pytest.raises(UserError):
            check_number("x", v, 0.0)
    assert check_number("x", 0.5, 0.0, 1.0) == 0.5 and check_number("x", np.float32(2), 0.0) == 2.0
    with pytest.raises(UserError, match=r"x is out of range \(x = 0.0; expected a finite number > 0\)"):
        check_number("x", 0.0, 0.0, lo_open=True)
    for v in (3.7, float("nan"), True, "3"):
        with pytest.raises(UserError):
            check_int("n", v, 1)
    assert check_int("n", 3.0, 1) == 3 and check_int("n", np.int64(4), 1) == 4


def test_output_check_leaves_nothing_behind(tmp_path):
    check_output_path("--out", tmp_path / "new" / "deeper" / "x.pt")
    assert list(tmp_path.iterdir()) == []  # parents not created, probe removed
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputPathError, match="--out"):
        check_output_path("--out", tmp_path / "f" / "x.pt")
    with pytest.raises(OutputPathError, match="folder"):
        check_output_path("--out", tmp_path)


def test_user_errors_cross_processes():
    import pickle

    e = pickle.loads(pickle.dumps(InputFileError("file not found", "--policy", "/x.pt", "a policy file")))
    assert type(e) is InputFileError and str(e) == "file not found (--policy = '/x.pt'; expected a policy file)"


# ------------------------------------------------------------------- environment, evaluation, report
def test_environment_dynamics_unchanged_inside_the_clip_box():
    """Clipping starts beyond +-ACTION_LIMIT: actions in and near the arena drive exactly the bare physics."""
    from bkediff_minimal.pusht.env import ACTION_LIMIT, PushTEnv

    rng = np.random.default_rng(3)
    env, bare = PushTEnv(), PushTEnv()
    env.reset(seed=7)
    bare.reset(seed=7)
    for a in rng.uniform(-600, 1100, (40, 2)):
        env.step(a)
        bare.sim.step(a)  # the physics without the environment's checks
        np.testing.assert_array_equal(env.sim.state(), bare.sim.state())
    assert ACTION_LIMIT >= 1e4


class _ThreadProbe:
    """A random policy that reports torch's thread count with every call (as evaluator diagnostics)."""

    def __init__(self):
        from bkediff_minimal.pusht.evaluate import RandomPolicy

        self.inner = RandomPolicy()

    def reset(self, seed=None):
        self.inner.reset(seed)

    def __call__(self, obs):
        return self.inner(obs), {"threads": torch.get_num_threads()}


def test_evaluation_independent_of_the_worker_count():
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        one = evaluate(_ThreadProbe, PushTEvalConfig(n_episodes=2, max_steps=16, n_workers=1))
        two = evaluate(_ThreadProbe, PushTEvalConfig(n_episodes=2, max_steps=16, n_workers=2))
        assert torch.get_num_threads() == 2  # restored after the in-process evaluation
    finally:
        torch.set_num_threads(before)
    threads = {d["threads"] for res in (one, two) for ep in res["diagnostics"] for d in ep}
    assert threads == {1}
    np.testing.assert_array_equal(one["max_reward"], two["max_reward"])
    np.testing.assert_array_equal(one["rewards"], two["rewards"])


def test_report_never_imports_what_a_record_names(tmp_path):
    """A crafted claim record naming an outside module (and traversing paths) imports nothing."""
    mod = tmp_path / "mods"
    mod.mkdir()
    marker = tmp_path / "imported"
    for name in ("evil_claim_module", "bkediff_minimal_evil"):
        (mod / f"{name}.py").write_text(f"open({str(marker)!r}, 'w').write('{name}')\n")
    claims = tmp_path / "artifacts" / "claims" / "ci"
    claims.mkdir(parents=True)
    rec = {"id": "T1", "measured": "x", "value": None, "status": "reproduced", "note": "", "profile": "ci",
           "seeds": [], "experiment": "evil_claim_module", "commit": "x", "time": "x",
           "fingerprint": {"hash": "0", "modules": {"evil_claim_module": "0", "bkediff_minimal_evil": "0",
                                                    "bkediff_minimal.evil_claim_module": "0", "os.path": "0",
                                                    "bkediff_minimal/../evil_claim_module": "0"},
                           "data": {"../../evil_claim_module.py": "0"}}}
    (claims / "T1.json").write_text(json.dumps(rec))
    (claims / "T2.json").write_text("{ not json")
    env = {k: v for k, v in os.environ.items() if not k.startswith("BKEDIFF_")}
    env.update(BKEDIFF_ARTIFACTS=str(tmp_path / "artifacts"), BKEDIFF_RESULTS=str(tmp_path / "results"),
               PYTHONPATH=str(mod), BKEDIFF_PROGRESS="0")
    code = ("import sys\nfrom bkediff_minimal import report\nrows = report.claims_table('ci')\n"
            "bad = [m for m in sys.modules if 'evil' in m]\nprint(rows[0]['status'], bad)\n"
            "sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert not marker.exists()
    assert "stale" in r.stdout  # the record's modules are not today's: marked, not trusted
    assert "T2.json is unreadable" in r.stderr  # a broken record is named in one line, not a traceback
