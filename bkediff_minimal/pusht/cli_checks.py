"""Checks shared by the PushT commands (`pusht/cli.py`, `pusht/policy_cli.py`): ranges of the evaluation
arguments and the policy-file check, all raising `bkediff_minimal.errors.UserError` before any work."""
from __future__ import annotations

import argparse

from ..errors import InputFileError, check_input_file, check_int, one_line

MAX_EPISODES = 100_000
MAX_STEPS = 100_000
MAX_WORKERS = 64
SEED_MAX = 2**32 - 1  # Diffusion Policy's start states come from np.random.RandomState(seed)
PROFILES = ("ci", "book", "full", "paper")
POLICY_FILE = "a policy file written by pusht-train"


def check_eval_args(args: argparse.Namespace) -> tuple[int, int, int, int | None]:
    """(episodes, max_steps, workers, seed_start) of an evaluation command, each checked."""
    n = check_int("--episodes", args.episodes, 1, MAX_EPISODES)
    steps = check_int("--max-steps", args.max_steps, 1, MAX_STEPS)
    workers = check_int("--workers", args.workers, 1, MAX_WORKERS)
    seed = None if args.seed_start is None else check_int("--seed-start", args.seed_start, 0, SEED_MAX - n + 1)
    return n, steps, workers, seed


def check_policy_file(name: str, path):
    """The `PolicySpec` stored in the policy file at `path`, or `InputFileError` naming `name` (missing,
    truncated, random bytes, another kind of file, weights that do not fit the stored spec), before any work."""
    # torch, only where a policy file is read: the checks of commands that need none (pusht-dataset, --help) stay light
    from .policy import DiffusionPolicy

    check_input_file(name, path, POLICY_FILE)
    try:
        spec = DiffusionPolicy.read_spec(path)
    except (ValueError, OSError, KeyError, TypeError, UnicodeDecodeError, RuntimeError, EOFError) as e:
        raise InputFileError("not a readable policy file (truncated, or another kind of file)", name, str(path),
                             POLICY_FILE) from e
    try:  # the weights too: a tensor of another shape would otherwise surface in a worker, after the work began
        DiffusionPolicy.load(path)
    except (ValueError, RuntimeError) as e:
        raise InputFileError(f"weights that do not fit the policy's spec ({one_line(e)[:160]})", name, str(path),
                             POLICY_FILE) from e
    return spec
