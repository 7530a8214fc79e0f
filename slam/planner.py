"""The right-wall-follow planner (thesis section 3.3, appendix A.6) on the optimized map.

It keeps the wall on its right at 1.5 m with a proportional gain Kp = 0.1, drives at most
0.3 m a step, and turns left when the wall ahead is nearer than 1.5 m. It reads the walls
from the backend's current map (vertical planes only), steers along the followed wall's
direction and turns by the angle to the next wall, so rooms that are not rectangles work
too. A wall more than 3 m to the right is not followed: the robot keeps its heading until a
wall ahead turns it. At a corner sharper than a right angle it does not turn there: it goes
on into the corner, to 0.65 m from both walls, and turns there, because a short wall can cut
such a corner off where the robot turning 1.5 m from both walls is never in front of it, and
a wall is heard only from in front of it (the perpendicular from the robot must meet it). It
keeps 0.5 m from every wall: it never commands a move that would bring
it within 0.6 m of a mapped one (the extra 0.1 m is for the move's and the map's own errors),
nor of one heard at its pose that the map does not hold yet; with no wall known it creeps
forward, and when a move falls short (the odometry says so: a bump into something unmapped)
it turns left on the spot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from frontend.settings import check_bounds, setting


@dataclass(frozen=True)
class PlannerSettings:
    """The right-wall follow (thesis 3.3; the text's values by default, and two additions:
    listening at the start, and going into corners sharper than a right angle)."""

    SECTION: ClassVar[str] = "planner"

    right_distance_m: float = setting(1.5, "distance kept from the wall on the right (m)", above=0.0)
    gain: float = setting(0.1, "proportional gain Kp on the distance error", low=0.0)
    max_step_m: float = setting(0.3, "longest move per step (m)", above=0.0)
    turn_distance_m: float = setting(1.5, "turn left when the wall ahead is nearer than this (m)", above=0.0)
    clearance_m: float = setting(0.5, "the least distance to keep from every wall (m)", low=0.0)
    #: Kept beyond `clearance_m` from a mapped wall: a move overshoots by its odometry error
    #: (0.3 m at 5 %: 1.5 cm a sigma) and the map and pose are a few millimetres off, so a move
    #: commanded to the clearance itself ends within it as often as not.
    margin_m: float = setting(0.1, "kept beyond the clearance from a mapped wall, for the move's and the map's errors (m)", low=0.0)
    creep_m: float = setting(0.1, "move per step while no wall is known (m)", above=0.0)
    #: A wall further to the right than this is not followed: the robot keeps its heading
    #: until a wall ahead turns it (thesis 3.3.1: "keep the robot moving in its current
    #: direction"); steering at a far wall would turn it round on the spot.
    right_search_m: float = setting(3.0, "a wall further to the right than this (m) is not followed", above=0.0)
    #: Only the start pose is known: the map's orientation rests on what is heard there and in
    #: the first steps, before the odometry's heading error grows, and no later observation can
    #: correct it. Listening at the start many times pins it down (at 20 dB with 2 deg/m
    #: odometry, 20 listens cut the thesis room's map error about threefold).
    #: The map confirms a wall only once it is heard from several poses (`association.
    #: confirmations`), and where echoes are weak (15 dB in the thesis's absorbing room) that
    #: is within a step or two of it: a wall heard now, not yet mapped, keeps the robot off it.
    heard_confidence: float = setting(
        0.5, "walls heard at the current pose with at least this first-order confidence keep the robot off them "
        "before the map holds them (above 1: only mapped walls)", low=0.0,
    )
    sharp_turn_distance_m: float = setting(
        0.65, "at a corner sharper than a right angle, go in to this distance from both walls before turning (m; "
        "at turn_distance_m or more, turn there as at any corner)", above=0.0
    )
    start_listens: int = setting(
        20, "measurements at the known start pose before the first move (they fix the map's orientation)", low=0
    )

    def __post_init__(self) -> None:
        check_bounds(self)


#: The thesis's planner as its text gives it (and its appendix's code): turning at every corner
#: at the distance it follows walls, and moving from the first step.
THESIS_TEXT = PlannerSettings(sharp_turn_distance_m=1.5, start_listens=0)
THESIS_APPENDIX = PlannerSettings(right_distance_m=1.0, max_step_m=0.2, turn_distance_m=1.0, sharp_turn_distance_m=1.0, start_listens=0)
#: A wall counts as "on the right" when its normal, seen from the robot, lies within this
#: angle of pointing left (+y), and "ahead" within the wider one of pointing back (-x): the
#: sectors overlap, so a corner met at 45 degrees still has a wall ahead to turn along.
RIGHT_SECTOR_RAD = np.deg2rad(45.0)
AHEAD_SECTOR_RAD = np.deg2rad(60.0)
#: A corner whose walls' normals differ by more than this is sharper than a right angle (with
#: 10 degrees to spare for the map's errors), and by more than PARALLEL_RAD the walls face each
#: other across the room (a corridor's, a box's) rather than meeting ahead.
SHARP_CORNER_RAD = np.deg2rad(100.0)
PARALLEL_RAD = np.deg2rad(175.0)
#: Within this of `sharp_turn_distance_m` the robot has gone far enough into a sharp corner (m).
SHARP_REACHED_M = 0.05
VERTICAL_LIMIT = 0.3  # |n_z| of a wall, not the floor or ceiling
#: A wall is heard only where the robot's foot on it lies on it, so its heard extent ends
#: short of its true end; it counts this much further (m).
SEGMENT_MARGIN_M = 0.5


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class _Walls:
    """The mapped vertical walls the robot is in front of, as segments where known: rows of
    (nx, ny, nz, d) and each wall's heard extent along it (positions along (-ny, nx); minus
    and plus infinity where no extent is given)."""

    planes: NDArray[np.float64]
    extent: NDArray[np.float64]  # (W, 2)

    @staticmethod
    def of(pose: NDArray[np.float64], walls: NDArray[np.float64], extents: NDArray[np.float64] | None) -> _Walls:
        rows = walls.reshape(-1, 4)
        keep = np.abs(rows[:, 2]) < VERTICAL_LIMIT
        # a wall seen from behind (the far side of a reflex corner) is not in the robot's way
        keep &= rows[:, :3] @ pose[:3] + rows[:, 3] > 0.0
        planes = rows[keep]
        span = np.tile([-np.inf, np.inf], (planes.shape[0], 1))
        if extents is not None and len(extents):
            ends = np.asarray(extents, dtype=np.float64).reshape(-1, 2, 3)[keep]
            along = _along(planes)
            positions = np.einsum("wkj,wj->wk", ends[:, :, :2], along)
            span = np.sort(positions, axis=1)
        return _Walls(planes, span)

    def position(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where `xy` projects along each wall."""
        return _along(self.planes) @ xy

    def beside(self, xy: NDArray[np.float64], margin: float) -> NDArray[np.bool_]:
        """Whether `xy` projects onto each wall's heard extent, widened by `margin`."""
        s = self.position(xy)
        return (s >= self.extent[:, 0] - margin) & (s <= self.extent[:, 1] + margin)


