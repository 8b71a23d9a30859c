"""Command line: ``python -m bkediff_minimal <command>``.

Commands register themselves in `COMMANDS` (name -> (help, add_arguments, run)); each part of the library that
offers a command (training a policy, generating the PushT dataset, recording a full run) adds one here.
"""
from __future__ import annotations

import argparse
import sys


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, help="profile whose live records to show (default: BKEDIFF_PROFILE)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table instead of text")


def _report_run(args: argparse.Namespace) -> int:
    from . import report

    print(report.render_markdown(args.profile) if args.markdown else report.render_text(args.profile))
    return 0


def _canary_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record", metavar="NAME", help="record NAME's canary (run at the commit that produced it)")
    p.add_argument("--tree", help="with --record: the checkout that produced the recorded results")
    p.add_argument("--note", default="", help="with --record: a note stored with the canary")
    p.add_argument("--no-run", action="store_true", help="compare fingerprints only, run no canary")


def _canary_run(args: argparse.Namespace) -> int:
    from .experiments import canary

    argv = (["--record", args.record] if args.record else []) + (["--tree", args.tree] if args.tree else []) + \
        (["--note", args.note] if args.note else []) + (["--no-run"] if args.no_run else [])
    return canary.main(argv)


COMMANDS = {
    "report": ("print the reproduction report, claim by claim", _report_args, _report_run),
    "canary": ("check that every recorded experiment still belongs to today's code (re-runs its canary)",
               _canary_args, _canary_run),
}


def _load_optional_commands() -> None:
    """Commands of sub-packages (PushT, CONWIP, ...) live with their code; import them if present."""
    import importlib

    for mod in ("bkediff_minimal.pusht.cli", "bkediff_minimal.conwip.cli", "bkediff_minimal.hj.cli"):
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith("bkediff_minimal"):
                continue
            raise
        COMMANDS.update(getattr(m, "COMMANDS", {}))


def main(argv: list[str] | None = None) -> int:
    _load_optional_commands()
    parser = argparse.ArgumentParser(prog="python -m bkediff_minimal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_, add_args, _) in COMMANDS.items():
        add_args(sub.add_parser(name, help=help_))
    args = parser.parse_args(argv)
    return COMMANDS[args.command][2](args)


if __name__ == "__main__":
    sys.exit(main())
