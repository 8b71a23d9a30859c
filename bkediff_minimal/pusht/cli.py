"""PushT commands: ``python -m bkediff_minimal pusht-dataset`` and ``python -m bkediff_minimal pusht-evaluate``.

Every argument is checked before any work (`bkediff_minimal.errors`): a bad one ends the command with one line
naming it, and an output path that cannot be written is found before the first episode, not after the last.
"""
from __future__ import annotations

import argparse
import json
import os

from ..errors import UserError, check_int, check_output_path
from ..experiments.config import current_profile
from ..paths import repo_root, results_root
from . import dataset, protocol
from .cli_checks import MAX_EPISODES, MAX_STEPS, MAX_WORKERS, PROFILES, check_eval_args, check_policy_file
from .error_analysis import SwitchStudyConfig, record_switch_study, switch_study, switch_table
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




def _switch_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=PROFILES,
                   help="profile of the SwitchStudyConfig (default: BKEDIFF_PROFILE)")
    p.add_argument("--record", action="store_true", help="write results/pusht_switch/ (the recorded run)")


def _switch_run(args: argparse.Namespace) -> int:
    cfg = SwitchStudyConfig.for_profile(args.profile)
    wdir = results_root() / "pusht" / "weights"
    for arm in (cfg.arm_a, cfg.arm_b):  # both shipped policies readable before the first episode
        check_policy_file(f"weights of {arm}", wdir / f"{arm}.pt")
    if args.record:
        check_output_path("results folder", results_root(), directory=True)
    print(cfg.describe(args.profile))
    if args.record:
        print(f"recorded in {record_switch_study(cfg, profile=SwitchStudyConfig.resolve_profile(args.profile))}")
    for r in switch_table(switch_study(cfg)):
        print(f"{r['early']:>12s} for t >= {r['switch_t']:2d} ({r['n_early']} steps), then {r['late']:12s}: "
              f"score {r['score']:.3f}, success {r['success_rate']:.2f}; vs pure {r['late']} "
              f"{r['diff_vs_late']:+.3f} ± {r['diff_se']:.3f}")
    return 0




def _protocol_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=PROFILES,
                   help="profile of the ProtocolConfig (default: BKEDIFF_PROFILE)")
    p.add_argument("--record", action="store_true", help="write results/pusht_protocol/ (the recorded run)")
    p.add_argument("--units", default=None,
                   help="units of the recorded study to score besides the shipped arms, comma-separated "
                        "<arm>:<seed>, 'all' or 'none' (default: the profile's; full: all), from weights trained "
                        "again with pusht-study --units")


def _protocol_run(args: argparse.Namespace) -> int:
    import dataclasses

    profile = args.profile or current_profile()
    cfg = protocol.ProtocolConfig.for_profile(profile)
    if args.units is not None:
        want = [u.strip() for u in args.units.split(",") if u.strip()]
        try:
            cfg = dataclasses.replace(cfg, units=() if want == ["none"] else tuple(want))
        except ValueError as e:
            raise UserError(str(e), "--units", args.units, "comma-separated <arm>:<seed>, 'all' or 'none'") from None
        if not want:
            raise UserError("no unit named", "--units", args.units, "comma-separated <arm>:<seed>, 'all' or 'none'")
    try:  # every policy the protocol will score exists, before the config is printed
        protocol.policies(cfg)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e), "--units", args.units or "(the profile's)",
                        "units of the recorded study whose weights are shipped or trained") from None
    artifacts = os.environ.get("BKEDIFF_ARTIFACTS")
    if artifacts:
        check_output_path("BKEDIFF_ARTIFACTS", artifacts, directory=True)
    print(cfg.describe(profile))
    if args.record:
        print("wrote", protocol.record(cfg, profile))
    res = protocol.evaluate_protocol(cfg)
    print(protocol.format_table(protocol.protocol_table(res, cfg), cfg.conventions))
    print("\neach arm pooled over the seeds scored (two-level bootstrap over seeds and episodes):")
    units = protocol.policy_units(protocol.scored_policies(res, cfg))
    print(protocol.format_arm_table(protocol.arm_table(res, cfg, units), cfg.conventions))
    return 0


