"""The six-station CONWIP line as a SimPy discrete-event model (the paper's Appendix, "Manufacturing Flow
Prediction and Certified Dispatch"; docs/DESIGN.md, "Manufacturing line").

Interface (stable; the Hamilton-Jacobi safety filter builds on it)::

    from bkediff_minimal.conwip.line import LineConfig, simulate_line
    cfg = LineConfig()                       # 6 stations, WIP cap 20, lambda = 1.0, S2 (index 1) the bottleneck
    cfg.service_rates()                      # array([1.3, 0.715, 1.3, 1.3, 1.3, 1.3])
    trace = simulate_line(cfg, n_steps=1000, seed=0, dispatch=None)

* Jobs arrive as a Poisson process of rate ``arrival_rate`` per time step and wait *outside* the line while the
  work in process (WIP, jobs released and not yet finished at the last station) is at ``wip_cap``; a job leaving
  the last station frees its card and the oldest outside job is released into station 1 at once (CONWIP,
  Spearman et al. 1990). Stations are single servers in series with unlimited buffers (the cap bounds them all);
  service times are Gamma(shape ``gamma_shape``, mean ``1 / mu_k``), so ``gamma_shape = 1`` is exponential and
  larger shapes are more regular (squared coefficient of variation ``1 / gamma_shape``).
* ``saturated=True`` makes the line closed: every departing job is replaced at once by a new one, so WIP is
  always ``wip_cap`` (the "always at the cap" limit of an overloaded line; a Gordon-Newell network when
  ``gamma_shape = 1``, see `bkediff_minimal.conwip.mva`).
* Snapshots are taken at integer times ``t = warmup_steps + k``, ``k = 0 .. n_steps - 1``. ``queues[k, i]`` is the
  number of jobs *at* station i (waiting in its buffer plus the one in service), ``wip[k]`` their sum,
  ``outside[k]`` the jobs waiting outside the line; ``departures[k]`` counts jobs leaving the line in
  ``[t_k, t_k + 1)``.
* ``dispatch(t, queues) -> (u1, u2)``, u in {0, 1}, is called once per snapshot, right after it (with a copy of
  ``queues[k]``); the decision holds during ``[t_k, t_k + 1)``: ``u1 = 0`` keeps station ``bottleneck_index``
  (S2) from *starting* a new service, ``u2 = 0`` the station after it (S3); a service already running finishes.
  ``dispatch=None`` means always ``(1, 1)``; decisions are recorded in ``trace.dispatch`` (during warm-up the
  line runs undispatched).
* Per-job records (``trace.jobs``): arrival, release, start and finish at every station, exit (NaN where the
  job had not got there when the run ended).
"""
from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import simpy

from ..errors import check_number, check_numbers

Dispatch = Callable[[float, np.ndarray], tuple]
MAX_RATE = 1e3  # events per time step (the paper's line: ~1); an infinite rate would make a run never end
MAX_EVENTS = 2e8  # expected events of one run (the paper's 500,000-step run: ~4e6), so that every run ends


