"""Bad input: one kind of exception, one message format, and the checks that raise them.

Every check of a value a person supplies (a command-line argument, a config field, an input or output path)
raises a `UserError`, a ``ValueError`` whose message reads

    <what> (<argument> = <value>; expected <range>)

for example ``horizon out of range (--horizon = 1e+09; expected a finite number in [0, 1000])``. The command line
(`bkediff_minimal.cli.main`) prints it as one line, ``error: <message>``, and exits 2; ``--debug`` (or
``BKEDIFF_DEBUG=1``) shows the traceback instead. Subclasses say what kind of input was wrong: `InputFileError`
(a file that is missing, truncated or not the expected format), `OutputPathError` (an output that cannot be
written), `BudgetExhausted` (a stated budget of attempts ran out), `DivergedError` (a non-finite training loss),
`IncompleteRun` (work stopped before the end; exit code 3).

The checks (`check_number`, `check_int`, `check_choice`, `check_output_path`, `check_input_file`, ...) return the
checked value, so ``n = check_int("--episodes", args.episodes, 1, 100_000)`` reads as what it guarantees. A number
is in range only if it is finite: ``x > 0`` lets NaN through (``nan > 0`` is False, so ``not x > 0`` catches NaN,
but ``x <= 0`` does not, and ``inf > 0`` is True); `check_number` refuses both.
"""
from __future__ import annotations

import math
import numbers
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable


