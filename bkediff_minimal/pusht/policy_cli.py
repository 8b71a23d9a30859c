"""Policy commands: ``python -m bkediff_minimal pusht-train`` and ``pusht-policy-eval``.

    python -m bkediff_minimal pusht-train --arm colored-cm --profile book --out policy.pt
    python -m bkediff_minimal pusht-policy-eval --policy policy.pt --episodes 10 --sampler ddim --inference-steps 10

`pusht-train` prints its config, shows a progress bar, checkpoints into ``<out>.work/`` and, run again with the same
arguments after an interruption, resumes from the checkpoint; at the end it writes the EMA policy to `--out` and
the per-epoch history to ``<out>.history.json``. Load the policy with
``bkediff_minimal.pusht.policy.DiffusionPolicy.load(path)``. (The commands are declared in
`bkediff_minimal.cli.COMMANDS`.)

Every argument, the dataset and the output paths are checked before training starts. A run stopped early
(``--stop-after``, ``--max-minutes``) keeps its checkpoint, writes nothing to `--out` and exits 3, unless
``--save-partial`` asks for the partly trained policy, whose spec then says so (``meta["partial"]``).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

from ..errors import IncompleteRun, InputFileError, UserError, check_int, check_number, check_output_path
from ..experiments import distributed
from ..experiments.artifacts import atomic_write_text
from .arms import BASELINE, parse_arm
from .cli_checks import PROFILES, check_eval_args, check_policy_file
from .evaluate import EVAL_SEED_START, PushTEvalConfig, evaluate
from .kinds import ENCODERS, OBSERVATIONS
from .policy import policy_factory
from .train import PolicyTrainConfig, load_demonstrations, split_episodes, train_policy

MAX_TRAIN_STEPS = 10_000_000
SEED_MAX = 2**31 - 1


def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", default=BASELINE,
                   help="<noise>-<loss>[-xi]: white-mse, colored-mse, colored-cm, colored-mixed0.25, ...; "
                        "'-xi' (e.g. colored-cm-xi): the network predicts white xi, eta_hat = L xi_hat "
                        "(default white-mse)")
    p.add_argument("--profile", default=None, choices=PROFILES,
                   help="size of the run (default: BKEDIFF_PROFILE, else book)")
    p.add_argument("--obs", default="state", choices=OBSERVATIONS,
                   help="what the policy observes: 'state' (5 numbers, default) or 'image' (camera frames and the "
                        "agent's position, the paper's setting)")
    p.add_argument("--encoder", default=None, choices=ENCODERS,
                   help="image encoder (with --obs image; default small-cnn, the paper's resnet18)")
    p.add_argument("--out", default="policy.pt", help="where to write the trained policy (default policy.pt)")
    p.add_argument("--workdir", default=None, help="checkpoint folder (default <out>.work)")
    p.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default: the profile's)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--alpha", type=float, default=None, help="alpha of a 'mixed' arm without a suffix")
    p.add_argument("--n-demos", type=int, default=None, help="training episodes (0 = all not held out)")
    p.add_argument("--dataset", default=None, help="demonstration .npz (default: the shipped one)")
    p.add_argument("--stop-after", type=int, default=None,
                   help="stop after this many steps in this sitting (checkpointed; rerun to continue; exit 3)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop after this many minutes in this sitting (checkpointed; rerun to continue; exit 3)")
    p.add_argument("--save-partial", action="store_true",
                   help="when stopped early, write the partly trained policy to --out (marked partial in its spec) "
                        "and exit 0")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's; use 1 when other work shares the cores)")
    p.add_argument("--device", default="auto",
                   help="auto (the local GPU if there is one, else the CPU), cpu, cuda or cuda:<i>; under torchrun "
                        "each rank takes its local GPU (NCCL) or the CPU (gloo) (default auto)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_arm(arm: str, alpha: float) -> None:
    try:
        parse_arm(arm, alpha)
    except ValueError:
        raise UserError("unknown arm", "--arm", arm,
                        "<noise>-<loss>[-xi] with noise white|colored and loss mse|cm|mixed|mixed<alpha in [0, 1]>, "
                        "e.g. colored-cm") from None


def _check_train_args(args: argparse.Namespace) -> dict:
    """Overrides of the config from the arguments, each checked (the numbers before torch is imported)."""
    ov = dict(arm=args.arm)
    if args.obs != "state":
        ov["obs"] = args.obs
    if args.encoder is not None:
        if args.obs != "image":
            raise UserError("an encoder is for image policies", "--encoder", args.encoder, "--obs image beside it")
        ov["encoder"] = args.encoder
    if args.alpha is not None:
        ov["alpha"] = check_number("--alpha", args.alpha, 0.0, 1.0)
    if args.seed is not None:
        ov["seed"] = check_int("--seed", args.seed, 0, SEED_MAX)
    if args.steps is not None:
        ov["steps"] = check_int("--steps", args.steps, 1, MAX_TRAIN_STEPS)
    if args.batch_size is not None:
        ov["batch_size"] = check_int("--batch-size", args.batch_size, 1, 1_000_000)
    if args.n_demos is not None:
        ov["n_demos"] = check_int("--n-demos", args.n_demos, 0, 10_000_000)
    if args.dataset is not None:
        ov["dataset"] = str(args.dataset)
    if args.stop_after is not None:
        check_int("--stop-after", args.stop_after, 1, MAX_TRAIN_STEPS)
    if args.max_minutes is not None:
        check_number("--max-minutes", args.max_minutes, 0.0, 1e7, lo_open=True)
    if args.threads is not None:
        check_int("--threads", args.threads, 1, 1024)
    return ov


def _load_dataset(path: str | None) -> dict:
    try:
        return load_demonstrations(path)
    except InputFileError as e:
        e.argument = "--dataset"
        raise
    except FileNotFoundError:
        raise InputFileError("file not found", "--dataset", path, "a demonstration .npz written by pusht-dataset") \
            from None


def _copy_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def _train_run(args: argparse.Namespace) -> int:
    overrides = _check_train_args(args)
    out = check_output_path("--out", args.out)
    hist = out.with_name(out.name + ".history.json")
    check_output_path("--out", hist)
    work = Path(args.workdir) if args.workdir else out.with_name(out.name + ".work")
    check_output_path("--workdir", work, directory=True)
    _check_arm(args.arm, overrides.get("alpha", 0.5))


    cfg = PolicyTrainConfig.for_profile(args.profile, **overrides)
    data = _load_dataset(cfg.dataset)
    if cfg.obs == "image" and "frames" not in data and "seeds" not in data:  # frames are replayed from the seeds
        raise UserError("the demonstrations carry neither frames nor the seeds to replay them from", "--dataset",
                        cfg.dataset or "(shipped)", "a file written by pusht-dataset, or a zarr replay buffer with "
                        "data/img, for --obs image")
    n_eps = len(data["episode_ends"])
    if cfg.n_val_episodes >= n_eps:
        raise UserError("too few episodes in the dataset", "--dataset", cfg.dataset or "(shipped)",
                        f"more than the {cfg.n_val_episodes} held out for validation")
    check_int("--n-demos", cfg.n_demos, 0, n_eps - cfg.n_val_episodes,
              what=f"n demos ({n_eps} episodes, {cfg.n_val_episodes} held out)")
    split_episodes(n_eps, cfg.n_val_episodes, cfg.n_demos, cfg.split_seed)

    import torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)

    try:  # one process, or one rank of a torchrun job (data parallel; experiments.distributed)
        ctx = distributed.init(args.device)
    except ValueError as e:
        raise UserError(str(e), "--device", args.device, "auto, cpu, cuda or cuda:<i>") from None
    distributed.print_once(cfg.describe(args.profile), ctx=ctx)  # the config once, from rank 0
    distributed.print_once(f"workdir: {work} (rerun the same command to resume"
                           + (f", on any number of ranks dividing the batch {cfg.batch_size}" if ctx.distributed
                              else "") + ")", ctx=ctx, flush=True)
    fresh = not work.exists()
    try:
        r = train_policy(cfg, work, data=data, show_progress=not args.no_progress, log=lambda s: print(s, flush=True),
                         max_steps_this_call=args.stop_after,
                         max_wall_s=None if args.max_minutes is None else 60.0 * args.max_minutes, device=ctx.device)
    except BaseException:
        if fresh and ctx.is_main and work.is_dir() and not any(work.iterdir()):  # no empty workdir left
            work.rmdir()
        raise
    if not ctx.is_main:  # rank 0 writes the outputs and reports
        return 0
    h = r.history
    partial = r.step < cfg.steps
    if partial and not args.save_partial:
        raise IncompleteRun(f"training stopped at step {r.step} of {cfg.steps}, nothing written to --out",
                            "--stop-after" if args.stop_after is not None else "--max-minutes",
                            args.stop_after if args.stop_after is not None else args.max_minutes,
                            f"all {cfg.steps} steps: rerun the same command to continue from {work}, or add "
                            "--save-partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    if partial:
        import dataclasses

        pol = r.policy
        pol.spec = dataclasses.replace(pol.spec, meta={**pol.spec.meta,
                                                        "partial": {"step": r.step, "steps": cfg.steps}})
        pol.save(out)
    else:
        _copy_atomic(Path(r.policy_path), out)
    atomic_write_text(hist, json.dumps(dict(config=json.loads(cfg.to_json()), history=h, wall_s=r.wall_s,
                                            samples_per_s=r.samples_per_s, step=r.step, partial=partial), indent=1))
    last = {k: (round(v[-1], 5) if v else None) for k, v in h.items()}
    if partial:
        print(f"stopped at step {r.step} of {cfg.steps}: wrote the PARTIAL policy {out} (its spec says so) and {hist}; "
              f"rerun without --save-partial to continue")
    else:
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
    p.add_argument("--ddim-eta", type=float, default=None,
                   help="DDIM's stochasticity in [0, 1] (0: deterministic; 1: DDPM's variance on the strided steps, "
                        "the studies' headline sampler ddim10-eta1); default the policy's")
    p.add_argument("--env", default="project", choices=("project", "gym-pusht"),
                   help="where the episodes run: the project's environment (default) or gym-pusht's own "
                        "gym_pusht/PushT-v0 (pixels for image policies, state for state policies)")
    p.add_argument("--seed-convention", default="dp", choices=("dp", "gym"),
                   help="start states: Diffusion Policy's legacy draw (dp, default) or gym-pusht's reset(seed) (gym)")
    p.add_argument("--batch", type=int, default=1,
                   help="episodes stepped in lockstep per worker, one batched policy call per chunk (default 1: one "
                        "by one; the score moves only by floating-point rounding in the batched network)")
    p.add_argument("--out", default=None, help="write the summary JSON here")


def _eval_run(args: argparse.Namespace) -> int:
    import sys

    n, steps, workers, seed = check_eval_args(args)
    out = None if args.out is None else check_output_path("--out", args.out)
    spec = check_policy_file("--policy", args.policy)
    if args.inference_steps is not None:
        check_int("--inference-steps", args.inference_steps, 1, spec.num_train_timesteps)
    check_int("--batch", args.batch, 1, 10_000)
    if args.ddim_eta is not None:
        check_number("--ddim-eta", args.ddim_eta, 0.0, 1.0)
        if (args.sampler or spec.sampler) != "ddim":
            raise UserError("--ddim-eta applies to the DDIM sampler", "--ddim-eta", args.ddim_eta,
                            "--sampler ddim beside it (or a policy whose sampler is ddim)")
    if spec.meta.get("partial"):
        p = spec.meta["partial"]
        print(f"warning: {args.policy} is a partly trained policy (step {p.get('step')} of {p.get('steps')})",
              file=sys.stderr, flush=True)

    factory = policy_factory(args.policy, sampler=args.sampler, num_inference_steps=args.inference_steps,
                             ddim_eta=args.ddim_eta)
    cfg = PushTEvalConfig(n_episodes=n, max_steps=steps, n_workers=workers,
                          seed_start=EVAL_SEED_START if seed is None else seed, batch_size=args.batch,
                          env=args.env, seed_convention=args.seed_convention)
    res = evaluate(factory, cfg, desc="pusht-policy-eval")
    keys = ("mean_score", "success_rate", "n_episodes", "wall_s", "episodes_per_minute")
    summary = {k: res[k] for k in keys}
    summary.update(env=args.env, seed_convention=args.seed_convention, batch=args.batch, observation=spec.obs,
                   sampler=args.sampler or spec.sampler, inference_steps=args.inference_steps, ddim_eta=args.ddim_eta)
    summary["max_reward"] = [round(float(x), 4) for x in res["max_reward"]]
    print(json.dumps(summary, indent=1))
    if out is not None:
        atomic_write_text(out, json.dumps(summary, indent=1))
    return 0
