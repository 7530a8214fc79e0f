"""The planner alone, with ideal ears: where it drives in a room, and which walls it is ever in
front of.

A wall returns a first-order echo only where the perpendicular from the robot meets it (its
specular point, the loudspeaker and microphones being together), so a wall the path is never
in front of cannot be mapped, however well the robot hears. Here a wall is heard from every
pose in front of it within `HEARING_RANGE_M`, and mapped, exactly, once heard from
`confirmations` poses (the association's rule), its extent the robot's feet on it. The rest is
as in an exploration: the planner steers on the map and keeps off walls heard but not yet
mapped, and the moves carry the odometry's errors (the planner is given the true pose). This
measures the planner with the acoustics taken out (`benchmarks/bench_planner_coverage.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from frontend.array import DEFAULT_ARRAY
from sim.floor_plan import segment_distances, wall_planes, wall_segments
from sim.motion import MoveCommand, OdometryNoise, execute_move
from sim.robot import Pose
from sim.room import Room
from slam.planner import PlannerSettings, plan

#: The issue's "walls within 4 m": nearer than this a wall in front of the robot is heard (m).
HEARING_RANGE_M = 4.0
#: A foot this near a wall's end is not on it (the echo's Fresnel zone runs off the wall) (m).
END_MARGIN_M = 0.05


@dataclass(frozen=True)
class IdealRun:
    """Where the robot went and what it was in front of."""

    path: NDArray[np.float64]  # (K, 4) true poses x, y, z, heading, the start first
    sightings: NDArray[np.int64]  # (W,) poses at which each wall (floor-plan order) was heard
    collisions: int

    def clearance_m(self, room: Room) -> float:
        """The least distance from the robot's origin to a wall along the path."""
        return float(np.min(segment_distances(self.path[:, :2], wall_segments(room.floor_plan))))


def in_front(xy: NDArray[np.float64], segments: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Whether the perpendicular from `xy` meets each wall (V, 2, 2) in front of it, nearer
    than HEARING_RANGE_M, and the foot on each."""
    a, b = segments[:, 0], segments[:, 1]
    length = np.linalg.norm(b - a, axis=1)
    along = (b - a) / length[:, None]
    normal = np.column_stack([-along[:, 1], along[:, 0]])  # left of the wall: into the room
    s, distance = np.sum((xy - a) * along, axis=1), np.sum((xy - a) * normal, axis=1)
    heard = (distance > 0.0) & (distance < HEARING_RANGE_M) & (s > END_MARGIN_M) & (s < length - END_MARGIN_M)
    return heard, a + s[:, None] * along


def drive_with_ideal_ears(
    room: Room, start: Pose, steps: int, rng: np.random.Generator, *, settings: PlannerSettings = PlannerSettings(),
    odometry_noise: OdometryNoise = OdometryNoise(0.02, 2.0), confirmations: int = 3,
) -> IdealRun:
    """`steps` moves of the planner from `start` (the first `settings.start_listens` stand
    still, as in an exploration)."""
    segments, planes = wall_segments(room.floor_plan), wall_planes(room.floor_plan)
    feet: list[list[NDArray[np.float64]]] = [[] for _ in planes]
    pose, path, collisions, blocked = start, [start], 0, False
    for step in range(steps):
        heard, foot = in_front(np.array([pose.x, pose.y]), segments)
        for wall in np.flatnonzero(heard):
            feet[wall].append(np.append(foot[wall], pose.z))
        if step < settings.start_listens:
            path.append(pose)
            continue
        mapped = [w for w in range(len(planes)) if len(feet[w]) >= confirmations]
        extents = [_ends(np.array(feet[w]), planes[w]) for w in mapped]
        unmapped = [w for w in np.flatnonzero(heard) if w not in mapped]
        at = np.array([pose.x, pose.y, pose.z, pose.heading])
        command = plan(at, planes[mapped].reshape(-1, 4), settings, blocked=blocked,
                       extents=np.array(extents).reshape(-1, 2, 3), heard=planes[unmapped].reshape(-1, 4))
        outcome = execute_move(room, pose, MoveCommand(*command), odometry_noise, rng, DEFAULT_ARRAY)
        blocked = command[0] > 0 and outcome.odometry.forward_m < 0.5 * command[0]
        pose, collisions = outcome.pose, collisions + int(outcome.collided)
        path.append(pose)
    return IdealRun(np.array([[p.x, p.y, p.z, p.heading] for p in path]), np.array([len(f) for f in feet]), collisions)


def _ends(feet: NDArray[np.float64], plane: NDArray[np.float64]) -> NDArray[np.float64]:
    """The two feet furthest apart along a wall, (2, 3)."""
    s = feet[:, :2] @ np.array([-plane[1], plane[0]])
    return feet[[np.argmin(s), np.argmax(s)]]
