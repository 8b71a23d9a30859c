"""The artifact cache, checkpoints and safe weight loading (docs/DESIGN.md, "Artifacts and caching").

A result is stored under ``_artifacts/<name>/<key>/`` where `key` hashes the config and the *fingerprint* of the
code that produced it (`provenance`: the meaning hash of every project module in the import closure of `compute`,
and the content of every data file that code names or that the caller passes as `inputs`), so an edited module or
data file invalidates exactly what it produced and a chapter never shows a stale number.

Writes are safe under concurrency: one lock per key (`filelock`), unique temporary names and atomic renames, so
any number of processes computing one key leave one valid entry and the others read it. An unreadable entry (a
truncated ``arrays.npz``, a half-written ``result.json``) is named in one line and recomputed; an unreadable
checkpoint falls back to the previous one or to a fresh start, saying which.

Weights are plain state dicts loaded with ``torch.load(..., weights_only=True)``: nothing on disk is unpickled beyond
tensors and plain containers.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
from filelock import FileLock

from ..errors import InputFileError
from ..paths import artifact_root
from .provenance import fingerprint_of


class CorruptFileError(ValueError):
    """A cache entry, checkpoint or weight file that exists but cannot be read (truncated, not the format)."""


def read_json_file(path: str | os.PathLike, expected: str = "a JSON file written by this package") -> Any:
    """The JSON in `path` (a record, a summary, a unit's results), or a one-line `InputFileError` that names the
    file: missing, unreadable, or not JSON (truncated). Plain data only: nothing in it is imported or run."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputFileError("file not found", "file", str(path), expected) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(f"cannot read the file ({getattr(e, 'strerror', None) or type(e).__name__})", "file",
                             str(path), expected) from None
    except ValueError as e:
        raise InputFileError(f"not readable JSON ({str(e)[:80]})", "file", str(path), expected) from None


def read_arrays(path: str | os.PathLike, expected: str = "an .npz of arrays written by this package") -> dict:
    """Every array of the .npz `path`, read now (``allow_pickle=False``: an object array, which could carry
    code, is refused), or a one-line `InputFileError` naming the file (missing, truncated, random bytes)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError("file not found", "file", str(path), expected)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ValueError as e:
        what = "holds object arrays (pickled data), which are never loaded" if "pickle" in str(e) else \
            f"not readable ({str(e)[:80]})"
        raise InputFileError(what, "file", str(path), expected) from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, AttributeError) as e:
        raise InputFileError(f"not a readable .npz (truncated, or not one: {str(e)[:80] or type(e).__name__})",
                             "file", str(path), expected) from None


def warn(message: str) -> None:
    """One line on stderr (the cache's and checkpoints' recoveries)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------- atomic writes
