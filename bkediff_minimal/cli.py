"""Command line: ``python -m bkediff_minimal <command>``.

Commands register themselves in `COMMANDS` (name -> (help, add_arguments, run)); each part of the library that
offers a command (training a policy, generating the PushT dataset, recording a full run) adds one here.

Bad input ends a command with one line on stderr, ``error: <what> (<argument> = <value>; expected <range>)``, and
exit code 2 (`bkediff_minimal.errors`); work stopped early on request exits 3; any other failure prints one line
and exits 1. ``--debug`` (anywhere on the command line) or ``BKEDIFF_DEBUG=1`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

from .errors import UserError, check_choice, one_line

DEBUG_ENV = "BKEDIFF_DEBUG"
PROFILE_CHOICES = ("ci", "book", "full", "paper")
# config fields whose option has another name (the handler names the option a user typed, not the field)
FIELD_OPTIONS = {"n_episodes": "episodes", "n_workers": "workers", "num_inference_steps": "inference_steps"}


class ArgumentParser(argparse.ArgumentParser):
    """argparse with usage errors as one line in the package's format (exit 2)."""

    def error(self, message: str):
        m = re.match(r"argument (\S+?)(?:/\S+)?: invalid (\w+) value: '(.*)'$", message)
        if m:
            kind = {"int": "an integer", "float": "a number"}.get(m.group(2), f"a valid {m.group(2)} value")
            msg = f"invalid value ({m.group(1)} = {m.group(3)!r}; expected {kind})"
        elif (m := re.match(r"argument (\S+?)(?:/\S+)?: invalid choice: '(.*)' \(choose from (.*)\)$", message)):
            msg = f"invalid choice ({m.group(1)} = {m.group(2)!r}; expected one of {m.group(3)})"
        else:
            msg = f"{message} (see {self.prog} --help)"
        self.exit(2, f"error: {msg}\n")


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=PROFILE_CHOICES,
                   help="profile whose live records to show (default: BKEDIFF_PROFILE)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table instead of text")


def _report_run(args: argparse.Namespace) -> int:
    from . import report

    rows = report.claims_table(args.profile)
    print(report.render_markdown(args.profile, rows) if args.markdown else report.render_text(args.profile, rows))
    bad = [r["source"] for r in rows if r["decided"] == report.UNREADABLE]
    if bad:  # a reproduction check must not pass over a record it could not read
        print(f"error: {len(bad)} claim record(s) unreadable ({'; '.join(bad)[:300]})", file=sys.stderr)
        return 1
    return 0


def _canary_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record", metavar="NAME", help="record NAME's canary (run at the commit that produced it)")
    p.add_argument("--tree", help="with --record: the checkout that produced the recorded results")
    p.add_argument("--note", default="", help="with --record: a note stored with the canary")
    p.add_argument("--no-run", action="store_true", help="compare fingerprints only, run no canary")
    p.add_argument("--measure-tolerances", nargs="*", metavar="NAME",
                   help="run every canary (or those NAMEd) under each instruction set (native, avx2, default) "
                        "and write their rows of results/canary_tolerances.json")


def _canary_run(args: argparse.Namespace) -> int:
    from .experiments import canary

    if args.record:
        check_choice("--record", args.record, sorted(canary.RECORDED), what="recorded experiment")
    if args.tree is not None:
        if not args.record:
            raise UserError("--tree needs --record", "--tree", args.tree, "--record NAME as well")
        if not os.path.isdir(os.path.join(args.tree, "bkediff_minimal")):
            raise UserError("not a checkout of the project", "--tree", args.tree,
                            "a folder holding the bkediff_minimal package")
    measure = args.measure_tolerances
    if measure is not None and (args.record or args.no_run):
        raise UserError("--measure-tolerances runs alone", "--measure-tolerances", " ".join(measure),
                        "no --record or --no-run beside it")
    for name in measure or ():
        check_choice("--measure-tolerances", name, sorted(canary.RECORDED), what="recorded experiment")
    return canary.main(args.record, args.tree, args.note, args.no_run,
                       None if measure is None else (measure or list(canary.RECORDED)))


COMMANDS = {
    "report": ("print the reproduction report, claim by claim", _report_args, _report_run),
    "canary": ("check that every recorded experiment still belongs to today's code (re-runs its canary)",
               _canary_args, _canary_run),
}


def _load_optional_commands() -> None:
    """Commands of sub-packages (PushT, CONWIP, ...) live with their code; import them if present."""
    import importlib

    for mod in ("bkediff_minimal.claims.run", "bkediff_minimal.pusht.cli", "bkediff_minimal.conwip.cli",
                "bkediff_minimal.hj.cli", "bkediff_minimal.web.execution"):
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith("bkediff_minimal"):
                continue
            raise
        COMMANDS.update(getattr(m, "COMMANDS", {}))


def _debug_requested(argv: list[str]) -> bool:
    return "--debug" in argv or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")


def _check_environment() -> None:
    """Environment variables that size every command, checked before any work."""
    name = os.environ.get("BKEDIFF_PROFILE")
    if name is not None and name.strip() and name.strip() not in PROFILE_CHOICES:
        raise UserError("unknown profile", "BKEDIFF_PROFILE", name, "one of " + ", ".join(PROFILE_CHOICES))


def _option_names(parser: argparse.ArgumentParser) -> dict[str, str]:
    """dest -> the option a user types (``n_demos`` -> ``--n-demos``)."""
    out = {}
    for a in parser._actions:
        if a.option_strings:
            out[a.dest] = max(a.option_strings, key=len)
    return out


def _name_the_option(e: UserError, parser: argparse.ArgumentParser | None) -> None:
    if parser is None or not e.argument or e.argument.startswith("-"):
        return
    names = _option_names(parser)
    dest = e.argument if e.argument in names else FIELD_OPTIONS.get(e.argument)
    if dest in names:
        e.argument = names[dest]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = _debug_requested(argv)
    argv = [a for a in argv if a != "--debug"]
    _load_optional_commands()
    parser = ArgumentParser(prog="python -m bkediff_minimal", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true",
                        help=f"show the traceback of an error (also: {DEBUG_ENV}=1); accepted anywhere")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    subparsers = {}
    for name, (help_, add_args, _) in COMMANDS.items():
        subparsers[name] = sp = sub.add_parser(name, help=help_)
        add_args(sp)
    args = parser.parse_args(argv)
    try:
        _check_environment()
        return COMMANDS[args.command][2](args)
    except KeyboardInterrupt:
        if debug:
            raise
        print("error: interrupted", file=sys.stderr, flush=True)
        return 130
    except Exception as e:  # noqa: BLE001 - the one place where every failure becomes one line
        if debug:
            raise
        if isinstance(e, UserError):
            _name_the_option(e, subparsers.get(args.command))
            code = e.exit_code
            text = one_line(e)
        elif isinstance(e, (ValueError, OSError)):  # library checks and file errors: the user's input
            code, text = 2, one_line(e)
        else:
            code, text = 1, f"{type(e).__name__}: {one_line(e)} (rerun with --debug for the traceback)"
        print(f"error: {text}", file=sys.stderr, flush=True)
        return code


if __name__ == "__main__":
    sys.exit(main())