@dataclass(frozen=True)
class LineConfig:
    """Every parameter of the line; the defaults are the paper's line (docs/DESIGN.md, "Manufacturing line").

    ``service_rates()`` is ``base_rate`` at every station except ``bottleneck_index``, whose rate is
    ``bottleneck_factor`` times the slowest other station (the paper's ``mu_2 = 0.55 min_k mu_k``); give
    ``other_rates`` (one per non-bottleneck station, in order) to make the other stations unequal.
    """

    n_stations: int = 6
    wip_cap: int = 20
    arrival_rate: float = 1.0
    base_rate: float = 1.3
    bottleneck_index: int = 1
    bottleneck_factor: float = 0.55
    other_rates: tuple = ()
    gamma_shape: float = 2.0  # Gamma shape of service times: 2 = SCV 1/2, between exponential and deterministic
    saturated: bool = False
    warmup_steps: int = 0

    def __post_init__(self):
        if not (isinstance(self.n_stations, (int, np.integer)) and self.n_stations >= 1):
            raise ValueError(f"n_stations={self.n_stations!r} must be an integer >= 1")
        if not (isinstance(self.wip_cap, (int, np.integer)) and self.wip_cap >= 1):
            raise ValueError(f"wip_cap={self.wip_cap!r} must be an integer >= 1")
        if not self.saturated:  # finite: an infinite rate would make the simulation never advance
            check_number("arrival_rate", self.arrival_rate, 0.0, MAX_RATE, lo_open=True)
        check_number("base_rate", self.base_rate, 0.0, MAX_RATE, lo_open=True)
        if not 0 <= self.bottleneck_index < self.n_stations:
            raise ValueError(f"bottleneck_index={self.bottleneck_index!r} must be in [0, {self.n_stations - 1}]")
        check_number("bottleneck_factor", self.bottleneck_factor, 0.0, MAX_RATE, lo_open=True)
        if self.other_rates and len(self.other_rates) != self.n_stations - 1:
            raise ValueError(f"other_rates={self.other_rates!r} must hold n_stations - 1 = {self.n_stations - 1} "
                             "positive rates (or be empty)")
        check_numbers("other_rates", self.other_rates, 0.0, MAX_RATE, lo_open=True)
        check_number("gamma_shape", self.gamma_shape, 0.0, 1e6, lo_open=True)
        if not (isinstance(self.warmup_steps, (int, np.integer)) and self.warmup_steps >= 0):
            raise ValueError(f"warmup_steps={self.warmup_steps!r} must be an integer >= 0")

    def service_rates(self) -> np.ndarray:
        """Service rate mu_k of every station (jobs per time step)."""
        n, b = self.n_stations, self.bottleneck_index
        others = np.asarray(self.other_rates, float) if self.other_rates else np.full(n - 1, float(self.base_rate))
        if n == 1:
            return np.array([self.base_rate * self.bottleneck_factor])
        return np.insert(others, b, self.bottleneck_factor * others.min())

    @property
    def dispatch_stations(self) -> tuple:
        """The stations gated by ``dispatch``: the bottleneck (u1) and the one after it (u2)."""
        return (self.bottleneck_index, self.bottleneck_index + 1)

    def replace(self, **changes) -> "LineConfig":
        return dataclasses.replace(self, **changes)


@dataclass
class JobRecords:
    """Per-job times (NaN where the job had not reached that point when the run ended)."""

    arrival: np.ndarray  # (J,)
    release: np.ndarray  # (J,)
    start: np.ndarray  # (J, n_stations)
    finish: np.ndarray  # (J, n_stations)
    exit: np.ndarray  # (J,)


@dataclass
class LineTrace:
    """What `simulate_line` returns (see the module docstring for the meaning of each array)."""

    config: LineConfig
    times: np.ndarray  # (n_steps,) snapshot times
    queues: np.ndarray  # (n_steps, n_stations) jobs at each station (waiting + in service)
    wip: np.ndarray  # (n_steps,)
    outside: np.ndarray  # (n_steps,) jobs waiting outside the line
    departures: np.ndarray  # (n_steps,) exits in [t_k, t_k + 1)
    dispatch: np.ndarray  # (n_steps, 2) decisions (u1, u2) taken after each snapshot
    busy: np.ndarray  # (n_stations,) total busy time of each station after warm-up
    jobs: JobRecords = field(repr=False)

    @property
    def n_steps(self) -> int:
        return len(self.times)

    @property
    def throughput(self) -> float:
        """Mean departures per time step over the recorded steps."""
        return float(self.departures.mean())

    @property
    def utilization(self) -> np.ndarray:
        """Fraction of the recorded time each station spent serving."""
        return self.busy / max(self.n_steps, 1)


