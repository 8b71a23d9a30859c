"""Queueing-theory summaries of a simulated trace: Little's law L = lambda W (Little 1961) for the line and for
each station, and utilizations (Hopp and Spearman, *Factory Physics*, ch. 7-8)."""
from __future__ import annotations

import numpy as np

from .line import LineTrace


def littles_law(trace: LineTrace) -> dict:
    """Both sides of L = lambda W, from two independent accountings of one run.

    L: the time average of the snapshot counts (``trace.queues``); lambda: departures per step; W: the mean time
    jobs that were released and left inside the recorded window spent in the line (or at each station), from the
    per-job records. Returns arrays over [line, S1, ..., Sn].
    """
    j = trace.jobs
    t0, t1 = trace.times[0], trace.times[-1] + 1
    done = (j.release >= t0) & (j.exit < t1)
    lam = trace.throughput
    arrive_k = np.column_stack([j.release, j.finish[:, :-1]])
    w_k = np.mean(j.finish[done] - arrive_k[done], axis=0)
    w_line = float(np.mean(j.exit[done] - j.release[done]))
    L = np.concatenate([[trace.wip.mean()], trace.queues.mean(0)])
    W = np.concatenate([[w_line], w_k])
    return {"L": L, "lambda": lam, "W": W, "lambda_W": lam * W, "n_jobs": int(done.sum())}
