"""The artifact cache, checkpoints and safe weight loading (DESIGN.md, "Artifacts and caching").

A result is stored under ``_artifacts/<name>/<key>/`` where `key` hashes the config and the *source* of the library
modules that produced it, so an edited module invalidates what it produced and a chapter never shows a stale number.
Weights are plain state dicts loaded with ``torch.load(..., weights_only=True)``: nothing on disk is unpickled beyond
tensors and plain containers.
"""
from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import shutil
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, Iterable

import numpy as np

from ..paths import artifact_root


def _module_files(module: ModuleType | str) -> list[Path]:
    mod = importlib.import_module(module) if isinstance(module, str) else module
    path = Path(inspect.getfile(mod))
    if path.name == "__init__.py":  # a package: every .py under it
        return sorted(path.parent.rglob("*.py"))
    return [path]


def source_hash(modules: Iterable[ModuleType | str]) -> str:
    """SHA-256 (first 16 hex digits) of the source files of `modules` (a package counts all its files)."""
    h = hashlib.sha256()
    files = sorted({f for m in modules for f in _module_files(m)})
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _config_json(config: Any) -> str:
    if hasattr(config, "to_json"):
        return config.to_json()
    return json.dumps(config, sort_keys=True, default=str)


def cache_key(config: Any, modules: Iterable[ModuleType | str]) -> str:
    """Key of a result: hash of the config's JSON and of the producing modules' source."""
    h = hashlib.sha256()
    h.update(_config_json(config).encode())
    h.update(source_hash(modules).encode())
    return h.hexdigest()[:16]


def cached(
    name: str,
    config: Any,
    modules: Iterable[ModuleType | str],
    compute: Callable[[Path], dict],
    *,
    refresh: bool = False,
) -> dict:
    """Return the cached result of `compute`, running it once per (config, source).

    `compute(workdir)` receives an empty-or-partial working directory (for checkpoints, so an interrupted run
    resumes) and returns a dict whose values are JSON data or numpy arrays. Arrays are stored in ``arrays.npz``,
    the rest in ``result.json``; the returned dict has the same structure on a cache hit. The working directory
    persists after success, so `compute` may also leave weight files there (find them with ``result['_dir']``).
    """
    modules = list(modules)
    key = cache_key(config, modules)
    out = artifact_root() / name / key
    done = out / "result.json"
    if refresh and out.exists():
        shutil.rmtree(out)
    if not done.exists():
        work = out / "work"
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        result = compute(work)
        arrays = {k: np.asarray(v) for k, v in result.items() if isinstance(v, np.ndarray)}
        plain = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
        meta = {
            "name": name,
            "key": key,
            "config": json.loads(_config_json(config)),
            "source_hash": source_hash(modules),
            "wall_s": time.perf_counter() - t0,
        }
        if arrays:
            np.savez_compressed(out / "arrays.npz", **arrays)
        tmp = out / "result.json.tmp"
        tmp.write_text(json.dumps({"meta": meta, "result": plain}, default=_json_default, indent=1))
        os.replace(tmp, done)  # atomic: a half-written result never counts as done
    data = json.loads(done.read_text())
    result = dict(data["result"])
    if (out / "arrays.npz").exists():
        with np.load(out / "arrays.npz", allow_pickle=False) as z:
            result.update({k: z[k] for k in z.files})
    result["_meta"] = data["meta"]
    result["_dir"] = str(out / "work")
    return result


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
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(sd, tmp)
    os.replace(tmp, path)
    return path


def load_state_dict(model: Any, path: str | os.PathLike) -> Any:
    """Load weights saved by `save_state_dict` into `model`, safely and with a clear error on a mismatch.

    Uses ``weights_only=True``. A missing or unexpected key, or a tensor whose shape differs from the model's,
    raises ``ValueError`` naming the key and both shapes (instead of torch's long generic message).
    """
    import torch

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint path={str(path)!r} does not exist")
    sd = torch.load(path, map_location="cpu", weights_only=True)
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

    ``save(step, **state)`` writes ``ckpt.pt`` atomically (each value a state dict or plain data);
    ``load()`` returns ``(step, state)`` or ``(0, None)`` when there is none yet.
    """

    def __init__(self, folder: str | os.PathLike, filename: str = "ckpt.pt"):
        self.path = Path(folder) / filename

    def save(self, step: int, **state: Any) -> None:
        payload = {k: (v.state_dict() if hasattr(v, "state_dict") else v) for k, v in state.items()}
        payload["step"] = int(step)
        save_state_dict(payload, self.path)

    def load(self) -> tuple[int, dict | None]:
        import torch

        if not self.path.exists():
            return 0, None
        payload = torch.load(self.path, map_location="cpu", weights_only=True)
        return int(payload.pop("step")), payload
