"""A scripted expert for PushT: greedy push planning in a scratch copy of the simulator, executed closed-loop.

Why this works. Contacts are frictionless and pushing is quasi-static (the block stops when contact ends), so the
state that matters is the two poses and the outcome of a push can be *tried* in a scratch simulator before it is
made. The expert repeats one decision:

1. **Candidates.** Contact points every ~12 px on the T's outline (its 8 edges), each with its outward normal n,
   kept where the agent disc fits beside the contact without touching another part of the T. A candidate push
   places the agent at the pre-contact point p0 = c + (r + gap) n and drives it along d = -n (and two tilted
   directions) for k control steps with an agent-relative carrot ``a = x + h d``. If the agent already touches the
   block, *continuing* pushes from its exact current state are candidates too.
2. **Scoring.** Each candidate is simulated in the scratch simulator; its value is the decrease of the pose error
   (mean distance of the T's 8 keypoints to the goal's) per control step spent, counting the approach. Continuing
   pushes get a bonus (hysteresis), so the expert does not chatter between strategies.
3. **Look-ahead when stalled.** If no single push helps, the best few first pushes are each followed by the best
   second push, and the first push of the best pair is taken (a deliberate re-approach).
4. **Approach.** The chosen pre-contact point is reached along the shortest path around the T's convex hull
   inflated by r + margin (the shorter of the two hull chains between agent and entry point), then straight along
   -n into the contact. The agent follows the path with a pure-pursuit carrot, so actions are smooth.
5. **Finer pushes near the goal**: slower carrots and shorter pushes once the keypoint error is small.

The planner is deterministic given the observations (the scratch simulator is purged between candidates), so the
demonstration dataset can be regenerated bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from .env import DT, PushTEnv, PushTSim
from .geometry import AGENT_RADIUS, GOAL_POSE, keypoints, rotation

# Outline of the T in its local frame (clockwise in y-down coordinates), and its convex hull.
T_OUTLINE = np.array([(-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30)], float)
T_HULL = np.array([(-60, 0), (60, 0), (60, 30), (15, 120), (-15, 120), (-60, 30)], float)
_GOAL_KP = keypoints(GOAL_POSE)


@dataclass(frozen=True)
class ExpertParams:
    """Knobs of the expert (defaults are the ones the dataset was generated with)."""

    contact_spacing: float = 12.0  # px between candidate contact points along the outline
    gap: float = 2.0  # px between the agent disc and the block at the pre-contact point
    margin: float = 12.0  # px of clearance of the approach path around the block
    lookahead: float = 30.0  # px of the pure-pursuit carrot while approaching (speed ~ 5 x lookahead px/s)
    push_h: tuple = (10.0, 20.0)  # carrot distances while pushing far from the goal
    push_k: tuple = (3,)  # push lengths (control steps) far from the goal
    fine_h: tuple = (3.0, 6.0)  # ... near the goal
    fine_k: tuple = (2,)
    fine_below: float = 12.0  # keypoint error (px) below which pushes are fine
    tilts: tuple = (0.0, 0.5, -0.5)  # push directions relative to -n (radians)
    continue_bonus: float = 1.5  # hysteresis: a new approach must be this much better than continuing
    lookahead_top: int = 4  # first pushes expanded when stalled


def _dist_to_t(p) -> float:
    """Distance from local point p to the T (0 inside)."""
    d = []
    for (x0, x1, y0, y1) in ((-60, 60, 0, 30), (-15, 15, 30, 120)):
        dx = max(x0 - p[0], 0.0, p[0] - x1)
        dy = max(y0 - p[1], 0.0, p[1] - y1)
        d.append(math.hypot(dx, dy))
    return min(d)


def contact_candidates(spacing: float = 12.0, gap: float = 2.0):
    """(c, n) pairs in the T's local frame: contact points on the outline and outward normals, reachable by the disc."""
    out = []
    m = len(T_OUTLINE)
    for i in range(m):
        a, b = T_OUTLINE[i], T_OUTLINE[(i + 1) % m]
        e = b - a
        length = float(np.linalg.norm(e))
        t_hat = e / length
        n = np.array([-t_hat[1], t_hat[0]])  # outward for this vertex order (checked below)
        mid = (a + b) / 2
        if _dist_to_t(mid + n * 1.0) == 0.0:
            n = -n
        count = max(1, int(length // spacing))
        for j in range(count):
            c = a + e * (j + 0.5) / count
            p0 = c + n * (AGENT_RADIUS + gap)
            if _dist_to_t(p0) >= AGENT_RADIUS + gap * 0.5:
                out.append((c, n))
    return out


def _inflated_hull(r: float, per_vertex: int = 3) -> np.ndarray:
    """The T's convex hull grown by r (vertices rounded by arcs of `per_vertex` points), counter-clockwise order
    in the usual maths sense is not assumed: returned as the convex hull of the arc points."""
    pts = []
    for v in T_HULL:
        for k in range(12):
            a = 2 * math.pi * k / 12
            pts.append(v + r * np.array([math.cos(a), math.sin(a)]))
    return _convex_hull(np.array(pts))


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull of `pts` (qhull, `scipy.spatial.ConvexHull`): counter-clockwise, starting at
    the lexicographically smallest vertex, collinear points left out."""
    pts = np.asarray(pts, float)
    h = pts[ConvexHull(pts).vertices]  # counter-clockwise in 2-D
    start = min(range(len(h)), key=lambda i: (h[i, 0], h[i, 1]))
    return np.roll(h, -start, axis=0)


def _inside_convex(p, poly) -> bool:
    """Is `p` inside convex `poly` or on its boundary (every edge's cross product of one sign)?

    Written out rather than taken from a geometry package: the approach routes (`_ray_exit` bisects on it) and so
    the shipped demonstrations depend on this exact arithmetic near the boundary."""
    n = len(poly)
    sgn = 0
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        c = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        if c != 0:
            s = 1 if c > 0 else -1
            if sgn == 0:
                sgn = s
            elif s != sgn:
                return False
    return True


def _segment_hits_convex(p, q, poly) -> bool:
    """Does segment pq pass through convex polygon `poly`? Sampled at 25 points (good enough for routing; an exact
    segment test would change the routes the shipped demonstrations were generated with)."""
    for t in np.linspace(0.0, 1.0, 25):
        if _inside_convex(p + t * (q - p), poly):
            return True
    return False


def _ray_exit(p, n, poly) -> float:
    """Distance along unit n from p (inside convex poly) to its boundary."""
    lo, hi = 0.0, 400.0
    for _ in range(30):
        mid = (lo + hi) / 2
        if _inside_convex(p + mid * n, poly):
            lo = mid
        else:
            hi = mid
    return hi


def route_around(a, w, hull) -> np.ndarray:
    """Shortest path from a to w (both outside convex `hull`) that avoids its interior: polyline (m, 2)."""
    if not _segment_hits_convex(a, w, hull):
        return np.array([a, w])
    pts = np.vstack([hull, a[None], w[None]])
    h = _convex_hull(pts)
    ia = int(np.argmin(np.linalg.norm(h - a, axis=1)))
    iw = int(np.argmin(np.linalg.norm(h - w, axis=1)))
    m = len(h)
    chains = []
    for step in (1, -1):
        idx, i = [ia], ia
        while i != iw:
            i = (i + step) % m
            idx.append(i)
        chain = h[idx]
        chains.append((float(np.sum(np.linalg.norm(np.diff(chain, axis=0), axis=1))), chain))
    chain = min(chains, key=lambda c: c[0])[1]
    chain[0], chain[-1] = a, w
    return chain


def pose_error(pose) -> float:
    """Mean keypoint distance (px) of block `pose` to the goal: the planner's cost."""
    kp = keypoints(pose)
    return float(np.mean(np.sqrt(np.sum((kp - _GOAL_KP) ** 2, axis=1))))


class _Plan:
    """A committed primitive: approach polyline (world), then `k` push steps along d with carrot h."""

    def __init__(self, path, d, h, k):
        self.path, self.d, self.h, self.k = path, d, h, k
        self.s = 0.0  # arc length reached along the path
        self.pushing = path is None
        self.pushed = 0
        seg = np.diff(path, axis=0) if path is not None else np.zeros((0, 2))
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.length = float(self.seg_len.sum())
        self.approach_steps = 0


class PushTExpert:
    """Closed-loop scripted expert. Call with the observation history (obs_horizon, 5); returns an action (1, 2).

    Keeps its committed plan between calls; `reset()` forgets it (call it at the start of each episode).
    """

    def __init__(self, params: ExpertParams | None = None):
        self.p = params or ExpertParams()
        self.sim = PushTSim()
        self.candidates = contact_candidates(self.p.contact_spacing, self.p.gap)
        self.hull_local = _inflated_hull(AGENT_RADIUS + self.p.margin)
        self.plan: _Plan | None = None
        self.prev_obs = None
        self.n_decisions = 0
        self.n_lookahead = 0

    def reset(self) -> None:
        self.plan = None
        self.prev_obs = None
        self.n_decisions = 0
        self.n_lookahead = 0

    # ---------------------------------------------------------------- policy interface
    def __call__(self, obs_history) -> np.ndarray:
        obs = np.asarray(obs_history, dtype=float)
        obs = obs[-1] if obs.ndim == 2 else obs
        if obs.shape != (5,):
            raise ValueError(f"obs_history must end in a 5-dim state, got shape {np.shape(obs_history)}")
        # Velocity estimate from the last two observations (the state observation has no velocity).
        if self.prev_obs is None:
            vel = np.zeros(2)
        else:
            vel = (obs[:2] - self.prev_obs[:2]) / (DT * 10)
        self.prev_obs = obs.copy()
        action = self.act(obs, vel)
        return np.clip(action, 0.0, 512.0)[None, :]

    def act(self, obs, vel) -> np.ndarray:
        agent = obs[:2]
        pose = obs[2:5]
        for _ in range(3):
            if self.plan is None:
                self.plan = self._decide(agent, vel, pose)
            a = self._follow(self.plan, agent, pose)
            if a is not None:
                return a
            self.plan = None
        return agent.copy()  # nothing to do (should not happen): hold still

    # ---------------------------------------------------------------- execution
    def _follow(self, plan: _Plan, agent, pose):
        if not plan.pushing:
            # Pure pursuit: project the agent on the path (monotone), aim `lookahead` further along.
            s_best, d_best, acc = plan.s, 1e18, 0.0
            for i, L in enumerate(plan.seg_len):
                a, b = plan.path[i], plan.path[i + 1]
                t = float(np.clip(np.dot(agent - a, b - a) / max(L * L, 1e-9), 0.0, 1.0))
                dist = float(np.linalg.norm(agent - (a + t * (b - a))))
                s = acc + t * L
                if s >= plan.s - 1e-9 and dist < d_best:
                    d_best, s_best = dist, s
                acc += L
            plan.s = s_best
            plan.approach_steps += 1
            end = plan.path[-1]
            if np.linalg.norm(agent - end) < 4.0 or plan.approach_steps > 60:
                plan.pushing = True
            else:
                return self._point_at(plan, min(plan.s + self.p.lookahead, plan.length))
        if plan.pushed >= plan.k:
            return None
        plan.pushed += 1
        return agent + plan.d * plan.h

    @staticmethod
    def _point_at(plan: _Plan, s: float) -> np.ndarray:
        acc = 0.0
        for i, L in enumerate(plan.seg_len):
            if s <= acc + L or i == len(plan.seg_len) - 1:
                t = 0.0 if L == 0 else min(max((s - acc) / L, 0.0), 1.0)
                return plan.path[i] + t * (plan.path[i + 1] - plan.path[i])
            acc += L
        return plan.path[-1]

    # ---------------------------------------------------------------- planning
    def _simulate(self, agent, vel, pose, d, h, k):
        """Block pose after k steps of carrot pushing from (agent, vel), in the scratch simulator."""
        sim = self.sim
        # Purge cached contacts of the previous candidate: agent far away, block in the open, 4 steps.
        sim.place((-500.0, -500.0), (256.0, 256.0, 0.0))
        for _ in range(4):
            sim.space.step(DT)
        sim.place(agent, pose, vel)
        for _ in range(k):
            p = sim.agent.position
            sim.step((p.x + d[0] * h, p.y + d[1] * h))
        return sim.block_pose(), np.array(tuple(sim.agent.position))

    def _pushes(self, err):
        fine = err < self.p.fine_below
        hs = self.p.fine_h if fine else self.p.push_h
        ks = self.p.fine_k if fine else self.p.push_k
        return [(h, k) for h in hs for k in ks]

    def _options(self, agent, vel, pose, err0, with_continue=True):
        """Every candidate primitive with its predicted block pose, error and cost in steps."""
        R = rotation(pose[2])
        world = lambda v: v @ R.T + pose[:2]  # noqa: E731
        hull = world(self.hull_local)
        opts = []
        pushes = self._pushes(err0)
        # Continuing from the current state: if the agent touches (or nearly touches) the block.
        local_agent = (agent - pose[:2]) @ R
        if with_continue and _dist_to_t(local_agent) < AGENT_RADIUS + 4.0:
            # Push toward the nearest point of the T, and tilted.
            best = None
            for c, n in self.candidates:
                dd = np.linalg.norm(local_agent - c)
                if best is None or dd < best[0]:
                    best = (dd, c, n)
            n = best[2]
            for tilt in self.p.tilts:
                d = rotation(tilt) @ (-n)
                for h, k in pushes:
                    bp, ap = self._simulate(agent, vel, pose, R @ d, h, k)
                    opts.append(dict(kind="continue", d=R @ d, h=h, k=k, pose=bp, agent=ap,
                                     err=pose_error(bp), steps=k, path=None))
        for c, n in self.candidates:
            p0 = world(c + n * (AGENT_RADIUS + self.p.gap))
            if not (12.0 <= p0[0] <= 500.0 and 12.0 <= p0[1] <= 500.0):
                continue  # pre-contact point behind a wall
            nw = R @ n
            back = _ray_exit(p0, nw, hull) + 2.0
            w = p0 + nw * back
            path = route_around(agent, w, hull)
            path = np.vstack([path, p0[None]])
            length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
            steps_app = length / (5 * self.p.lookahead * 0.1) + 2
            for tilt in self.p.tilts:
                d = R @ (rotation(tilt) @ (-n))
                for h, k in pushes:
                    bp, ap = self._simulate(p0, d * 5 * h, pose, d, h, k)
                    opts.append(dict(kind="approach", d=d, h=h, k=k, pose=bp, agent=ap, err=pose_error(bp),
                                     steps=steps_app + k, path=path))
        return opts

    def _decide(self, agent, vel, pose) -> _Plan:
        self.n_decisions += 1
        err0 = pose_error(pose)
        opts = self._options(agent, vel, pose, err0)

        def rate(o):
            r = (err0 - o["err"]) / o["steps"]
            return r * self.p.continue_bonus if (o["kind"] == "continue" and r > 0) else r

        best = max(opts, key=rate)
        if rate(best) <= 1e-3 and self.p.lookahead_top > 0:
            # Stalled: two-push look-ahead over the most promising first pushes (by resulting error).
            self.n_lookahead += 1
            firsts = sorted(opts, key=lambda o: o["err"])[: self.p.lookahead_top]
            best_total = None
            for o in firsts:
                second = self._options(o["agent"], np.zeros(2), o["pose"], o["err"], with_continue=True)
                s = min(second, key=lambda q: q["err"] + 0.05 * q["steps"])
                total = (err0 - s["err"]) / (o["steps"] + s["steps"])
                if best_total is None or total > best_total[0]:
                    best_total = (total, o)
            best = best_total[1]
        return _Plan(best["path"], best["d"], best["h"], best["k"])


def run_expert_episode(seed: int | None = None, state=None, max_steps: int = 300, params: ExpertParams | None = None,
                       stop_on_success: bool = True):
    """Run the expert for one episode; returns dict(states (T+1, 5), actions (T, 2), rewards (T,), coverage (T,),
    success, max_reward, length)."""
    env = PushTEnv()
    if state is not None:
        obs, _ = env.reset(options={"reset_to_state": state})
    else:
        obs, _ = env.reset(seed=seed)
    expert = PushTExpert(params)
    states, actions, rewards, covs = [obs], [], [], []
    success = False
    for _ in range(max_steps):
        a = expert(obs[None])[0]
        obs, r, term, _, info = env.step(a)
        actions.append(a)
        states.append(obs)
        rewards.append(r)
        covs.append(info["coverage"])
        if term:
            success = True
            if stop_on_success:
                break
    return dict(states=np.array(states), actions=np.array(actions), rewards=np.array(rewards),
                coverage=np.array(covs), success=success, max_reward=float(max(rewards)), length=len(actions),
                n_decisions=expert.n_decisions, n_lookahead=expert.n_lookahead)
