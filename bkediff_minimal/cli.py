"""Command line: ``python -m bkediff_minimal <command>``.

Every command is declared once, in `COMMANDS` (name -> `Command`: its help line and the module whose two functions
declare its options and run it); a part of the library that offers a command (training a policy, generating the
PushT dataset, recording a full run) keeps those functions with its code and adds one entry here. Only the
command asked for imports its module.

Bad input ends a command with one line on stderr, ``error: <what> (<argument> = <value>; expected <range>)``, and
exit code 2 (`bkediff_minimal.errors`); work stopped early on request exits 3; any other failure prints one line
and exits 1. ``--debug`` (anywhere on the command line) or ``BKEDIFF_DEBUG=1`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from dataclasses import dataclass

from . import report
from .errors import UserError, check_choice, one_line
from .experiments import canary

DEBUG_ENV = "BKEDIFF_DEBUG"
PROFILE_CHOICES = ("ci", "book", "full", "paper")
# config fields whose option has another name (the handler names the option a user typed, not the field)
FIELD_OPTIONS = {"n_episodes": "episodes", "n_workers": "workers", "num_inference_steps": "inference_steps"}


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose refusals are one line in the package's format, ``error: <what> (<option> = <value>; expected
    <range>)``, exit 2.

    The messages come from argparse's hooks, not from rewriting its text: every ``type=`` and ``choices=`` of
    `add_argument` becomes a converter (`Converter`) that raises `argparse.ArgumentTypeError` with the value and
    the accepted range; the parser runs with ``exit_on_error=False`` so that argparse's `ArgumentError` (with the
    option's name) reaches `parse_known_args` here; required options and unknown arguments are checked here from
    the actions `add_argument` returned.
    """

    def __init__(self, *args, **kwargs):
        self.options: list[argparse.Action] = []  # the options declared on this parser (-h too), in order
        self.required_options: list[argparse.Action] = []
        kwargs["exit_on_error"] = False
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        choices = kwargs.pop("choices", None)
        if choices is not None or kwargs.get("type") in (int, float):  # the values argparse would refuse itself
            kwargs["type"] = Converter(kwargs.get("type"), choices)
            if choices is not None and "metavar" not in kwargs:
                kwargs["metavar"] = "{" + ",".join(map(str, choices)) + "}"
        required = kwargs.pop("required", False)  # checked in parse_known_args, in the same one-line form
        if required:
            kwargs["help"] = (kwargs.get("help") or "") + " (required)"
        action = super().add_argument(*args, **kwargs)
        if action.option_strings:
            self.options.append(action)
            if required:
                self.required_options.append(action)
        return action

    def parse_known_args(self, args=None, namespace=None):
        try:
            ns, extras = super().parse_known_args(args, namespace)
        except argparse.ArgumentError as err:
            self.exit(2, f"error: {_argument_error(err)}\n")
        for action in self.required_options:
            if getattr(ns, action.dest, None) is None:
                self.exit(2, f"error: missing option ({option_name(action)}; expected "
                             f"{option_name(action)} {action.metavar or action.dest.upper()})\n")
        return ns, extras

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            self.exit(2, f"error: unknown argument (argument = {extras[0]!r}; expected an option that "
                         f"'{self.prog} --help' lists)\n")
        return ns

    def error(self, message: str):
        # what still reaches argparse's own error (a subcommand missing): one line that points to --help
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


# where a converter's message takes the option's name: a converter does not know which option it converts
NAME_SLOT = "(= "


class Converter:
    """An argument's ``type=``: the conversion (int, float, str) and the choices, refusing with the accepted range."""

    EXPECTED = {int: "an integer", float: "a number"}

    def __init__(self, kind, choices=None):
        self.kind = kind if kind is not None else str
        self.choices = tuple(choices) if choices is not None else None
        self.__name__ = getattr(self.kind, "__name__", "value")  # argparse names the type in its messages

    def __call__(self, text: str):
        try:
            value = self.kind(text)
        except (TypeError, ValueError) as e:
            expected = self.EXPECTED.get(self.kind) or one_line(e)
            raise argparse.ArgumentTypeError(f"invalid value {NAME_SLOT}{text!r}; expected {expected})") from None
        if self.choices is not None and value not in self.choices:
            raise argparse.ArgumentTypeError(
                f"invalid choice {NAME_SLOT}{text!r}; expected one of {', '.join(map(repr, self.choices))})")
        return value


def option_name(action: argparse.Action) -> str:
    """The option a user types: the longest of its spellings (``--n-demos``, not ``-n``)."""
    return max(action.option_strings, key=len) if action.option_strings else action.dest


def _argument_error(err: argparse.ArgumentError) -> str:
    """One line from argparse's error: the converters' messages carry ``(= value; expected ...)`` and get the
    option's name put in front of ``=``; argparse's own (a value missing) get the same shape."""
    name = max((err.argument_name or "argument").split("/"), key=len)
    if NAME_SLOT in err.message:
        return err.message.replace(NAME_SLOT, f"({name} = ", 1)
    return f"{err.message} ({name} = nothing; expected a value after {name}, see --help)"


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=PROFILE_CHOICES,
                   help="profile whose live records to show (default: BKEDIFF_PROFILE)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table instead of text")


