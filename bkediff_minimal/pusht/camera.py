"""The camera of vision PushT: the 96 x 96 RGB frame a policy sees, drawn exactly as gym-pusht 0.1.8 draws it.

gym-pusht's ``obs_type="pixels"`` frame is not a drawing of the state alone but of the live pymunk space:

1. a 512 x 512 pygame canvas, white;
2. the goal T in LightGreen, its vertices rounded to whole pixels, filled without anti-aliasing;
3. pymunk's debug drawing of the space, shape by shape in the space's own order: the four walls (LightGray, each a
   pixel-wide anti-aliased line), the agent (a RoyalBlue disc of radius 15 with a disc of 1.2 x the colour, radius
   11, inside it), the block's two pieces (each filled with 1.2 x LightSlateGray and outlined by fat segments of
   radius 2 in LightSlateGray), and the **contact points** of the last physics step (a red anti-aliased segment
   per contact, 2 px beyond each body along the normal), so a frame in contact shows where the agent pushes;
4. OpenCV's bilinear resize to 96 x 96 (``cv2.resize``, ``INTER_LINEAR``).

`frame(sim)` does the same steps on the project's `env.PushTSim`, which integrates the same space in the same
creation order as gym-pusht (its physics parity is `tests/test_pusht_env.py`), so the contact points are the same
too; `tests/test_pusht_camera.py` compares the frames with gym-pusht's on random starts and demonstration steps.
pygame draws into an off-screen ``Surface`` (no display is opened), and OpenCV only resizes.

The frames for people (`pusht.render`: larger, anti-aliased, with the goal's outline and the action) are another
drawing; only this one is what a policy sees.
"""
from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame prints a greeting on import otherwise
import cv2  # noqa: E402
import pygame  # noqa: E402
import pymunk  # noqa: E402
from pymunk.space_debug_draw_options import SpaceDebugColor  # noqa: E402

from .geometry import GOAL_POSE  # noqa: E402

CANVAS = 512  # gym-pusht draws on a 512 x 512 surface (the workspace, one pixel per unit)
FRAME_SIZE = 96  # the observation's side (gym-pusht's observation_width / height)
# pygame's named colours, as gym-pusht sets them on its shapes
WALL_COLOR = tuple(pygame.Color("LightGray"))
AGENT_COLOR = tuple(pygame.Color("RoyalBlue"))
BLOCK_COLOR = tuple(pygame.Color("LightSlateGray"))
GOAL_COLOR = tuple(pygame.Color("LightGreen"))


def _goal_body(goal_pose) -> pymunk.Body:
    """The body the goal T is drawn from: the block's shapes at the goal pose, the body's origin (its centre of gravity
    left at 0) on the goal position, as gym-pusht's get_goal_pose_body builds it (pymunk's own transform, so the
    vertices round to the same pixels)."""
    body = pymunk.Body(1, 1)
    body.position = (float(goal_pose[0]), float(goal_pose[1]))
    body.angle = float(goal_pose[2])
    return body


def _pixel(p) -> tuple[int, int]:
    """pymunk -> pygame coordinates: y already points down in PushT, so only rounded to whole pixels."""
    return round(p[0]), round(p[1])


def _lighter(color) -> SpaceDebugColor:
    """1.2 x the colour, capped at 255, in float32 (how the reference's drawing fills polygons and the agent's core)."""
    c = np.minimum(np.float32(1.2) * np.float32([color.r, color.g, color.b, color.a]), np.float32(255))
    return SpaceDebugColor(*c)


class _Draw(pymunk.SpaceDebugDrawOptions):
    """pymunk's debug-draw callbacks on a pygame surface, with the reference's shapes and widths."""

    def __init__(self, surface: pygame.Surface):
        super().__init__()
        self.surface = surface

    def draw_circle(self, pos, angle, radius, outline_color, fill_color) -> None:
        p = _pixel(pos)
        pygame.draw.circle(self.surface, fill_color.as_int(), p, round(radius), 0)
        pygame.draw.circle(self.surface, _lighter(fill_color).as_int(), p, round(radius - 4), 0)

    def draw_segment(self, a, b, color) -> None:  # walls and contact points: one anti-aliased pixel line
        pygame.draw.aalines(self.surface, color.as_int(), False, [_pixel(a), _pixel(b)])

    def draw_fat_segment(self, a, b, radius, outline_color, fill_color) -> None:
        p1, p2 = _pixel(a), _pixel(b)
        r = round(max(1, radius * 2))
        pygame.draw.lines(self.surface, fill_color.as_int(), False, [p1, p2], r)
        if r <= 2:
            return
        # a rectangle of half-width `radius` around the segment (integer offsets, as the reference) and round caps
        ox, oy = abs(p2[1] - p1[1]), abs(p2[0] - p1[0])
        if ox == 0 and oy == 0:
            return
        scale = radius / (ox * ox + oy * oy) ** 0.5
        ox, oy = round(ox * scale), round(oy * scale)
        quad = [(p1[0] - ox, p1[1] - oy), (p1[0] + ox, p1[1] + oy), (p2[0] + ox, p2[1] + oy), (p2[0] - ox, p2[1] - oy)]
        pygame.draw.polygon(self.surface, fill_color.as_int(), quad)
        for p in (p1, p2):
            pygame.draw.circle(self.surface, fill_color.as_int(), (round(p[0]), round(p[1])), round(radius))

    def draw_polygon(self, verts, radius, outline_color, fill_color) -> None:
        pts = [_pixel(v) for v in verts]
        pygame.draw.polygon(self.surface, _lighter(fill_color).as_int(), pts + [pts[0]])
        for i in range(len(verts)):  # the outline: fat segments of radius 2 whatever the shape's radius
            self.draw_fat_segment(verts[i], verts[(i + 1) % len(verts)], 2, fill_color, fill_color)

    def draw_dot(self, size, pos, color) -> None:
        pygame.draw.circle(self.surface, color.as_int(), _pixel(pos), round(size), 0)


def paint(sim) -> None:
    """Give the shapes of a `PushTSim` the reference's colours (pymunk's debug drawing reads ``shape.color``)."""
    for shape in sim.space.shapes:
        if isinstance(shape, pymunk.Segment):
            shape.color = WALL_COLOR
        elif shape.body is sim.agent:
            shape.color = AGENT_COLOR
        else:
            shape.color = BLOCK_COLOR


def canvas(sim, goal_pose=GOAL_POSE) -> np.ndarray:
    """The full-resolution 512 x 512 x 3 uint8 drawing of the space (steps 1-3 of the module docstring)."""
    if not getattr(sim, "_painted", False):
        paint(sim)
        sim._painted = True
    surface = pygame.Surface((CANVAS, CANVAS))
    surface.fill((255, 255, 255))
    goal = _goal_body(goal_pose)
    for shape in sim.block.shapes:
        pts = [_pixel(goal.local_to_world(v)) for v in shape.get_vertices()]
        pygame.draw.polygon(surface, GOAL_COLOR, pts + [pts[0]])
    sim.space.debug_draw(_Draw(surface))
    return np.transpose(np.array(pygame.surfarray.pixels3d(surface)), (1, 0, 2))


def frame(sim, size: int = FRAME_SIZE, goal_pose=GOAL_POSE) -> np.ndarray:
    """The image observation of the space in `sim`: (size, size, 3) uint8, gym-pusht's ``obs_type="pixels"``."""
    return cv2.resize(canvas(sim, goal_pose), (int(size), int(size)))
