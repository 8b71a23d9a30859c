"""Profiles and experiment configs.

One environment variable, ``BKEDIFF_PROFILE``, picks the size of every experiment (docs/DESIGN.md, "Profiles"):

* ``ci``: seconds per chapter; exercises code paths, numbers are not meaningful;
* ``book`` (default): what the rendered book shows, sized for 2 CPU cores;
* ``full``: a size that converges on 2 cores where ``book`` cannot, run once and recorded under ``results/``;
* ``paper``: the paper's hyperparameters, for a GPU machine; never run by tests.

An experiment declares a frozen dataclass whose fields are its hyperparameters and a class attribute ``SIZES``
mapping a profile to the fields that differ from the dataclass defaults::

    @dataclass(frozen=True)
    class ToyConfig(ExperimentConfig):
        n_train: int = 64
        epochs: int = 10
        seed: int = 0
        SIZES: ClassVar[dict] = {"ci": dict(n_train=16, epochs=1), "book": {}, "paper": dict(n_train=10_000)}

    cfg = ToyConfig.for_profile()          # the current profile
    print(ToyConfig.table())               # every profile side by side

A profile missing from ``SIZES`` falls back along ``full -> book`` (an experiment with no separate ``full`` size
converges in the ``book`` one); ``ci``, ``book`` and ``paper`` must be declared.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from typing import Any, ClassVar

PROFILES = ("ci", "book", "full", "paper")
DEFAULT_PROFILE = "book"
_FALLBACK = {"full": "book"}


def current_profile() -> str:
    """The profile named by ``BKEDIFF_PROFILE`` (default ``book``); raises on an unknown name."""
    name = os.environ.get("BKEDIFF_PROFILE", DEFAULT_PROFILE).strip() or DEFAULT_PROFILE
    if name not in PROFILES:
        raise ValueError(f"BKEDIFF_PROFILE={name!r} is not a profile; expected one of {', '.join(PROFILES)}")
    return name


@dataclass(frozen=True)
class ExperimentConfig:
    """Base class of every experiment config (see the module docstring)."""

    SIZES: ClassVar[dict[str, dict[str, Any]]] = {}

    @classmethod
    def resolve_profile(cls, profile: str | None = None) -> str:
        """The profile whose sizes `for_profile(profile)` uses, after the ``full -> book`` fallback."""
        name = current_profile() if profile is None else profile
        if name not in PROFILES:
            raise ValueError(f"profile={name!r} is not a profile; expected one of {', '.join(PROFILES)}")
        while name not in cls.SIZES and name in _FALLBACK:
            name = _FALLBACK[name]
        if name not in cls.SIZES:
            raise ValueError(f"{cls.__name__}.SIZES declares no {name!r} size (declared: {sorted(cls.SIZES)})")
        return name

    @classmethod
    def sizes(cls, profile: str, overrides: dict) -> dict:
        """The fields `profile` sets (``SIZES[profile]``); a config whose sizes depend on an override (an image
        policy's on ``obs='image'``) says so here."""
        return cls.SIZES[profile]

    @classmethod
    def for_profile(cls, profile: str | None = None, **overrides):
        """The config of `profile` (default: the current one), with keyword overrides applied last."""
        sizes = dict(cls.sizes(cls.resolve_profile(profile), overrides))
        sizes.update(overrides)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(sizes) - names
        if unknown:
            raise TypeError(f"{cls.__name__} has no field(s) {sorted(unknown)}; fields are {sorted(names)}")
        return cls(**sizes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data view (used for cache keys and recorded provenance)."""
        return {"__class__": type(self).__name__, **dataclasses.asdict(self)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, default=str)

    @classmethod
    def table(cls, highlight: str | None = None) -> str:
        """Every field under every profile, side by side, as a fixed-width text table.

        The column of `highlight` (default: the current profile) is marked with ``*``.
        """
        highlight = current_profile() if highlight is None else highlight
        cols = []
        for p in PROFILES:
            try:
                cols.append((p, cls.for_profile(p).to_dict()))
            except ValueError:
                continue
        names = [f.name for f in dataclasses.fields(cls)]
        head = ["field"] + [f"{p}*" if p == highlight else p for p, _ in cols]
        rows = [head] + [[n] + [_fmt(c[n]) for _, c in cols] for n in names]
        widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)

    def describe(self, profile: str | None = None) -> str:
        """A short header for the top of a chapter: class, profile and every field of this config."""
        prof = self.resolve_profile(profile)
        items = "\n".join(f"  {k} = {_fmt(v)}" for k, v in dataclasses.asdict(self).items())
        return f"{type(self).__name__} (profile {prof!r}):\n{items}"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)
