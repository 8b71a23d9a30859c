"""Progress bars for long work.

A thin wrapper over tqdm so every loop in the library looks the same. Bars go to stderr and are switched off with
``BKEDIFF_PROGRESS=0`` (the book build and the notebook tests do this: an executed page should show results, not
hundreds of carriage returns).
"""
from __future__ import annotations

import os
import sys

from tqdm.std import tqdm


class _Bar(tqdm):
    """A tqdm bar that erases its line when it closes during an exception (the work inside it failed, or the
    consumer's loop body raised), so that the one-line refusal that follows is the only line left."""

    def close(self):
        if sys.exc_info()[0] is not None:
            self.leave = False
        super().close()


def progress(iterable=None, *, desc: str | None = None, total: int | None = None, **kwargs):
    """`tqdm(iterable)` unless ``BKEDIFF_PROGRESS=0``; extra keyword arguments go to tqdm. A bar whose work raises
    erases itself."""
    disable = os.environ.get("BKEDIFF_PROGRESS", "1") == "0"
    return _Bar(iterable, desc=desc, total=total, disable=disable, dynamic_ncols=True, **kwargs)
