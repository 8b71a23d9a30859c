"""Commands of the CONWIP part: ``python -m bkediff_minimal conwip-bench | conwip-forecast | conwip-detect``."""
from __future__ import annotations

import argparse
import json
import time

from ..errors import check_int
from .bottleneck import DetectorConfig, run_detector_study
from .configs import ForecastConfig
from .forecast_eval import run_forecasting
from .line import LineConfig, simulate_line


def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=500_000, help="simulated time steps (paper: 500,000; at most 1e7)")
    p.add_argument("--seed", type=int, default=0)


def _bench_run(args) -> int:
    steps = check_int("--steps", args.steps, 1, 10_000_000)
    seed = check_int("--seed", args.seed, 0, 2**63 - 1)
    t0 = time.perf_counter()
    tr = simulate_line(LineConfig(), steps, seed)
    dt = time.perf_counter() - t0
    print(f"{args.steps} steps in {dt:.2f} s: {args.steps / dt:,.0f} steps/s; throughput {tr.throughput:.4f}")
    return 0


def _profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=("ci", "book", "full", "paper"),
                   help="ci | book | paper (default: BKEDIFF_PROFILE)")


def _forecast_run(args) -> int:
    res = run_forecasting(ForecastConfig.for_profile(args.profile))
    print(json.dumps({k: {m: v[m] for m in ("rmse", "rmse_over_cap")} for k, v in res["metrics"].items()}, indent=1))
    return 0


def _detect_run(args) -> int:
    res = run_detector_study(DetectorConfig.for_profile(args.profile), ForecastConfig.for_profile(args.profile))
    print(json.dumps({d: {k: m[k] for k in ("p_at_1", "f1", "snr")} for d, m in res["main_metrics"].items()},
                     indent=1))
    return 0
