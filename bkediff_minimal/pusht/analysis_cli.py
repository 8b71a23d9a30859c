"""``python -m bkediff_minimal pusht-switch`` and ``pusht-protocol``: the two analyses of the shipped policies
(samplers that switch denoisers between diffusion steps, `pusht.error_analysis`; many episodes under both seed
conventions, `pusht.protocol`). They load torch; the benchmark's commands (`pusht.cli`) do not."""
from __future__ import annotations

import argparse
import os

from ..errors import UserError, check_output_path
from ..experiments.config import current_profile
from ..paths import results_root
from . import protocol
from .cli_checks import PROFILES, check_policy_file
from .error_analysis import SwitchStudyConfig, record_switch_study, switch_study, switch_table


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


