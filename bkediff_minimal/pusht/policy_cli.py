"""Policy commands: ``python -m bkediff_minimal pusht-train`` and ``pusht-policy-eval``.

    python -m bkediff_minimal pusht-train --arm colored-cm --profile book --out policy.pt
    python -m bkediff_minimal pusht-policy-eval --policy policy.pt --episodes 10 --sampler ddim --inference-steps 10

`pusht-train` prints its config, shows a progress bar, checkpoints into ``<out>.work/`` and, run again with the same
arguments after an interruption, resumes from the checkpoint; at the end it writes the EMA policy to `--out` and
the per-epoch history to ``<out>.history.json``. Load the policy with
``bkediff_minimal.pusht.policy.DiffusionPolicy.load(path)``. (`COMMANDS` is merged into ``pusht/cli.py``.)
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", default="white-mse",
                   help="<noise>-<loss>[-xi]: white-mse, colored-mse, colored-cm, colored-mixed0.25, ...; "
                        "'-xi' (e.g. colored-cm-xi): the network predicts white xi, eta_hat = L xi_hat "
                        "(default white-mse)")
    p.add_argument("--profile", default=None, choices=("ci", "book", "full", "paper"),
                   help="size of the run (default: BKEDIFF_PROFILE, else book)")
    p.add_argument("--out", default="policy.pt", help="where to write the trained policy (default policy.pt)")
    p.add_argument("--workdir", default=None, help="checkpoint folder (default <out>.work)")
    p.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default: the profile's)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--alpha", type=float, default=None, help="alpha of a 'mixed' arm without a suffix")
    p.add_argument("--n-demos", type=int, default=None, help="training episodes (0 = all not held out)")
    p.add_argument("--dataset", default=None, help="demonstration .npz (default: the shipped one)")
    p.add_argument("--stop-after", type=int, default=None,
                   help="stop after this many steps in this sitting (checkpointed; rerun to continue)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop after this many minutes in this sitting (checkpointed; rerun to continue)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's; use 1 when other work shares the cores)")
    p.add_argument("--device", default="auto",
                   help="auto (the local GPU if there is one, else the CPU), cpu, cuda or cuda:<i>; under torchrun "
                        "each rank takes its local GPU (NCCL) or the CPU (gloo) (default auto)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _train_run(args: argparse.Namespace) -> int:
    import torch

    from .train import PolicyTrainConfig, train_policy

    if args.threads is not None:
        if args.threads < 1:
            raise SystemExit(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    overrides = {k: v for k, v in dict(arm=args.arm, seed=args.seed, steps=args.steps, batch_size=args.batch_size,
                                       alpha=args.alpha, n_demos=args.n_demos, dataset=args.dataset).items()
                 if v is not None}
    cfg = PolicyTrainConfig.for_profile(args.profile, **overrides)
    out = Path(args.out)
    work = Path(args.workdir) if args.workdir else out.with_name(out.name + ".work")
    from ..experiments import distributed

    try:  # one process, or one rank of a torchrun job (data parallel; experiments.distributed)
        ctx = distributed.init(args.device)
    except ValueError as e:
        raise SystemExit(f"--device {args.device}: {e}") from None
    distributed.print_once(cfg.describe(args.profile), ctx=ctx)  # the config once, from rank 0
    distributed.print_once(f"workdir: {work} (rerun the same command to resume"
                           + (f", on any number of ranks dividing the batch {cfg.batch_size}" if ctx.distributed
                              else "") + ")", ctx=ctx, flush=True)
    r = train_policy(cfg, work, show_progress=not args.no_progress, log=lambda s: print(s, flush=True),
                     max_steps_this_call=args.stop_after,
                     max_wall_s=None if args.max_minutes is None else 60.0 * args.max_minutes, device=ctx.device)
    if not ctx.is_main:  # rank 0 writes the outputs and reports
        return 0
    h = r.history
    if r.step < cfg.steps:
        print(f"stopped at step {r.step} of {cfg.steps}; rerun the same command to continue")
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(r.policy_path, out)
    hist = out.with_name(out.name + ".history.json")
    hist.write_text(json.dumps(dict(config=json.loads(cfg.to_json()), history=h, wall_s=r.wall_s,
                                    samples_per_s=r.samples_per_s, step=r.step), indent=1))
    last = {k: (round(v[-1], 5) if v else None) for k, v in h.items()}
    print(f"wrote {out} and {hist}; last epoch: {last}")
    return 0


def _eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, help="a policy file written by pusht-train")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed-start", type=int, default=None, help="first seed (default: the evaluation seeds 100000)")
    p.add_argument("--sampler", choices=("ddpm", "ddim"), default=None, help="default: the policy's (ddpm)")
    p.add_argument("--inference-steps", type=int, default=None, help="reverse steps (DDIM; default the policy's)")
    p.add_argument("--out", default=None, help="write the summary JSON here")


def _eval_run(args: argparse.Namespace) -> int:
    from .evaluate import EVAL_SEED_START, PushTEvalConfig, evaluate
    from .policy import policy_factory

    factory = policy_factory(args.policy, sampler=args.sampler, num_inference_steps=args.inference_steps)
    cfg = PushTEvalConfig(n_episodes=args.episodes, max_steps=args.max_steps, n_workers=args.workers,
                          seed_start=EVAL_SEED_START if args.seed_start is None else args.seed_start)
    res = evaluate(factory, cfg, desc="pusht-policy-eval")
    keys = ("mean_score", "success_rate", "n_episodes", "wall_s", "episodes_per_minute")
    summary = {k: res[k] for k in keys}
    summary["max_reward"] = [round(float(x), 4) for x in res["max_reward"]]
    print(json.dumps(summary, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=1))
    return 0


COMMANDS = {
    "pusht-train": ("train a PushT diffusion policy arm (resumable)", _train_args, _train_run),
    "pusht-policy-eval": ("score a trained PushT diffusion policy on the evaluation seeds", _eval_args, _eval_run),
}


def _study_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=("ci", "book", "full", "paper"),
                   help="study size (default: BKEDIFF_PROFILE, else book); 'full' is the recorded study")
    p.add_argument("--jobs", type=int, default=1, help="processes working through the plan side by side (1 thread "
                                                       "each; default 1)")
    p.add_argument("--root", default=None, help="work folder (default _artifacts/pusht_study/<profile>)")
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
    p.add_argument("--unit", default=None, help=argparse.SUPPRESS)  # a worker's job: this one unit
    p.add_argument("--device", default=None, help=argparse.SUPPRESS)  # a worker's device


def _study_unit(cfg, root: Path, args: argparse.Namespace) -> int:
    """One unit (``--unit``), in one process or as one rank of a torchrun job (`study.run_plan_across`)."""
    import torch

    from ..experiments import distributed
    from .study import parse_unit, run_unit, unit_name

    try:
        arm, seed = parse_unit(args.unit)
    except ValueError as e:
        raise SystemExit(f"--unit {args.unit}: {e}") from None
    ctx = distributed.init(args.device or "auto")
    if ctx.device.type == "cpu":
        torch.set_num_threads(1)
    run_unit(cfg, arm, seed, root / unit_name(arm, seed), log=print,
             max_wall_s=None if args.max_minutes is None else 60 * args.max_minutes, device=ctx.device)
    return 0


def _study_run(args: argparse.Namespace) -> int:
    import subprocess
    import sys

    from ..experiments.config import current_profile
    from .study import PushTStudyConfig, plan_status, run_plan, study_root

    profile = args.profile or current_profile()
    cfg = PushTStudyConfig.for_profile(profile)
    root = Path(args.root) if args.root else study_root(profile)
    if args.status:
        for row in plan_status(cfg, root):
            print(f"{row['unit']:24s} {row['state']:8s} {'' if row['step'] is None else 'step ' + str(row['step'])}")
        return 0
    if args.record:
        from .study_report import record

        print(record(cfg, root, profile))
        return 0
    if args.jobs < 1:
        raise SystemExit(f"--jobs must be >= 1, got {args.jobs}")
    if args.unit is not None:
        return _study_unit(cfg, root, args)
    print(cfg.describe(profile))
    print(f"work folder: {root} (rerun the same command to resume; --status shows progress)", flush=True)
    import os

    import torch

    from .study import placement, run_plan_across

    max_wall_s = None if args.max_minutes is None else 60 * args.max_minutes
    gpus = torch.cuda.device_count()
    if args.gpus is not None:
        if not 0 <= args.gpus <= gpus:
            raise SystemExit(f"--gpus must lie in [0, {gpus}] (the visible GPUs), got {args.gpus}")
        gpus = args.gpus
    workers = [None] if args.device is not None else placement(args.placement, gpus, args.jobs)
    if args.device is not None or (len(workers) == 1 and workers[0].nproc == 1):  # this process works the plan
        device = args.device or workers[0].device
        if device == "cpu":
            torch.set_num_threads(1)
        run_plan(cfg, root, max_wall_s=max_wall_s, device=device)
    elif len(workers) == 1:  # --placement across: one unit at a time over all devices
        print(f"placement across: each unit trains on {workers[0].nproc} x {workers[0].device}", flush=True)
        run_plan_across(cfg, root, profile, workers[0], max_wall_s=max_wall_s)
    else:  # workers side by side, one per GPU (or --jobs on the CPU)
        if gpus:
            print(f"placement per-device: {len(workers)} workers, one per GPU", flush=True)
        cmd = [sys.executable, "-m", "bkediff_minimal", "pusht-study", "--profile", profile, "--jobs", "1",
               "--root", str(root), "--no-record"]
        if args.max_minutes is not None:
            cmd += ["--max-minutes", str(args.max_minutes)]
        procs = [subprocess.Popen(cmd + ["--device", w.device], env={**os.environ, **w.env}) for w in workers]
        codes = [p.wait() for p in procs]
        if any(codes):
            print(f"worker exit codes {codes}")
            return max(codes)
    if not args.no_record and all(r["state"] == "done" for r in plan_status(cfg, root)):
        from .study_report import record

        print(record(cfg, root, profile))
    return 0


COMMANDS["pusht-study"] = ("train, evaluate and diagnose every arm and seed of the PushT study (resumable; "
                           "--status, --record)", _study_args, _study_run)
