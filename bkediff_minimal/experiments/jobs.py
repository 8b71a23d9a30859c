"""Work items shared by several processes: each item has a folder, a process claims an item by holding a file lock
in it (`filelock`; the operating system releases the lock when its process ends, so a crashed worker leaves no
stale claim), and `run_claimed` works through a list of items, skipping the finished ones and those another
process holds. The PushT study's plan runners (`pusht.study.run_plan`, `run_plan_across`) are its users.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Iterable, TypeVar

from filelock import FileLock, Timeout

LOCK_NAME = "claim.lock"
#: The type of a work item (whatever the caller's items are).
Item = TypeVar("Item")


def try_claim(folder: str | Path) -> FileLock | None:
    """Claim `folder` (created if missing) for this process: its held lock, or None if another process holds it.
    Release it with ``lock.release()``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lock = FileLock(folder / LOCK_NAME)
    try:
        lock.acquire(blocking=False)
    except Timeout:
        return None
    return lock


def is_claimed(folder: str | Path) -> bool:
    """Does some process (this one included, through another lock object) hold `folder`'s claim now?"""
    if not (Path(folder) / LOCK_NAME).exists():
        return False
    lock = try_claim(folder)
    if lock is None:
        return True
    lock.release()
    return False


def run_claimed(items: Iterable[Item], folder_of: Callable[[Item], Path], is_done: Callable[[Path], bool],
                run: Callable[[Item, Path, float | None], bool], max_wall_s: float | None = None) -> int:
    """Work through `items` in order: skip an item whose folder `is_done` or that another process holds; claim
    the others one at a time and call ``run(item, folder, seconds_left)`` (seconds_left None without
    `max_wall_s`), which returns True when it finished the item and False to stop (out of time). The claim is
    released after each item. Returns the number of items finished by this call."""
    t0 = time.perf_counter()
    n = 0
    for item in items:
        folder = Path(folder_of(item))
        if is_done(folder):
            continue
        lock = try_claim(folder)
        if lock is None:
            continue
        try:
            left = None if max_wall_s is None else max_wall_s - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                break
            if not run(item, folder, left):
                break
            n += 1
        finally:
            lock.release()
    return n
