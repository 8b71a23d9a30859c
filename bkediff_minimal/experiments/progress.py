"""Progress bars for long work.

A thin wrapper over tqdm so every loop in the library looks the same. Bars go to stderr and are switched off with
``BKEDIFF_PROGRESS=0`` (the book build and the notebook tests do this: an executed page should show results, not
hundreds of carriage returns).
"""
from __future__ import annotations

import os

from tqdm.std import tqdm


def progress(iterable=None, *, desc: str | None = None, total: int | None = None, **kwargs):
    """`tqdm(iterable)` unless ``BKEDIFF_PROGRESS=0``; extra keyword arguments go to tqdm."""
    disable = os.environ.get("BKEDIFF_PROGRESS", "1") == "0"
    return tqdm(iterable, desc=desc, total=total, disable=disable, dynamic_ncols=True, **kwargs)