def _along(planes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each vertical plane's horizontal direction along it, (-ny, nx) normalised, (W, 2)."""
    direction = np.column_stack([-planes[:, 1], planes[:, 0]])
    return direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)


def plan(
    pose: NDArray[np.float64], walls: NDArray[np.float64], settings: PlannerSettings = PlannerSettings(), *, blocked: bool = False,
    extents: NDArray[np.float64] | None = None, heard: NDArray[np.float64] | None = None,
) -> tuple[float, float]:
    """The next move (forward_m, turn_rad) from `pose` (x, y, z, heading) given the mapped
    walls (rows nx, ny, nz, d in the world frame, normals into the room) and, if known, where
    each was heard from end to end (`extents`, (W, 2, 3)): then a wall is a segment, followed
    round its end at a reflex corner and not in the way beyond it. `heard`: walls heard at
    this pose and not (yet) mapped, rows as `walls`: the robot keeps off them as off mapped
    walls, each a segment about its point nearest the robot, but follows only mapped ones.
    `blocked`: the last move fell short (a bump the map does not explain); then the robot
    turns left on the spot."""
    if blocked:
        return 0.0, np.pi / 2
    view = _Walls.of(pose, walls, extents)
    forward, turn = _follow(pose, view, settings)
    if heard is not None and len(heard):
        view = _with_heard(pose, walls, extents, np.asarray(heard, dtype=np.float64).reshape(-1, 4))
        forward, turn = _safe(pose, view, forward, turn, settings)
    blocking = _limiting_wall(pose, view, turn, settings)
    if forward < 0.5 * settings.creep_m and blocking is not None:
        # held up by a wall that is neither ahead nor on the right (grazed on the left, say):
        # turn along it, with it on the right, and follow it from there
        normal = view.planes[blocking, :2]
        return _safe(pose, view, settings.max_step_m, _wrap(np.arctan2(normal[1], normal[0]) - np.pi / 2 - pose[3]), settings)
    return forward, turn