def simulate_line(config: LineConfig, n_steps: int, seed: int, dispatch: Optional[Dispatch] = None) -> LineTrace:
    """Run the CONWIP line for ``warmup_steps + n_steps`` time steps from an empty line (saturated: full at S1)."""
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 1):
        raise ValueError(f"n_steps={n_steps!r} must be an integer >= 1")
    events = (0.0 if config.saturated else config.arrival_rate) + float(config.service_rates().sum())
    check_number("n_steps", n_steps, 1, MAX_EVENTS / events - config.warmup_steps,
                 what=f"run length ({events:.3g} events per step expected)")
    if dispatch is not None and config.bottleneck_index + 1 >= config.n_stations:
        raise ValueError(f"dispatch gates stations bottleneck_index and bottleneck_index + 1; with "
                         f"bottleneck_index={config.bottleneck_index} there is no station after it")
    cfg = config
    n, cap, warm = cfg.n_stations, cfg.wip_cap, cfg.warmup_steps
    rates = cfg.service_rates()
    rng = np.random.default_rng(seed)
    env = simpy.Environment()

    # buffered random numbers (a numpy call per draw would dominate the run time)
    def stream(draw):
        buf, i = draw(), 0
        while True:
            if i == len(buf):
                buf, i = draw(), 0
            yield buf[i]
            i += 1

    shape = cfg.gamma_shape
    service = [stream(lambda k=k: rng.gamma(shape, 1.0 / (shape * rates[k]), 2048)) for k in range(n)]
    interarrival = stream(lambda: rng.exponential(1.0 / cfg.arrival_rate, 2048)) if not cfg.saturated else None

    buffers = [simpy.Store(env) for _ in range(n)]
    q = np.zeros(n, dtype=np.int64)
    state = {"wip": 0, "exits": 0}
    outside: deque = deque()
    jobs: list = []  # [arrival, release, exit, start..., finish...]
    gate = [True] * n
    gate_ev = [env.event() for _ in range(n)]
    busy = np.zeros(n)
    t_rec = float(warm)  # busy time counts from the end of warm-up

    def new_job(now):
        rec = [now, np.nan, np.nan] + [np.nan] * (2 * n)
        jobs.append(rec)
        return rec

    def release(rec, now):
        rec[1] = now
        state["wip"] += 1
        q[0] += 1
        buffers[0].put(rec)

    def arrivals():
        while True:
            yield env.timeout(next(interarrival))
            rec = new_job(env.now)
            if state["wip"] < cap:
                release(rec, env.now)
            else:
                outside.append(rec)

    def station(k):
        buf, nxt = buffers[k], (buffers[k + 1] if k + 1 < n else None)
        srv = service[k]
        while True:
            rec = yield buf.get()
            while not gate[k]:  # held by dispatch: wait until the gate reopens
                yield gate_ev[k]
            now = env.now
            rec[3 + k] = now
            d = next(srv)
            yield env.timeout(d)
            now = env.now
            busy[k] += max(0.0, now - max(rec[3 + k], t_rec))
            rec[3 + n + k] = now
            q[k] -= 1
            if nxt is not None:
                q[k + 1] += 1
                nxt.put(rec)
            else:
                rec[2] = now
                state["wip"] -= 1
                state["exits"] += 1
                if cfg.saturated:
                    release(new_job(now), now)
                elif outside:
                    release(outside.popleft(), now)

    total = warm + n_steps
    snaps = np.zeros((n_steps, n), dtype=np.int64)
    out_q = np.zeros(n_steps, dtype=np.int64)
    cum = np.zeros(n_steps + 1, dtype=np.int64)
    decisions = np.ones((n_steps, 2), dtype=np.int8)
    gated = cfg.dispatch_stations

    def monitor():
        for step in range(total + 1):
            if step >= warm:
                k = step - warm
                cum[k] = state["exits"]
                if k == n_steps:
                    return
                snaps[k] = q
                out_q[k] = len(outside)
                if dispatch is not None:
                    u = dispatch(float(step), q.copy())
                    u = (int(u[0]), int(u[1]))
                    if u[0] not in (0, 1) or u[1] not in (0, 1):
                        raise ValueError(f"dispatch returned {u!r}; expected (u1, u2) with u in {{0, 1}}")
                    decisions[k] = u
                    for s, open_ in zip(gated, u):
                        was = gate[s]
                        gate[s] = bool(open_)
                        if gate[s] and not was:  # wake a station waiting at the gate
                            ev, gate_ev[s] = gate_ev[s], env.event()
                            ev.succeed()
            yield env.timeout(1.0)

    if cfg.saturated:
        for _ in range(cap):
            release(new_job(0.0), 0.0)
    else:
        env.process(arrivals())
    for k in range(n):
        env.process(station(k))
    env.run(until=env.process(monitor()))

    # a service still running at the end counts as busy up to the end
    t_end = float(total)
    arr = np.array(jobs, dtype=float).reshape(-1, 3 + 2 * n)
    running = ~np.isnan(arr[:, 3:3 + n]) & np.isnan(arr[:, 3 + n:])
    for k in range(n):
        s = arr[running[:, k], 3 + k]
        busy[k] += np.clip(t_end - np.maximum(s, t_rec), 0, None).sum()
    recs = JobRecords(arrival=arr[:, 0], release=arr[:, 1], start=arr[:, 3:3 + n], finish=arr[:, 3 + n:],
                      exit=arr[:, 2])
    return LineTrace(config=cfg, times=np.arange(warm, total, dtype=float), queues=snaps, wip=snaps.sum(1),
                     outside=out_q, departures=np.diff(cum), dispatch=decisions, busy=busy, jobs=recs)
