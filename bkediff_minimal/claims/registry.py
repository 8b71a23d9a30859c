"""One registered rule per claim id: measured numbers in, a `Decision` (measured text, value, status, note) out.

A rule is a function of keyword arguments (the numbers a chapter or a study measured) registered with
``@rule("T1")`` in the module of its part (`claims.theory`, `claims.pusht`, `claims.manufacturing`). Its
thresholds are constants of that module, its note is computed from the numbers, and a status that holds by
construction (the paper's statement cannot be measured as written, or the code makes it true) carries
``by_construction``, the reason, which the note then states. `decide` runs a rule; `record` runs it and writes the
claim record (`claims.records.write_record`), with the fingerprint of the rule beside that of the measuring code.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from .records import STATUSES, write_record

PARTS = {"T": "theory", "P": "pusht", "M": "manufacturing"}
RULES: dict[str, Callable[..., "Decision"]] = {}


@dataclass(frozen=True)
class Decision:
    """What a rule decided for one claim."""

    id: str
    measured: str
    value: Any
    status: str
    note: str
    by_construction: str = ""
    seeds: Any = field(default=())

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"{self.id}: status={self.status!r}; expected one of {STATUSES}")

    @property
    def full_note(self) -> str:
        """The note, followed by why the status holds by construction where it does."""
        if not self.by_construction:
            return self.note
        return f"{self.note} Status by construction: {self.by_construction}".strip()

    def as_record(self) -> dict:
        """The dict `record_decisions` (and the study's record) writes: id, measured, value, status, note, seeds."""
        return {"id": self.id, "measured": self.measured, "value": self.value, "status": self.status,
                "note": self.full_note, "seeds": self.seeds, "by_construction": bool(self.by_construction)}


def rule(claim_id: str):
    """Register the decorated function as the rule of `claim_id`."""
    def deco(fn):
        if claim_id in RULES and RULES[claim_id] is not fn:
            raise ValueError(f"a rule for {claim_id} is already registered ({RULES[claim_id].__qualname__})")
        fn.claim_id = claim_id
        RULES[claim_id] = fn
        return fn
    return deco


def rule_for(claim_id: str) -> Callable[..., Decision]:
    """The registered rule of `claim_id` (imports its part's module on first use)."""
    if claim_id not in RULES:
        part = PARTS.get(claim_id[:1])
        if part is None:
            raise KeyError(f"claim_id={claim_id!r}: no part for prefix {claim_id[:1]!r}")
        importlib.import_module(f"{__package__}.{part}")
    if claim_id not in RULES:
        raise KeyError(f"no rule registered for claim {claim_id!r}")
    return RULES[claim_id]


def all_rules() -> dict[str, Callable[..., Decision]]:
    """Every registered rule (all parts imported)."""
    for part in PARTS.values():
        importlib.import_module(f"{__package__}.{part}")
    return dict(RULES)


def decide(claim_id: str, **numbers: Any) -> Decision:
    """Run the rule of `claim_id` on the measured `numbers`."""
    d = rule_for(claim_id)(**numbers)
    if d.id != claim_id:
        raise ValueError(f"the rule of {claim_id} returned a decision for {d.id}")
    return d


def record(claim_id: str, *, seeds: Iterable[int] | str = (), experiment: str = "", profile: str | None = None,
           produced_by: Iterable[Any] = (), config: Any = None, **numbers: Any) -> Decision:
    """Decide `claim_id` from `numbers` and write its record; returns the decision (a chapter prints or asserts
    on it). `seeds`, `experiment`, `profile`, `produced_by` and `config` go to the record (`claims.records.write_record`)."""
    d = decide(claim_id, **numbers)
    write_record(claim_id, d.measured, status=d.status, note=d.full_note, value=_jsonable(d.value),
                 seeds=seeds if seeds != () else d.seeds, produced_by=produced_by, rule_code=[rule_for(claim_id)],
                 experiment=experiment, profile=profile, config=config)
    return d


def record_decisions(decisions: Iterable[Decision | dict], *, experiment: str, ids: Iterable[str] | None = None,
                     profile: str | None = None, recorded: bool = False, note_suffix: str = "",
                     produced_by: Iterable[Any] = (), config: Any = None,
                     machine: dict | None = None) -> list[Path]:
    """Write the records of already-made decisions (e.g. every claim a PushT study answers; `ids` picks some)."""
    keep = None if ids is None else set(ids)
    paths = []
    for d in decisions:
        d = d.as_record() if isinstance(d, Decision) else d
        if keep is not None and d["id"] not in keep:
            continue
        paths.append(write_record(d["id"], d["measured"], status=d["status"], note=d["note"] + note_suffix,
                                  value=_jsonable(d["value"]), seeds=d["seeds"], produced_by=produced_by,
                                  rule_code=[rule_for(d["id"])], experiment=experiment, profile=profile,
                                  recorded=recorded, config=config, machine=machine))
    return paths


def _jsonable(v: Any) -> Any:
    import json

    import numpy as np

    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.bool_,)):
            return bool(o)
        return float(o)

    return json.loads(json.dumps(v, default=default))
