"""The HJ safety filter on the SimPy CONWIP line: runs, events and the certification metrics (M12 to M14).

The filter (`bkediff_minimal.hj.filter.SafetyFilter`) works on the 2-D abstraction x = (q_c, q_d) =
(queue at S2, queue at S3); the line (`bkediff_minimal.conwip.line.simulate_line`) calls
``dispatch(t, queues) -> (u1, u2)`` once per step, with ``queues`` the jobs *at* each station (waiting plus in
service), so the filter sees x = (queues[1], queues[2]). Events are defined on the *simulated line*, not on the
envelope (the line's WIP cap means q_c can never exceed 20, so the envelope's "q_c > 20" cannot be the event):

* **deadlock step**: S2 holds every card of the WIP cap, q_c >= wip_cap: the five other stations are empty and
  the line moves only as fast as S2 (counted per step, and per episode = entries into that condition);
* **starvation step**: S3 is idle with an empty queue, q_d == 0;
* **S3 held step**: the filter holds S3 (u2 = 0) while it has work (q_d > 0): idle time the filter causes;
* **decision outside the envelope**: a step whose state has V(x) <= 0 (not certified over the horizon);
* **unsafe decision**: a step with V(x) <= margin whose decision is not among the certified controls
  argmax_u grad V . f (the filter makes this zero by construction);
* **false positive** (M12): an override after which a counterfactual run, identical up to that step (same seed:
  common random numbers), taking the nominal decision at that step and the filter afterwards, shows no deadlock
  or starvation step within ``fp_window`` steps, i.e. the block was not needed on that sample path.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..conwip.line import LineConfig, simulate_line
from ..errors import check_int, check_number, check_numbers
from ..experiments.config import ExperimentConfig
from ..experiments.progress import progress
from .dispatch import MAX_HORIZON, DispatchModel, envelope
from .filter import SafetyFilter

NOMINAL = (1, 1)  # the uncontrolled policy: both gates always open (the line's own default)


@dataclass(frozen=True)
class FilterConfig(ExperimentConfig):
    """The filter experiment: line runs, filter horizon and margin, false-positive check, sensitivity sweep."""

    n_runs: int = 100
    n_steps: int = 1000
    warmup_steps: int = 50
    seed0: int = 1000
    horizon: float = 16.0  # the forecaster's planning window H = 16 steps
    margin: float = 0.5
    fp_samples_per_run: int = 5
    fp_window: int = 16
    sweep_horizons: tuple = (0.0, 4.0, 8.0, 16.0, 32.0)
    sweep_margins: tuple = (0.0, 0.5, 1.5, 2.5)
    sweep_runs: int = 20
    SIZES: ClassVar[dict] = {
        "ci": dict(n_runs=3, n_steps=200, fp_samples_per_run=2, sweep_horizons=(4.0, 16.0),
                   sweep_margins=(0.5, 1.5), sweep_runs=2),
        "book": {},
        "paper": dict(n_steps=5000),
    }

    def __post_init__(self):
        for name in ("n_runs", "n_steps", "fp_samples_per_run", "fp_window", "sweep_runs"):
            check_int(name, getattr(self, name), 1)
        check_int("warmup_steps", self.warmup_steps, 0)
        check_int("seed0", self.seed0, 0)
        check_number("horizon", self.horizon, 0.0, MAX_HORIZON)
        check_number("margin", self.margin, 0.0)
        check_numbers("sweep_horizons", self.sweep_horizons, 0.0, MAX_HORIZON)
        check_numbers("sweep_margins", self.sweep_margins, 0.0)


def make_filter(horizon: float, margin: float, model: DispatchModel = DispatchModel()) -> SafetyFilter:
    """The filter of the public dispatch model at `horizon` (time steps) with `margin`."""
    sol = envelope([float(horizon)], model=model, dynamics="public")
    return SafetyFilter(sol.grid, sol.values[-1], sol.dynamics, margin=margin)


class FilteredDispatch:
    """``dispatch(t, queues)`` for `simulate_line`: the filter applied to the nominal decision (cached per state).

    ``override_at``: the step index (after warm-up) at which the nominal decision is taken unfiltered (the
    counterfactual of the false-positive check).
    """

    def __init__(self, safety_filter: SafetyFilter, nominal=NOMINAL, override_at: int | None = None):
        self.filter, self.nominal, self.override_at = safety_filter, tuple(nominal), override_at
        self.k = 0
        self.cache: dict = {}

    def decide(self, qc: int, qd: int) -> tuple:
        key = (int(qc), int(qd))
        if key not in self.cache:
            u, _ = self.filter((float(qc), float(qd)), self.nominal)
            self.cache[key] = (int(u[0]), int(u[1]))
        return self.cache[key]

    def __call__(self, t, queues):
        k, self.k = self.k, self.k + 1
        if k == self.override_at:
            return self.nominal
        return self.decide(queues[1], queues[2])


def line_events(queues: np.ndarray, decisions: np.ndarray, wip_cap: int) -> dict:
    """Per-step event indicators of one run (module docstring): deadlock, starvation, S3 held."""
    qc, qd = queues[:, 1], queues[:, 2]
    dead = qc >= wip_cap
    return dict(deadlock=dead, deadlock_entry=dead & ~np.r_[False, dead[:-1]], starvation=qd == 0,
                s3_held=(decisions[:, 1] == 0) & (qd > 0))


def _envelope_stats(f: SafetyFilter, queues: np.ndarray, decisions: np.ndarray) -> dict:
    outside = unsafe = 0
    cache: dict = {}
    for (qc, qd), u in zip(queues[:, 1:3], decisions):
        key = (int(qc), int(qd))
        if key not in cache:
            x = (float(qc), float(qd))
            v = f.value(x)
            cert = {tuple(int(a) for a in f.dynamics.controls[j]) for j in f.certified_controls(x)}
            cache[key] = (v, cert)
        v, cert = cache[key]
        outside += v <= 0
        unsafe += (v <= f.margin) and (tuple(int(a) for a in u) not in cert)
    return dict(outside=int(outside), unsafe=int(unsafe))


def run_pair(f: SafetyFilter, line: LineConfig, n_steps: int, seed: int, uncontrolled_cache: dict | None = None
             ) -> dict:
    """One seed, uncontrolled and filtered (common random numbers): counts of every event and the traces.

    The uncontrolled run does not depend on the filter; pass a dict as `uncontrolled_cache` to simulate it once
    per (seed, n_steps) across filters (its envelope statistics are recomputed for each filter).
    """
    out = {}
    for arm in ("uncontrolled", "filtered"):
        if arm == "uncontrolled" and uncontrolled_cache is not None and (seed, n_steps) in uncontrolled_cache:
            queues, decisions, thr = uncontrolled_cache[(seed, n_steps)]
        else:
            disp = FilteredDispatch(f) if arm == "filtered" else (lambda t, q: NOMINAL)
            tr = simulate_line(line, n_steps, seed, disp)
            queues, decisions, thr = tr.queues, tr.dispatch, tr.throughput
            if arm == "uncontrolled" and uncontrolled_cache is not None:
                uncontrolled_cache[(seed, n_steps)] = (queues, decisions, thr)
        ev = line_events(queues, decisions, line.wip_cap)
        stats = {k: int(v.sum()) for k, v in ev.items()}
        stats.update(_envelope_stats(f, queues, decisions))
        stats["overrides"] = int(np.sum(np.any(decisions != np.array(NOMINAL), axis=1)))
        stats["throughput"] = thr
        stats["steps"] = int(n_steps)
        out[arm] = dict(stats=stats, queues=queues[:, 1:3].astype(np.int16), dispatch=decisions)
    return out


def false_positive_checks(f: SafetyFilter, line: LineConfig, n_steps: int, seed: int, dispatch: np.ndarray,
                          n_samples: int, window: int, rng: np.random.Generator) -> list[dict]:
    """For up to `n_samples` overrides of a filtered run: was the block needed (counterfactual replay)?"""
    over = np.flatnonzero(np.any(dispatch != np.array(NOMINAL), axis=1))
    over = over[over + window < n_steps]
    picks = rng.choice(over, size=min(n_samples, len(over)), replace=False) if len(over) else []
    res = []
    for k in sorted(int(i) for i in picks):
        tr = simulate_line(line, k + window + 1, seed, FilteredDispatch(f, override_at=k))
        ev = line_events(tr.queues, tr.dispatch, line.wip_cap)
        fail = bool(np.any(ev["deadlock"][k + 1:] | ev["starvation"][k + 1:]))
        res.append(dict(step=k, failure_after_nominal=fail, false_positive=not fail))
    return res


def evaluate_filter(cfg: FilterConfig, horizon: float | None = None, margin: float | None = None,
                    n_runs: int | None = None, fp: bool = True, keep_traces: int = 1, desc: str = "runs",
                    uncontrolled_cache: dict | None = None) -> dict:
    """`n_runs` seeded pairs of runs; totals, rates, and (``fp``) the false-positive checks."""
    horizon = cfg.horizon if horizon is None else horizon
    margin = cfg.margin if margin is None else margin
    n_runs = cfg.n_runs if n_runs is None else n_runs
    f = make_filter(horizon, margin)
    line = LineConfig(warmup_steps=cfg.warmup_steps)
    rng = np.random.default_rng(cfg.seed0)
    per_run, fps, traces = [], [], []
    for r in progress(range(n_runs), desc=desc):
        seed = cfg.seed0 + r
        pair = run_pair(f, line, cfg.n_steps, seed, uncontrolled_cache)
        per_run.append({arm: pair[arm]["stats"] for arm in pair})
        if r < keep_traces:
            traces.append(pair)
        if fp:
            fps += false_positive_checks(f, line, cfg.n_steps, seed, pair["filtered"]["dispatch"],
                                         cfg.fp_samples_per_run, cfg.fp_window, rng)
    return summarize(per_run, fps, horizon, margin) | dict(traces=traces, filter=f)


def summarize(per_run: list[dict], fps: list[dict], horizon: float, margin: float) -> dict:
    """Totals over runs and the rates of M12 to M14."""
    tot = {arm: {k: sum(p[arm][k] for p in per_run) for k in per_run[0][arm]} for arm in ("uncontrolled",
                                                                                           "filtered")}
    u, f = tot["uncontrolled"], tot["filtered"]
    thr_u = np.array([p["uncontrolled"]["throughput"] for p in per_run])
    thr_f = np.array([p["filtered"]["throughput"] for p in per_run])
    n_fp = sum(x["false_positive"] for x in fps)
    return dict(
        horizon=horizon, margin=margin, n_runs=len(per_run), totals=tot,
        outside_share=dict(uncontrolled=u["outside"] / u["steps"], filtered=f["outside"] / f["steps"]),
        unsafe_share=dict(uncontrolled=u["unsafe"] / u["steps"], filtered=f["unsafe"] / f["steps"]),
        override_share=f["overrides"] / f["steps"],
        deadlock_prevented=u["deadlock"] - f["deadlock"],
        deadlock_reduction=(u["deadlock"] - f["deadlock"]) / u["deadlock"] if u["deadlock"] else float("nan"),
        starvation_reduction=(u["starvation"] - f["starvation"]) / u["starvation"] if u["starvation"]
        else float("nan"),
        throughput=dict(uncontrolled=float(thr_u.mean()), filtered=float(thr_f.mean())),
        throughput_lost=float((thr_u.mean() - thr_f.mean()) / thr_u.mean()),
        fp_checked=len(fps), fp_count=int(n_fp), fp_rate=n_fp / len(fps) if fps else float("nan"),
        per_run=per_run,
    )


def filter_experiment(cfg: FilterConfig) -> dict:
    """The chapter's whole filter experiment as plain data + arrays (for `bkediff_minimal.experiments.cached`):
    the main evaluation at (cfg.horizon, cfg.margin) with the false-positive checks, one pair of traces, and
    the horizon x margin sweep (without false-positive checks, on ``sweep_runs`` seeds)."""
    unc: dict = {}  # uncontrolled runs, shared by the main evaluation and every sweep cell
    main = evaluate_filter(cfg, desc="filter: main runs", uncontrolled_cache=unc)
    tr = main["traces"][0]
    out = {k: v for k, v in main.items() if k not in ("traces", "filter", "per_run")}
    for arm in ("uncontrolled", "filtered"):
        out[f"per_run_deadlock_{arm}"] = np.array([p[arm]["deadlock"] for p in main["per_run"]])
        out[f"per_run_starvation_{arm}"] = np.array([p[arm]["starvation"] for p in main["per_run"]])
        out[f"trace_queues_{arm}"] = tr[arm]["queues"]
        out[f"trace_dispatch_{arm}"] = tr[arm]["dispatch"]
    sweep = []
    for h in cfg.sweep_horizons:
        for m in cfg.sweep_margins:
            s = evaluate_filter(cfg, horizon=h, margin=m, n_runs=cfg.sweep_runs, fp=False, keep_traces=0,
                                desc=f"sweep T={h:g} m={m:g}", uncontrolled_cache=unc)
            u, f = s["totals"]["uncontrolled"], s["totals"]["filtered"]
            sweep.append(dict(horizon=h, margin=m, outside_uncontrolled=s["outside_share"]["uncontrolled"],
                              outside_filtered=s["outside_share"]["filtered"],
                              unsafe_uncontrolled=s["unsafe_share"]["uncontrolled"],
                              override_share=s["override_share"], deadlock_uncontrolled=u["deadlock"],
                              deadlock_filtered=f["deadlock"], starvation_uncontrolled=u["starvation"],
                              starvation_filtered=f["starvation"], s3_held=f["s3_held"],
                              throughput_lost=s["throughput_lost"]))
    out["sweep"] = sweep
    return out