def _with_heard(pose, walls, extents, heard) -> _Walls:
    """The mapped walls and those just heard, each heard one a segment at its point nearest
    the robot (widened, as every heard extent is, by SEGMENT_MARGIN_M)."""
    rows = walls.reshape(-1, 4)
    ends = np.repeat(_feet(pose, heard)[:, None, :], 2, axis=1)
    if extents is None or not len(extents):
        # the mapped walls without extents are whole planes: ends far along each
        along = np.column_stack([-rows[:, 1], rows[:, 0], np.zeros(len(rows))])
        foot = _feet(pose, rows)
        extents = np.stack([foot - 1e6 * along, foot + 1e6 * along], axis=1)
    return _Walls.of(pose, np.vstack([rows, heard]), np.concatenate([np.asarray(extents).reshape(-1, 2, 3), ends]))


def _feet(pose: NDArray[np.float64], planes: NDArray[np.float64]) -> NDArray[np.float64]:
    """The robot's foot (3,) on each of `planes` (rows nx, ny, nz, d): its nearest point there."""
    return pose[:3][None, :] - (planes[:, :3] @ pose[:3] + planes[:, 3])[:, None] * planes[:, :3]


def _follow(pose: NDArray[np.float64], view: _Walls, settings: PlannerSettings) -> tuple[float, float]:
    heading = pose[3]
    vertical = view.planes
    if vertical.shape[0] == 0:
        return _safe(pose, view, settings.creep_m, 0.0, settings)
    normals = vertical[:, :2] / np.linalg.norm(vertical[:, :2], axis=1, keepdims=True)
    distances = vertical[:, :3] @ pose[:3] + vertical[:, 3]
    bearing = np.array([_wrap(np.arctan2(n[1], n[0]) - heading) for n in normals])  # normal in the robot frame
    on_right = np.abs(np.array([_wrap(b - np.pi / 2) for b in bearing])) < RIGHT_SECTOR_RAD
    beside = view.beside(pose[:2], SEGMENT_MARGIN_M)
    right = np.flatnonzero(on_right & beside & (distances < settings.right_search_m))
    ahead = np.flatnonzero((np.abs(np.array([_wrap(b - np.pi) for b in bearing])) < AHEAD_SECTOR_RAD) & beside)
    near = ahead[distances[ahead] < settings.turn_distance_m]
    if right.size:
        # a corner sharper than a right angle may hide a short wall between its two walls, one
        # the robot turning at the usual distance is never in front of: go into the corner, to
        # `sharp_turn_distance_m` from both walls, before turning (the wall ahead or, in a
        # corner sharper still, the wall on the left coming closer)
        followed = right[np.argmin(distances[right])]
        turn_at = np.abs([_wrap(b - bearing[followed]) for b in bearing])  # 180 degrees less the corner's angle
        sharp_corner = (turn_at > SHARP_CORNER_RAD) & (turn_at < PARALLEL_RAD)
        deep = distances < settings.sharp_turn_distance_m + SHARP_REACHED_M
        closing = normals @ np.array([np.cos(heading), np.sin(heading)]) < 0.0
        sharp = np.flatnonzero(sharp_corner & closing & beside & (distances < settings.turn_distance_m) & ~deep)
        near = near[~sharp_corner[near] | deep[near]]
        if sharp.size and not near.size:
            pair = vertical[[followed, sharp[np.argmin(distances[sharp])]]]
            target = np.linalg.solve(pair[:, :2], settings.sharp_turn_distance_m - pair[:, 2] * pose[2] - pair[:, 3])
            to_target = target - pose[:2]
            turn = _wrap(np.arctan2(to_target[1], to_target[0]) - heading)
            return _safe(pose, view, min(settings.max_step_m, float(np.linalg.norm(to_target))), turn, settings)
    if near.size:
        wall = near[np.argmin(distances[near])]
        # turn left until the wall ahead lies on the right: heading along it, normal to the left
        turn = _wrap(np.arctan2(normals[wall, 1], normals[wall, 0]) - np.pi / 2 - heading)
        return _safe(pose, view, settings.max_step_m, turn, settings)
    if right.size:
        wall = right[np.argmin(distances[right])]
        along = _wrap(np.arctan2(normals[wall, 1], normals[wall, 0]) - np.pi / 2 - heading)
        lateral = -settings.gain * (distances[wall] - settings.right_distance_m)  # + is to the left
        turn = _wrap(along + np.arctan2(lateral, settings.max_step_m))
        return _safe(pose, view, settings.max_step_m, turn, settings)
    # a reflex corner: the wall on the right ended behind the robot, as far back as the robot
    # keeps from walls; turn right round its end, to follow what continues it
    travelled = _along(vertical) @ np.array([np.cos(heading), np.sin(heading)])  # + : along the wall's direction
    s = view.position(pose[:2])
    past_end = np.where(travelled < 0, view.extent[:, 0] - s, s - view.extent[:, 1])
    rounded = np.flatnonzero(on_right & (distances < settings.right_search_m) & (np.abs(travelled) > 0.7)
                             & (past_end >= settings.right_distance_m) & (past_end < settings.right_distance_m + 2 * settings.max_step_m))
    if rounded.size:
        return _safe(pose, view, settings.max_step_m, -np.pi / 2, settings)
    return _safe(pose, view, settings.max_step_m, 0.0, settings)


