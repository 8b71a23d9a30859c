"""The PushT environment (Diffusion Policy's standard task, as packaged in `gym-pusht` 0.1.8), on pymunk.

Physics, written to match the reference step for step (`tests/test_pusht_env.py` checks parity on random states):

* a 512 x 512 workspace closed by four static segments (radius 2) from (5, 5) to (506, 506);
* the agent: a *kinematic* disc of radius 15, driven toward the commanded position a by a PD law on its velocity,
  ``v <- v + (k_p (a - x) - k_v v) dt`` with k_p = 100, k_v = 20, at 100 Hz physics; one action is held for 10
  physics steps (10 Hz control);
* the block: a dynamic T of mass 1 (the reference's moment of inertia, which counts the bar twice, is kept), its
  centre of gravity at the mean of the two pieces' centroids (local (0, 45));
* no gravity, space damping 0: every step the block's velocity is reset before the contact impulses act, so pushing
  is quasi-static (the block stops when contact ends); all shapes have friction 0 (frictionless contacts) and
  elasticity 0.

Reward clip(coverage / 0.95, 0, 1); success (and termination) when coverage > 0.95. State observation
[agent_x, agent_y, block_x, block_y, block_angle mod 2 pi]; image observation 96 x 96 RGB.

Reset conventions:

* ``reset(seed=s)``: Diffusion Policy's, a ``np.random.RandomState(s)`` drawing agent (randint(50, 450) x 2), block
  (randint(100, 400) x 2) and angle ``randn() * 2 pi - pi`` (sic: a normal draw, as in Diffusion Policy);
* ``reset(options={"reset_to_state": s})``: the reference's legacy setter (position, then angle, which rotates the
  block about its centre of gravity, so the block's position is *not* the one passed; Diffusion Policy keeps this
  for compatibility with its data);
* ``reset(options={"reset_to_state": s, "exact": True})``: the block is placed exactly at the given pose.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pymunk

from ..errors import UserError
from .camera import frame
from .geometry import AGENT_RADIUS, BAR, GOAL_POSE, STEM, SUCCESS_THRESHOLD, coverage as _coverage, reward_from_coverage
from .kinds import ENV_OBS_TYPE
from .render import render_state
from .starts import SEED_CONVENTIONS, sample_initial_state, sample_initial_state_gym  # noqa: F401 (re-exported)

K_P = 100.0  #: the PD controller's gain on the agent's position error
K_V = 20.0  #: the PD controller's gain on the agent's velocity
SIM_HZ = 100  #: physics steps per second
CONTROL_HZ = 10  #: actions per second
DT = 1.0 / SIM_HZ
SUBSTEPS = SIM_HZ // CONTROL_HZ
OBS_DIM = 5
ACTION_DIM = 2
# `PushTEnv.step` clips each action coordinate to [-ACTION_LIMIT, ACTION_LIMIT] (about 20 arena widths): an action
# inside or near the 512 x 512 arena is used as given, a far-out one would overflow the PD law to a NaN state.
ACTION_LIMIT = 1.0e4


OBS_TYPES = ("state", "pixels", "pixels_agent_pos", "both")


class PushTSim:
    """The bare physics: one pymunk space with the walls, the agent and the T (no reward, no rendering).

    The environment wraps one; the scripted expert keeps another as a scratch copy for look-ahead.
    Creation order and every parameter follow the reference, so both integrate identically.
    """

    def __init__(self):
        space = pymunk.Space()
        space.gravity = 0, 0
        space.damping = 0.0  # velocities reset each step: quasi-static pushing
        walls = [pymunk.Segment(space.static_body, a, b, 2) for a, b in
                 [((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506))]]
        space.add(*walls)
        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        agent.position = (256, 400)
        space.add(agent, pymunk.Circle(agent, AGENT_RADIUS))
        bar, stem = [tuple(map(tuple, v)) for v in (BAR, STEM)]
        # The reference computes both inertias from the bar's vertices: kept, it changes the dynamics.
        inertia = 2 * pymunk.moment_for_poly(1, vertices=bar)
        block = pymunk.Body(1, inertia)
        s1, s2 = pymunk.Poly(block, bar), pymunk.Poly(block, stem)
        block.center_of_gravity = (s1.center_of_gravity + s2.center_of_gravity) / 2
        block.angle = 0
        block.position = (256, 300)
        space.add(block, s1, s2)
        self.space, self.agent, self.block = space, agent, block

    # ---------------------------------------------------------------- state
    def set_state(self, state, exact: bool = False) -> None:
        """Place agent and block at `state` = [ax, ay, bx, by, angle] and run one physics step (as the reference).

        `exact=False` is the reference's legacy order (position, then angle about the centre of gravity);
        `exact=True` sets the angle first, so the block's pose is the one given.
        """
        state = [float(v) for v in state]
        self.agent.position = state[:2]
        if exact:
            self.block.angle = state[4]
            self.block.position = state[2:4]
        else:
            self.block.position = state[2:4]
            self.block.angle = state[4]
        self.space.step(DT)

    def place(self, agent_pos, block_pose, agent_vel=(0.0, 0.0)) -> None:
        """Teleport without stepping (for look-ahead): exact block pose, zero block velocity."""
        self.block.angle = float(block_pose[2])
        self.block.position = (float(block_pose[0]), float(block_pose[1]))
        self.block.velocity = (0.0, 0.0)
        self.block.angular_velocity = 0.0
        self.agent.position = (float(agent_pos[0]), float(agent_pos[1]))
        self.agent.velocity = (float(agent_vel[0]), float(agent_vel[1]))

    def state(self) -> np.ndarray:
        """[agent_x, agent_y, block_x, block_y, block_angle] (angle not wrapped)."""
        a, b = self.agent.position, self.block.position
        return np.array([a.x, a.y, b.x, b.y, self.block.angle])

    def block_pose(self) -> np.ndarray:
        b = self.block.position
        return np.array([b.x, b.y, self.block.angle])

    # ---------------------------------------------------------------- dynamics
    def step(self, action) -> None:
        """Hold the commanded position `action` for one control period (10 physics steps of the PD law)."""
        ax, ay = float(action[0]), float(action[1])
        agent, space = self.agent, self.space
        for _ in range(SUBSTEPS):
            p, v = agent.position, agent.velocity
            # Same arithmetic as the reference: v += (k_p (a - p) + k_v (0 - v)) dt.
            acc = (ax - p.x) * K_P + (0.0 - v.x) * K_V, (ay - p.y) * K_P + (0.0 - v.y) * K_V
            agent.velocity = (v.x + acc[0] * DT, v.y + acc[1] * DT)
            space.step(DT)


class PushTEnv:
    """Gymnasium-style PushT: ``reset(seed=, options=)``, ``step(action)``, ``render()``.

    Args:
        obs_type: ``"state"`` (5 numbers), ``"pixels"`` (96 x 96 x 3 uint8, gym-pusht's frame: `pusht.camera`),
            ``"pixels_agent_pos"`` (gym-pusht's dict of the frame and the agent's position, what an image policy
            reads) or ``"both"`` (a dict of the state and the frame).
        render_size: side in pixels of the frames `render()` returns (for people; default 256).
        observation_size: side of the image observation (default 96).
    """

    metadata = {"render_fps": CONTROL_HZ}

    def __init__(self, obs_type: str = "state", render_size: int = 256, observation_size: int = 96):
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type={obs_type!r} must be one of {OBS_TYPES}")
        if not (16 <= int(render_size) <= 2048):
            raise ValueError(f"render_size={render_size} must be in [16, 2048]")
        if not (8 <= int(observation_size) <= 1024):
            raise ValueError(f"observation_size={observation_size} must be in [8, 1024]")
        self.obs_type = obs_type
        self.render_size = int(render_size)
        self.observation_size = int(observation_size)
        self.goal_pose = GOAL_POSE.copy()
        self.success_threshold = SUCCESS_THRESHOLD
        self.sim: PushTSim | None = None
        self.last_action: np.ndarray | None = None
        self.n_steps = 0

    # ---------------------------------------------------------------- gym API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: the seeded start state (Diffusion Policy's convention, or gym-pusht's own with
        ``options["seed_convention"] = "gym"``), or ``options["reset_to_state"]``."""
        options = options or {}
        state = options.get("reset_to_state")
        if state is None:
            if seed is None:
                seed = int(np.random.randint(0, 2**31 - 1))
            state = sample_initial_state(int(seed), options.get("seed_convention", "dp"))
        else:
            state = np.asarray(state, dtype=float)
            if state.shape != (5,) or not np.all(np.isfinite(state)):
                raise ValueError(f"options['reset_to_state'] must be 5 finite numbers, got {state!r}")
        self.sim = PushTSim()
        self.sim.set_state(state, exact=bool(options.get("exact", False)))
        self.last_action = None
        self.n_steps = 0
        info = self._info()
        info["is_success"] = False
        return self._obs(), info

    def step(self, action):
        """Hold `action` (target position of the agent, in [0, 512]^2) for 0.1 s.

        A non-finite action is refused (`UserError`); a coordinate beyond +-`ACTION_LIMIT` (1e4, far outside the
        arena) is clipped to it, so no finite action makes the state NaN.

        Returns (observation, reward, terminated, truncated, info); info holds coverage and is_success.
        """
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise UserError("action must be 2 finite numbers (target x, y)", "action", action,
                            f"2 finite numbers; beyond +-{ACTION_LIMIT:g} they are clipped")
        if np.abs(action).max() > ACTION_LIMIT:  # far outside the arena: clipped (never a NaN state)
            action = np.clip(action, -ACTION_LIMIT, ACTION_LIMIT)
        self.last_action = action
        self.sim.step(action)
        self.n_steps += 1
        info = self._info()
        cov = info["coverage"]
        reward = reward_from_coverage(cov)
        terminated = bool(cov > self.success_threshold)
        info["is_success"] = terminated
        return self._obs(), reward, terminated, False, info

    def render(self, size: int | None = None, draw_action: bool = True) -> np.ndarray:
        """An RGB frame (size x size x 3, uint8) of the current state, for people."""
        return render_state(self.state(), size=size or self.render_size,
                            action=self.last_action if draw_action else None)

    def close(self) -> None:
        self.sim = None

    # ---------------------------------------------------------------- helpers
    def state(self) -> np.ndarray:
        """Current [agent_x, agent_y, block_x, block_y, block_angle] (angle wrapped to [0, 2 pi))."""
        s = self.sim.state()
        s[4] = s[4] % (2 * np.pi)
        return s

    def coverage(self) -> float:
        return _coverage(self.sim.block_pose(), self.goal_pose)

    def _info(self) -> dict[str, Any]:
        s = self.sim.state()
        return {
            "pos_agent": s[:2].copy(),
            "vel_agent": np.array(tuple(self.sim.agent.velocity)),
            "block_pose": s[2:].copy(),
            "goal_pose": self.goal_pose.copy(),
            "coverage": self.coverage(),
        }

    def _obs(self):
        if self.obs_type == "state":
            return self.state()

        img = frame(self.sim, size=self.observation_size)
        if self.obs_type == "pixels":
            return img
        if self.obs_type == "pixels_agent_pos":
            return {"pixels": img, "agent_pos": self.state()[:2]}
        return {"state": self.state(), "pixels": img}


ENVIRONMENTS = ("project", "gym-pusht")


def make_env(env: str = "project", observation: str = "state"):
    """The environment an episode runs in: the project's `PushTEnv` or gym-pusht's own (`gym_env.GymPushTEnv`), giving
    the observations of kind `observation` ('state' or 'image', `pusht.kinds`)."""
    if env == "project":
        return PushTEnv(obs_type=ENV_OBS_TYPE[observation])
    if env == "gym-pusht":
        from .gym_env import GymPushTEnv  # gym-pusht (and its gymnasium) load only when asked for

        return GymPushTEnv(obs_type=ENV_OBS_TYPE[observation])
    raise ValueError(f"env={env!r}; expected one of {ENVIRONMENTS}")