def _tmp_beside(path: Path, suffix: str = ".tmp") -> Path:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    return Path(tmp)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` through a unique temporary file and an atomic rename (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_beside(path)
    try:
        tmp.write_text(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_savez(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """`np.savez_compressed` to `path` through a unique temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_beside(path, ".tmp.npz")
    try:
        np.savez_compressed(tmp, **arrays)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


# ------------------------------------------------------------------------------------------------ keys
def source_hash(*code: Any, inputs: Iterable[str | os.PathLike] = ()) -> str:
    """Fingerprint hash (16 hex digits) of the code behind `code` (modules, module names, functions, classes,
    script paths; `provenance.roots_of`) and of the data files it names or `inputs` lists."""
    return fingerprint_of(*code, inputs=inputs)["hash"]


def config_json(config: Any) -> str:
    """The JSON text a config is keyed and recorded by: its own ``to_json`` (an `ExperimentConfig`), else sorted
    JSON of the plain data."""
    if hasattr(config, "to_json"):
        return config.to_json()
    return json.dumps(config, sort_keys=True, default=str)


def cache_key(config: Any, compute: Any, code: Iterable[Any] = (), inputs: Iterable[str | os.PathLike] = ()) -> str:
    """Key of a result: hash of the config's JSON and of the fingerprint of `compute` (plus `code`, `inputs`)."""
    h = hashlib.sha256()
    h.update(config_json(config).encode())
    h.update(source_hash(compute, *code, inputs=inputs).encode())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------------------------- cache
def _read_entry(out: Path) -> dict | None:
    """The stored result of entry `out`, None if there is none; raises `CorruptFileError` if it is unreadable."""
    done = out / "result.json"
    if not done.exists():
        return None
    try:
        data = json.loads(done.read_text())
        meta, result = data["meta"], dict(data["result"])
    except (ValueError, KeyError, TypeError, OSError) as e:
        raise CorruptFileError(f"{done}: {type(e).__name__}: {e}") from None
    names = meta.get("arrays")
    npz = out / "arrays.npz"
    if names or (names is None and npz.exists()):
        try:
            with np.load(npz, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
            raise CorruptFileError(f"{npz}: {type(e).__name__}: {e}") from None
        if names is not None and sorted(arrays) != sorted(names):
            raise CorruptFileError(f"{npz}: holds {sorted(arrays)[:4]}..., expected {sorted(names)[:4]}...")
        result.update(arrays)
    result["_meta"] = meta
    result["_dir"] = str(out / "work")
    return result


def _drop_entry(out: Path) -> None:
    for f in ("result.json", "arrays.npz"):
        (out / f).unlink(missing_ok=True)


def cached(
    name: str,
    config: Any,
    compute: Callable[[Path], dict],
    *,
    code: Iterable[Any] = (),
    inputs: Iterable[str | os.PathLike] = (),
    refresh: bool = False,
) -> dict:
    """Return the cached result of `compute`, running it once per (config, code, data).

    The key covers `config` and the fingerprint of `compute`: the import closure of its module, or, for a function
    defined outside the package (a chapter's lambda), of the project objects it references, plus its bytecode.
    `code` adds further roots (a library function the result depends on that `compute` reaches only indirectly),
    `inputs` files outside the package that `compute` reads (their bytes are hashed).

    `compute(workdir)` receives an empty-or-partial working directory (for checkpoints, so an interrupted run
    resumes) and returns a dict whose values are JSON data or numpy arrays. Arrays are stored in ``arrays.npz``,
    the rest in ``result.json``; the returned dict has the same structure on a cache hit. The working directory
    persists after success, so `compute` may also leave weight files there (find them with ``result['_dir']``).
    Concurrent callers of one key wait for the first and read its entry; an unreadable entry is recomputed.
    """
    if not callable(compute):
        raise TypeError(f"cached(name={name!r}, config, compute): compute must be a callable of the work folder, got "
                        f"{type(compute).__name__} (module lists are no longer passed: dependencies are computed)")
    code, inputs = list(code), [Path(p) for p in inputs]
    fp = fingerprint_of(compute, *code, inputs=inputs)
    h = hashlib.sha256()
    h.update(config_json(config).encode())
    h.update(fp["hash"].encode())
    key = h.hexdigest()[:16]
    out = artifact_root() / name / key
    if not refresh:
        try:
            hit = _read_entry(out)
        except CorruptFileError:
            hit = None  # decided under the lock below
        if hit is not None:
            return hit
    out.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(out) + ".lock"):
        if refresh:
            shutil.rmtree(out, ignore_errors=True)
            refresh = False
        try:
            hit = _read_entry(out)
        except CorruptFileError as e:
            warn(f"cache entry {name}/{key} is unreadable ({e}); recomputing it")
            _drop_entry(out)
            hit = None
        if hit is not None:
            return hit
        work = out / "work"
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        result = compute(work)
        arrays = {k: np.asarray(v) for k, v in result.items() if isinstance(v, np.ndarray)}
        plain = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
        meta = {
            "name": name,
            "key": key,
            "config": json.loads(config_json(config)),
            "source_hash": fp["hash"],
            "modules": fp["modules"],
            "data": fp["data"],
            "arrays": sorted(arrays),
            "wall_s": time.perf_counter() - t0,
        }
        if arrays:
            atomic_savez(out / "arrays.npz", **arrays)
        # result.json last: an entry counts as done only once everything it names is in place
        atomic_write_text(out / "result.json", json.dumps({"meta": meta, "result": plain}, default=_json_default,
                                                          indent=1))
        return _read_entry(out)


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"cannot store {type(o).__name__} in result.json; return a numpy array or plain data")


# ----------------------------------------------------------------------------------------------- weights
def save_state_dict(state: Any, path: str | os.PathLike) -> Path:
    """Save a module's (or a plain) state dict atomically as a torch file of tensors and plain data."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = state.state_dict() if hasattr(state, "state_dict") else state
    tmp = _tmp_beside(path)
    try:
        torch.save(sd, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_state_file(path: str | os.PathLike) -> Any:
    """``torch.load(path, weights_only=True)`` with one-line errors: `FileNotFoundError` for a missing file,
    `CorruptFileError` for a truncated file, random bytes or a file holding anything but tensors and plain data."""
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint path={str(path)!r} does not exist")
    try:
        with warnings.catch_warnings():  # a legacy pickle's "Detected pickle protocol" warning: the refusal says it
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    # torch's weights-only unpickler fails in many ways on a file that only looks like a pickle (a text file whose
    # first byte is an opcode: IndexError, KeyError, TypeError): each is this one-line refusal
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError, IndexError,
            KeyError, TypeError, AttributeError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise CorruptFileError(f"path={str(path)!r} is not a readable torch weights file (truncated, or not one: "
                               f"{first})") from None


def load_state_dict(model: Any, path: str | os.PathLike) -> Any:
    """Load weights saved by `save_state_dict` into `model`, safely and with a clear error on a mismatch.

    Uses ``weights_only=True`` (`read_state_file`). A missing or unexpected key, or a tensor whose shape differs
    from the model's, raises ``ValueError`` naming the key and both shapes (instead of torch's long generic message).
    """
    path = Path(path)
    sd = read_state_file(path)
    if not isinstance(sd, dict):
        raise ValueError(f"checkpoint {path} holds a {type(sd).__name__}, expected a state dict")
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    if missing or unexpected:
        raise ValueError(
            f"checkpoint {path} does not match {type(model).__name__}: missing keys {missing[:5]}, "
            f"unexpected keys {unexpected[:5]}"
        )
    for k, v in sd.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise ValueError(
                f"checkpoint {path}: tensor {k!r} has shape {tuple(v.shape)} but the model expects "
                f"{tuple(own[k].shape)} (was it trained with another config?)"
            )
    model.load_state_dict(sd)
    return model


class Checkpointer:
    """Periodic training checkpoints in one folder, so an interrupted run resumes where it stopped.

    ``save(step, **state)`` writes ``ckpt.pt`` atomically (each value a state dict or plain data) and keeps the one
    before as ``ckpt.prev.pt``; ``load()`` returns ``(step, state)`` or ``(0, None)`` when there is none yet. An
    unreadable checkpoint (a truncated file) is reported in one line and the previous one is used, or training
    starts from scratch if none is readable.
    """

    def __init__(self, folder: str | os.PathLike, filename: str = "ckpt.pt"):
        self.path = Path(folder) / filename
        stem, suffix = os.path.splitext(filename)
        self.prev = Path(folder) / f"{stem}.prev{suffix}"

    def save(self, step: int, **state: Any) -> None:
        payload = {k: (v.state_dict() if hasattr(v, "state_dict") else v) for k, v in state.items()}
        payload["step"] = int(step)
        if self.path.exists():
            os.replace(self.path, self.prev)
        save_state_dict(payload, self.path)

    def load(self) -> tuple[int, dict | None]:
        tried = []
        for p in (self.path, self.prev):
            if not p.exists():
                continue
            try:
                payload = read_state_file(p)
                step = int(payload.pop("step"))
            except (CorruptFileError, KeyError, TypeError, ValueError, AttributeError) as e:
                tried.append(f"{p.name} unreadable ({str(e)[:100]})")
                continue
            if tried:
                warn(f"checkpoint {'; '.join(tried)}: resuming from {p} at step {step}")
            return step, payload
        if tried:
            warn(f"checkpoint {'; '.join(tried)}: no readable checkpoint in {self.path.parent}, training from scratch")
        return 0, None