def _report_run(args: argparse.Namespace) -> int:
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


@dataclass(frozen=True)
class Command:
    """One command: its help line, and the module with the two functions that declare its options and run it. The
    module is imported only when its command is asked for (``report`` does not pay for torch)."""

    help: str
    module: str
    arguments: str  # name of ``f(parser)`` that adds the command's options
    run: str  # name of ``f(args) -> exit code``

    def functions(self):
        m = importlib.import_module(self.module)
        return getattr(m, self.arguments), getattr(m, self.run)


_PUSHT, _POLICY = "bkediff_minimal.pusht.cli", "bkediff_minimal.pusht.policy_cli"
_ANALYSIS = "bkediff_minimal.pusht.analysis_cli"
_CONWIP = "bkediff_minimal.conwip.cli"
# Every command of ``python -m bkediff_minimal``, declared here once.
COMMANDS = {
    "report": Command("print the reproduction report, claim by claim", __name__, "_report_args", "_report_run"),
    "canary": Command("check that every recorded experiment still belongs to today's code (re-runs its canary)",
                      __name__, "_canary_args", "_canary_run"),
    "claims": Command("recompute every chapter's claims headless in a profile (no HTML); --record writes "
                      "results/claims/<profile>/; --recorded pusht re-derives the recorded study's claims",
                      "bkediff_minimal.web.claims_run", "_args", "_run"),
    "pusht-dataset": Command("generate the PushT expert demonstrations (parallel)", _PUSHT, "_dataset_args",
                             "_dataset_run"),
    "pusht-evaluate": Command("score the PushT expert or a random policy on the evaluation seeds", _PUSHT,
                              "_eval_args", "_eval_run"),
    "pusht-train": Command("train a PushT diffusion policy arm (resumable)", _POLICY, "_train_args", "_train_run"),
    "pusht-policy-eval": Command("score a trained PushT diffusion policy on the evaluation seeds", _POLICY,
                                 "_eval_args", "_eval_run"),
    "pusht-study": Command("train, evaluate and diagnose every arm and seed of the PushT study (resumable; "
                           "--status, --record)", "bkediff_minimal.pusht.study_cli", "_study_args", "_study_run"),
    "pusht-switch": Command("closed-loop scores of samplers that switch denoisers between diffusion steps",
                            _ANALYSIS, "_switch_args", "_switch_run"),
    "pusht-protocol": Command("score the shipped PushT policies on many episodes under both seed conventions, "
                              "with bootstrap intervals", _ANALYSIS, "_protocol_args", "_protocol_run"),
    "conwip-bench": Command("simulated CONWIP steps per second", _CONWIP, "_bench_args", "_bench_run"),
    "conwip-forecast": Command("train and evaluate the WIP forecasters (cached)", _CONWIP, "_profile_args",
                               "_forecast_run"),
    "conwip-detect": Command("run the bottleneck-detector study (cached)", _CONWIP, "_profile_args", "_detect_run"),
    "hj-envelope": Command("solve the HJ dispatch envelope, print the safe fraction", "bkediff_minimal.hj.cli",
                           "_args", "_run"),
    "execute": Command("execute the book's chapters into the execution cache that `make book` renders from (two at "
                       "a time; only chapters whose code, library closure or inputs changed)",
                       "bkediff_minimal.web.execution", "_args", "_run"),
}


def _debug_requested(argv: list[str]) -> bool:
    return "--debug" in argv or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")


def _check_environment() -> None:
    """Environment variables that size every command, checked before any work."""
    name = os.environ.get("BKEDIFF_PROFILE")
    if name is not None and name.strip() and name.strip() not in PROFILE_CHOICES:
        raise UserError("unknown profile", "BKEDIFF_PROFILE", name, "one of " + ", ".join(PROFILE_CHOICES))


def _option_names(parser: ArgumentParser) -> dict[str, str]:
    """dest -> the option a user types (``n_demos`` -> ``--n-demos``)."""
    return {a.dest: option_name(a) for a in parser.options}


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
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS and not {"-h", "--help"} & set(argv):  # before argparse: its own text names no range
        e = UserError("unknown command" if command else "no command", "command", command or "",
                      "one of " + ", ".join(COMMANDS))
        print(f"error: {one_line(e)}", file=sys.stderr, flush=True)
        return 2
    parser = ArgumentParser(prog="python -m bkediff_minimal", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true",
                        help=f"show the traceback of an error (also: {DEBUG_ENV}=1); accepted anywhere")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=ArgumentParser)
    subparsers = {name: sub.add_parser(name, help=cmd.help) for name, cmd in COMMANDS.items()}
    if command in COMMANDS:  # only the command asked for loads its module and declares its options
        add_arguments, run = COMMANDS[command].functions()
        add_arguments(subparsers[command])
    args = parser.parse_args(argv)
    try:
        _check_environment()
        return run(args)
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
