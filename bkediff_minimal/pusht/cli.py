"""PushT commands: ``python -m bkediff_minimal pusht-dataset`` and ``python -m bkediff_minimal pusht-evaluate``.

Every argument is checked before any work (`bkediff_minimal.errors`): a bad one ends the command with one line
naming it, and an output path that cannot be written is found before the first episode, not after the last.
"""
from __future__ import annotations

import argparse
import json

from ..errors import UserError, check_int, check_output_path
from ..paths import repo_root
from . import dataset
from .cli_checks import MAX_EPISODES, MAX_STEPS, MAX_WORKERS, check_eval_args
from .evaluate import EVAL_SEED_START, PushTEvalConfig, RandomPolicy, evaluate, expert_factory


def _dataset_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=200, help="successful expert episodes to keep (default 200)")
    p.add_argument("--max-steps", type=int, default=300, help="step limit of an episode (default 300)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--max-failures", type=int, default=None,
                   help="give up after this many failed expert episodes (default: max(20, episodes))")
    p.add_argument("--out", default=None, required=False,
                   help="output .npz (required; to regenerate the shipped file, name it: "
                        "bkediff_minimal/pusht/data/pusht_expert_demos.npz)")


def _dataset_run(args: argparse.Namespace) -> int:
    n = check_int("--episodes", args.episodes, 1, MAX_EPISODES)
    steps = check_int("--max-steps", args.max_steps, 1, MAX_STEPS)
    workers = check_int("--workers", args.workers, 1, MAX_WORKERS)
    fails = None if args.max_failures is None else check_int("--max-failures", args.max_failures, 0, 10 * MAX_EPISODES)
    if args.out is None:  # the shipped file is overwritten only when named
        raise UserError("no output file given", "--out", "(none)",
                        f"a .npz path; the shipped file is {dataset.DEFAULT_PATH.relative_to(repo_root())}")
    path = check_output_path("--out", args.out)
    data = dataset.generate(n_episodes=n, max_steps=steps, n_workers=workers, path=path, max_failures=fails)
    s = dataset.summary(data)
    print(f"wrote {path}: {s.n_episodes} episodes, {s.n_steps} steps, mean length {s.mean_length:.1f}; "
          f"expert success on tried seeds {s.attempt_success_rate:.3f}; wall {data['meta']['wall_s']:.0f} s")
    return 0


def _eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", choices=("expert", "random"), default="expert")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed-start", type=int, default=None, help="first seed (default: the evaluation seeds 100000)")


def _eval_run(args: argparse.Namespace) -> int:
    n, steps, workers, seed = check_eval_args(args)

    cfg = PushTEvalConfig(n_episodes=n, max_steps=steps, n_workers=workers,
                          seed_start=EVAL_SEED_START if seed is None else seed)
    factory = expert_factory if args.policy == "expert" else RandomPolicy
    res = evaluate(factory, cfg)
    print(json.dumps({k: res[k] for k in ("mean_score", "success_rate", "n_episodes", "wall_s",
                                          "episodes_per_minute")}, indent=1))
    return 0
