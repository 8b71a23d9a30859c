"""``python -m bkediff_minimal hj-envelope``: solve the dispatch envelope and print the safe fraction and time."""
from __future__ import annotations

import argparse

from ..errors import check_int, check_numbers
from .dispatch import MAX_HORIZON, MAX_NODES, envelope, safe_fraction


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizon", type=float, nargs="+", default=[0.0, 8.0, 16.0, 32.0],
                   help="horizons (steps, in [0, 1000])")
    p.add_argument("--dynamics", default="public", choices=["public", "paper", "paper_uncontrolled"])
    p.add_argument("--n", type=int, default=101, help="nodes per axis (3 to 1001)")


def _run(args: argparse.Namespace) -> int:
    horizons = check_numbers("--horizon", args.horizon, 0.0, MAX_HORIZON)
    n = check_int("--n", args.n, 3, MAX_NODES)
    sol = envelope(sorted(horizons), dynamics=args.dynamics, n=n)
    for T, v in zip(sol.times, sol.values):
        print(f"T = {T:6.2f}  safe fraction = {100 * safe_fraction(v):6.2f}%")
    print(f"{args.n} x {args.n} grid, {sol.n_steps} steps, {sol.wall_s:.3f} s")
    return 0