def _limiting_wall(pose, view: _Walls, turn: float, settings: PlannerSettings) -> int | None:
    """The wall that limits a move after `turn` most (the least travel to its clearance)."""
    travel = _travel_to_clearance(pose, view, pose[3] + turn, settings)
    return int(np.argmin(travel)) if np.isfinite(travel).any() else None


def _travel_to_clearance(pose, view: _Walls, heading: float, settings: PlannerSettings) -> NDArray[np.float64]:
    """How far the robot can drive along `heading` before it comes within clearance of each
    wall (infinite for a wall it is moving away from, or whose heard extent, widened by the
    clearance and SEGMENT_MARGIN_M, it passes beside)."""
    walls = view.planes
    if walls.shape[0] == 0:
        return np.zeros(0)
    direction = np.array([np.cos(heading), np.sin(heading)])
    closing = -(walls[:, :2] @ direction)  # metres nearer per metre driven
    limit = settings.clearance_m + settings.margin_m
    gap = walls[:, :3] @ pose[:3] + walls[:, 3] - limit
    travel = np.where(closing > 1e-9, np.maximum(gap, 0.0) / np.maximum(closing, 1e-9), np.inf)
    reached = pose[:2] + np.where(np.isfinite(travel), travel, 0.0)[:, None] * direction
    s = np.einsum("wj,wj->w", _along(walls), reached)
    beside = limit + SEGMENT_MARGIN_M
    passes_beside = (s < view.extent[:, 0] - beside) | (s > view.extent[:, 1] + beside)
    return np.where(passes_beside, np.inf, travel)


def _safe(pose, view: _Walls, forward: float, turn: float, settings: PlannerSettings) -> tuple[float, float]:
    """Shorten `forward` so the robot stays `clearance_m + margin_m` from every mapped wall."""
    travel = _travel_to_clearance(pose, view, pose[3] + turn, settings)
    return float(min(forward, float(np.min(travel, initial=np.inf)))), float(turn)
