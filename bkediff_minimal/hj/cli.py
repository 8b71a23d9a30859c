"""``python -m bkediff_minimal hj-envelope``: solve the dispatch envelope and print the safe fraction and time."""
from __future__ import annotations

import argparse


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizon", type=float, nargs="+", default=[0.0, 8.0, 16.0, 32.0], help="horizons (steps)")
    p.add_argument("--dynamics", default="public", choices=["public", "paper", "paper_uncontrolled"])
    p.add_argument("--n", type=int, default=101, help="nodes per axis")


def _run(args: argparse.Namespace) -> int:
    from .dispatch import envelope, safe_fraction

    sol = envelope(sorted(args.horizon), dynamics=args.dynamics, n=args.n)
    for T, v in zip(sol.times, sol.values):
        print(f"T = {T:6.2f}  safe fraction = {100 * safe_fraction(v):6.2f}%")
    print(f"{args.n} x {args.n} grid, {sol.n_steps} steps, {sol.wall_s:.3f} s")
    return 0


COMMANDS = {"hj-envelope": ("solve the HJ dispatch envelope, print the safe fraction", _args, _run)}
