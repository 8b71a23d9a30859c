"""``python -m bkediff_minimal pusht-study``: the PushT study's plan run unit by unit (resumable, side by side,
across GPUs), its status, its record and the comparison of retrained units with the record (`pusht.study`,
`pusht.study_record`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import UserError, check_int, check_number, check_output_path
from ..experiments import distributed
from ..experiments.config import current_profile
from .cli_checks import PROFILES
from .kinds import OBSERVATIONS
from .study import (
    PushTStudyConfig,
    parse_unit,
    placement,
    plan_status,
    run_plan,
    run_plan_across,
    run_unit,
    study_root,
    unit_name,
)
from .study_record import compare_recorded, format_comparison, record


def _study_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=PROFILES,
                   help="study size (default: BKEDIFF_PROFILE, else book); 'full' is the recorded study")
    p.add_argument("--obs", default="state", choices=OBSERVATIONS,
                   help="the policies' observations: 'state' (default; the recorded state study, results/pusht/) or "
                        "'image' (the vision study, the paper's setting; results/pusht_vision/)")
    p.add_argument("--jobs", type=int, default=1, help="processes working through the plan side by side (1 thread "
                                                       "each; default 1)")
    p.add_argument("--root", default=None, help="work folder (default _artifacts/pusht_study/<profile>, "
                                                "_artifacts/pusht_vision/<profile> with --obs image)")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this many minutes (checkpointed)")
    p.add_argument("--status", action="store_true", help="print the state of every unit of the plan and exit")
    p.add_argument("--record", action="store_true",
                   help="write the finished units as the recorded result under results/pusht/ and exit")
    p.add_argument("--no-record", action="store_true", help="do not record after the plan finishes")
    p.add_argument("--placement", choices=("per-device", "across"), default="per-device",
                   help="per-device: one unit per GPU at a time, every GPU its own worker; across: one unit at a time "
                        "trained data parallel over all GPUs (torchrun). Without a GPU: --jobs CPU workers, or one "
                        "unit across --jobs gloo processes (default per-device)")
    p.add_argument("--gpus", type=int, default=None, help="GPUs to use (default: every visible one; 0: the CPU)")
    p.add_argument("--units", default=None,
                   help="train only these units of the plan, comma-separated <arm>:<seed> (default: the whole plan; "
                        "the study is recorded once every unit of the plan is done)")
    p.add_argument("--compare-recorded", action="store_true",
                   help="compare every finished unit of the work folder with the recorded study (results/pusht/): "
                        "training history and per-episode rewards, and exit")
    p.add_argument("--unit", default=None, help=argparse.SUPPRESS)  # a worker's job: this one unit
    p.add_argument("--device", default=None, help=argparse.SUPPRESS)  # a worker's device


def _plan_subset(cfg, units: str):
    """`cfg` with its plan cut to `units` (comma-separated <arm>:<seed>, each a unit of the plan, in plan order)."""
    import dataclasses


    want = [u.strip() for u in units.split(",") if u.strip()]
    plan = {parse_unit(u): u for u in cfg.plan}
    for u in want:
        try:
            key = parse_unit(u)
        except ValueError:
            key = None
        if key not in plan:
            raise UserError(f"{u!r} is not a unit of the plan", "--units", units,
                            "comma-separated units of the plan: " + ",".join(cfg.plan))
    if not want:
        raise UserError("no unit named", "--units", units, "comma-separated units of the plan, e.g. " + cfg.plan[0])
    keys = {parse_unit(u) for u in want}
    return dataclasses.replace(cfg, plan=tuple(u for k, u in plan.items() if k in keys))


def _study_unit(cfg, root: Path, args: argparse.Namespace) -> int:
    """One unit (``--unit``), in one process or as one rank of a torchrun job (`study.run_plan_across`)."""
    import torch

    try:
        arm, seed = parse_unit(args.unit)
    except ValueError as e:
        raise UserError(str(e), "--unit", args.unit, "<arm>:<seed>, e.g. colored-cm:0") from None
    ctx = distributed.init(args.device or "auto")
    if ctx.device.type == "cpu":
        torch.set_num_threads(1)
    run_unit(cfg, arm, seed, root / unit_name(arm, seed), log=print,
             max_wall_s=None if args.max_minutes is None else 60 * args.max_minutes, device=ctx.device)
    return 0


def _study_run(args: argparse.Namespace) -> int:
    import subprocess
    import sys

    check_int("--jobs", args.jobs, 1, 64)
    if args.max_minutes is not None:
        check_number("--max-minutes", args.max_minutes, 0.0, 1e7, lo_open=True)

    profile = args.profile or current_profile()
    cfg = PushTStudyConfig.for_profile(profile, **({"obs": "image"} if args.obs == "image" else {}))
    root = Path(args.root) if args.root else study_root(profile, cfg.obs)
    work_cfg = cfg if args.units is None else _plan_subset(cfg, args.units)
    if args.compare_recorded:
        if not root.is_dir():  # a mistyped folder must not pass a reproduction check
            raise UserError("no such work folder", "--root", str(root), "the folder a pusht-study run trained in")

        if not any((root / unit_name(*parse_unit(u))).is_dir() for u in cfg.plan):  # before reading the record
            raise UserError("no unit of the recorded study was trained in this folder, so nothing was compared",
                            "--root", str(root), "a work folder holding at least one unit of the recorded plan")
        rows = compare_recorded(cfg, root)
        if not rows:
            raise UserError("no unit of the recorded study was trained in this folder, so nothing was compared",
                            "--root", str(root), "a work folder holding at least one unit of the recorded plan")
        print(format_comparison(rows))
        return 0 if all(r["identical"] for r in rows) else 1
    if args.status:
        for row in plan_status(cfg, root):
            print(f"{row['unit']:24s} {row['state']:8s} {'' if row['step'] is None else 'step ' + str(row['step'])}")
        return 0
    if args.record:
        print(record(cfg, root, profile))
        return 0
    check_output_path("--root", root, directory=True)
    if args.unit is not None:
        return _study_unit(cfg, root, args)
    import torch

    visible = torch.cuda.device_count()  # checked before the config is printed
    gpus = visible if args.gpus is None else check_int("--gpus", args.gpus, 0, visible)
    artifacts = os.environ.get("BKEDIFF_ARTIFACTS")
    if artifacts:
        check_output_path("BKEDIFF_ARTIFACTS", artifacts, directory=True)
    print(cfg.describe(profile))
    if work_cfg is not cfg:
        print(f"units of this call: {', '.join(work_cfg.plan)}")
    print(f"work folder: {root} (rerun the same command to resume; --status shows progress)", flush=True)

    max_wall_s = None if args.max_minutes is None else 60 * args.max_minutes
    workers = [None] if args.device is not None else placement(args.placement, gpus, args.jobs)
    if args.device is not None or (len(workers) == 1 and workers[0].nproc == 1):  # this process works the plan
        device = args.device or workers[0].device
        if device == "cpu":
            torch.set_num_threads(1)
        run_plan(work_cfg, root, max_wall_s=max_wall_s, device=device)
    elif len(workers) == 1:  # --placement across: one unit at a time over all devices
        print(f"placement across: each unit trains on {workers[0].nproc} x {workers[0].device}", flush=True)
        run_plan_across(work_cfg, root, profile, workers[0], max_wall_s=max_wall_s)
    else:  # workers side by side, one per GPU (or --jobs on the CPU)
        if gpus:
            print(f"placement per-device: {len(workers)} workers, one per GPU", flush=True)
        cmd = [sys.executable, "-m", "bkediff_minimal", "pusht-study", "--profile", profile, "--jobs", "1",
               "--root", str(root), "--no-record", "--obs", cfg.obs]
        if args.max_minutes is not None:
            cmd += ["--max-minutes", str(args.max_minutes)]
        if args.units is not None:
            cmd += ["--units", args.units]
        procs = [subprocess.Popen(cmd + ["--device", w.device], env={**os.environ, **w.env}) for w in workers]
        codes = [p.wait() for p in procs]
        if any(codes):
            print(f"worker exit codes {codes}")
            return max(codes)
    if not args.no_record and all(r["state"] == "done" for r in plan_status(cfg, root)):
        print(record(cfg, root, profile))
    return 0