class _NoValue:
    """The "no value given" marker: one instance, kept as that instance through pickling (a worker's error
    re-raised in the parent must still know it had no value, not show ``<object object at 0x...>``)."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __reduce__(self):
        return (_NoValue, ())

    def __repr__(self) -> str:
        return "<no value>"


_NO_VALUE = _NoValue()


def show_value(v: Any) -> str:
    """A short rendering of a bad value for a message (strings and paths quoted, floats as repr)."""
    try:
        import numpy as np

        if isinstance(v, np.generic):
            v = v.item()
        elif isinstance(v, np.ndarray):
            return np.array2string(v, threshold=6, max_line_width=60).replace("\n", " ")
    except ImportError:  # pragma: no cover
        pass
    if isinstance(v, os.PathLike):
        v = os.fspath(v)
    if isinstance(v, float):
        return repr(v)
    text = repr(v)
    return text if len(text) <= 120 else text[:117] + "..."


class UserError(ValueError):
    """A bad input: `what` went wrong, with `argument` = `value`, where `expected` is what would do.

    `str(error)` is ``what (argument = value; expected ...)``; the parts stay available as attributes (the
    command line renames `argument` to the option that supplied it). `exit_code` is what the command line exits
    with (2, the convention for a usage error).
    """

    exit_code = 2

    def __init__(self, what: str, argument: str | None = None, value: Any = _NO_VALUE, expected: str | None = None):
        self.what, self.argument, self.value, self.expected = str(what), argument, value, expected
        super().__init__(self.message())

    def message(self) -> str:
        parts = []
        if self.argument is not None:
            parts.append(self.argument if self.value is _NO_VALUE else f"{self.argument} = {show_value(self.value)}")
        if self.expected:
            parts.append(f"expected {self.expected}")
        return self.what + (f" ({'; '.join(parts)})" if parts else "")

    def __str__(self) -> str:
        return self.message()

    def __reduce__(self):  # picklable across processes (a pool re-raises it in the parent)
        return (_rebuild, (type(self), self.what, self.argument, self.value, self.expected))


def _rebuild(cls, what, argument, value, expected):
    return cls(what, argument, value, expected)


class InputFileError(UserError):
    """An input file that is missing, unreadable, truncated or not of the expected kind."""


class OutputPathError(UserError):
    """An output path that cannot be written (checked before any work starts)."""


class BudgetExhausted(UserError):
    """A stated budget of attempts ran out before the work could finish (the message says which budget)."""


class DivergedError(UserError):
    """Training produced a non-finite loss (the message names the step)."""


class IncompleteRun(UserError):
    """Work stopped before its end on request (a time or step limit); nothing final was written. Exit code 3."""

    exit_code = 3


# ------------------------------------------------------------------------------------------------ checks
def _label(name: str) -> str:
    return name.lstrip("-").replace("-", " ") if name.startswith("--") else name


def _num(x: float) -> str:
    if isinstance(x, numbers.Integral) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e15):
        return str(int(x))
    return f"{x:g}"


def range_text(lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False, integer: bool = False) -> str:
    """``'a finite number in [0, 1]'``, ``'an integer >= 1'``, ...: the `expected` part of a range check."""
    kind = "an integer" if integer else "a finite number"
    if lo is None and hi is None:
        return kind
    if hi is None:
        return f"{kind} {'>' if lo_open else '>='} {_num(lo)}"
    if lo is None:
        return f"{kind} {'<' if hi_open else '<='} {_num(hi)}"
    return f"{kind} in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"


def _in_range(x, lo, hi, lo_open, hi_open) -> bool:
    if lo is not None and (x <= lo if lo_open else x < lo):
        return False
    if hi is not None and (x >= hi if hi_open else x > hi):
        return False
    return True


def check_number(name: str, value: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False, what: str | None = None, error: type = UserError) -> float:
    """`value` as a float, refused (`error`, a `UserError` by default) unless it is a finite number in the range.

    `lo` / `hi` are inclusive bounds (exclusive with `lo_open` / `hi_open`); None leaves that side open.
    """
    expected = range_text(lo, hi, lo_open=lo_open, hi_open=hi_open)
    label = what or _label(name)
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, numbers.Real):
        try:
            import numpy as np

            ok = isinstance(value, np.ndarray) and value.ndim == 0 and np.issubdtype(value.dtype, np.number)
        except ImportError:  # pragma: no cover
            ok = False
        if not ok:
            raise error(f"{label} is not a number", name, value, expected)
    x = float(value)
    if not math.isfinite(x):
        raise error(f"{label} is not finite", name, value, expected)
    if not _in_range(x, lo, hi, lo_open, hi_open):
        raise error(f"{label} is out of range", name, value, expected)
    return x


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None, *, what: str | None = None,
              error: type = UserError) -> int:
    """`value` as an int, refused unless it is an integer (3.0 passes, 3.7, NaN and True do not) in [lo, hi]."""
    expected = range_text(lo, hi, integer=True)
    label = what or _label(name)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{label} is not an integer", name, value, expected)
    if isinstance(value, numbers.Integral):
        n = int(value)
    else:
        x = float(value)
        if not (math.isfinite(x) and x.is_integer()):
            raise error(f"{label} is not an integer", name, value, expected)
        n = int(x)
    if not _in_range(n, lo, hi, False, False):
        raise error(f"{label} is out of range", name, value, expected)
    return n


def check_numbers(name: str, values: Iterable[Any], lo: float | None = None, hi: float | None = None, *,
                  lo_open: bool = False, hi_open: bool = False, what: str | None = None) -> tuple:
    """`check_number` on every element of a sequence (the message shows the first bad element)."""
    return tuple(check_number(name, v, lo, hi, lo_open=lo_open, hi_open=hi_open, what=what) for v in values)


def check_finite_array(name: str, value: Any, limit: float | None = None, what: str | None = None):
    """`value` as a float array, refused if any element is NaN or infinite (or beyond +-`limit`)."""
    import numpy as np

    a = np.asarray(value, dtype=float)
    label = what or _label(name)
    expected = "finite numbers" + (f" within +-{_num(limit)}" if limit is not None else "")
    bad = ~np.isfinite(a)
    if bad.any():
        raise UserError(f"{label} contains NaN or inf", name, a[bad].reshape(-1)[:3], expected)
    if limit is not None and a.size and np.abs(a).max() > limit:
        raise UserError(f"{label} is out of range", name, a.reshape(-1)[np.argmax(np.abs(a))], expected)
    return a


def check_choice(name: str, value: Any, choices: Iterable[Any], what: str | None = None) -> Any:
    """`value` if it is one of `choices`, else a `UserError` listing them."""
    choices = list(choices)
    if value not in choices:
        raise UserError(f"unknown {what or _label(name)}", name, value, "one of " + ", ".join(map(str, choices)))
    return value


def check_output_path(name: str, path: str | os.PathLike, *, directory: bool = False) -> Path:
    """`path` if a file (or, with `directory`, a folder) can be written there; checked by writing a probe.

    The probe goes into the nearest existing ancestor folder and is removed at once, so a check leaves nothing
    behind (missing parent folders are not created here). Raises `OutputPathError`.
    """
    p = Path(path)
    expected = "a writable " + ("folder" if directory else "file path")
    if str(path).strip() == "":
        raise OutputPathError("output path is empty", name, str(path), expected)
    if p.exists() and p.is_dir() != directory:
        raise OutputPathError("output path is a folder" if not directory else "output path is a file", name,
                              str(path), expected)
    anc = p if directory and p.exists() else p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputPathError(f"output folder {str(anc)!r} is not a folder", name, str(path), expected)
    try:
        fd, probe = tempfile.mkstemp(dir=anc, prefix=".write-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputPathError(f"cannot write in {str(anc)!r} ({e.strerror or type(e).__name__})", name, str(path),
                              expected) from None
    if not directory and p.is_file():  # the file itself: read-only or immutable shows when opened to append
        try:
            with open(p, "ab"):
                pass
        except OSError as e:
            raise OutputPathError(f"the existing file cannot be replaced ({e.strerror or type(e).__name__})", name,
                                  str(path), expected) from None
    return p


def check_input_file(name: str, path: str | os.PathLike, expected: str = "an existing, readable file") -> Path:
    """`path` if it is an existing regular file that can be opened for reading; raises `InputFileError`."""
    p = Path(path)
    if not p.exists():
        raise InputFileError("file not found", name, str(path), expected)
    if not p.is_file():
        raise InputFileError("not a file", name, str(path), expected)
    try:
        with open(p, "rb") as f:
            f.read(1)
    except OSError as e:
        raise InputFileError(f"cannot read the file ({e.strerror or type(e).__name__})", name, str(path),
                             expected) from None
    return p


def one_line(e: BaseException, limit: int = 400) -> str:
    """The first line of an exception's message (its type name if empty), at most `limit` characters."""
    text = " ".join(str(e).split("\n")[0].split()) or type(e).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_fields(obj: Any, *, zero_ok: Iterable[str] = (), skip: Iterable[str] = ()) -> None:
    """Every number field of the dataclass `obj` (a config): an int, or a tuple of ints, must be an integer >= 1,
    a float finite and > 0; fields named in `zero_ok` may also be 0 (seeds, warm-up lengths). Booleans, strings
    and the fields in `skip` are left to the config's own checks."""
    import dataclasses

    zero_ok, skip = set(zero_ok), set(skip)
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        lo = 0 if f.name in zero_ok else 1
        items = v if isinstance(v, tuple) else (v,)
        for x in items:
            if isinstance(x, bool) or not isinstance(x, numbers.Real):
                continue
            if isinstance(x, numbers.Integral):
                check_int(f.name, x, lo)
            else:
                check_number(f.name, x, 0.0, lo_open=f.name not in zero_ok)
