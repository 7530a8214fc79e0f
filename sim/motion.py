"""The robot's wheels: commanded moves executed with odometry noise, stopped by walls."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from sim.errors import SimulationError
from sim.robot import Pose
from sim.room import Room

#: A move stopped by a wall halts this far (m) before the body would touch it.
STOP_GAP_M = 1e-3


@dataclass(frozen=True)
class MoveCommand:
    """Turn in place by `turn_rad` (left positive), then drive `forward_m` along the new heading."""

    forward_m: float
    turn_rad: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.forward_m) and np.isfinite(self.turn_rad)):
            raise SimulationError(f"the move command contains NaN or inf: {self}")


@dataclass(frozen=True)
class OdometryNoise:
    """DESIGN.md's `--odometry-noise T,R`.

    Attributes
    ----------
    translation_fraction : float
        Std of the distance error per metre travelled, as a fraction (T).
    heading_deg_per_m : float
        Std of the heading error, in degrees per metre travelled (R).
    """

    translation_fraction: float = 0.0
    heading_deg_per_m: float = 0.0

    def __post_init__(self) -> None:
        values = (self.translation_fraction, self.heading_deg_per_m)
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise SimulationError(f"odometry noise must be two numbers >= 0, got {values}")


@dataclass(frozen=True)
class MoveOutcome:
    """What a move did: the true pose after it, what odometry reported, and whether it hit a wall."""

    pose: Pose
    odometry: MoveCommand
    collided: bool


def execute_move(
    room: Room,
    pose: Pose,
    command: MoveCommand,
    noise: OdometryNoise,
    rng: np.random.Generator,
    array: ArrayGeometry = DEFAULT_ARRAY,
) -> MoveOutcome:
    """Carry out `command` from `pose`: the wheels err, the odometry reports what they counted.

    The distance actually driven is forward (1 + e_t), e_t ~ N(0, T); the heading drifts by
    e_h ~ N(0, R |forward|) degrees during the drive (half of it applied to the direction of
    travel, all of it to the final heading). The odometry reports the command as executed by
    the wheels, i.e. without those errors. A drive that would bring the robot's body (the circle
    holding every transducer) onto a wall stops just short of it; the odometry then reports the
    shortened distance.
    """
    radius = array.body_radius_m
    if not _body_inside(room, pose, radius, array):
        raise SimulationError(f"the robot at {pose} does not fit inside the room")
    distance = abs(command.forward_m)
    error_fraction = noise.translation_fraction * rng.standard_normal()
    error_heading = np.deg2rad(noise.heading_deg_per_m * distance) * rng.standard_normal()

    heading = pose.heading + command.turn_rad
    travel_heading = heading + 0.5 * error_heading
    direction = np.sign(command.forward_m) * np.array([np.cos(travel_heading), np.sin(travel_heading)])
    planned = distance * (1.0 + error_fraction)
    reachable = _free_distance(room, pose.position[:2], direction, radius)
    collided = planned > reachable
    driven = min(planned, reachable)
    xy = pose.position[:2] + driven * direction
    new_pose = Pose(float(xy[0]), float(xy[1]), pose.z, float(heading + error_heading * driven / max(planned, 1e-12)))
    reported = MoveCommand(
        forward_m=float(np.sign(command.forward_m) * driven / (1.0 + error_fraction)),
        turn_rad=command.turn_rad,
    )
    return MoveOutcome(pose=new_pose, odometry=reported, collided=bool(collided))


def _body_inside(room: Room, pose: Pose, radius: float, array: ArrayGeometry) -> bool:
    heights = pose.z + np.concatenate([array.microphones[:, 2], [array.source[2]]])
    return bool(room.fits(pose.position[:2], radius) and np.all(heights > 0) and np.all(heights < room.height))


def _free_distance(room: Room, start_xy: np.ndarray, direction: np.ndarray, radius: float) -> float:
    """How far the body's centre can go from `start_xy` along unit `direction` before the body
    comes within STOP_GAP_M of a wall."""
    return room.free_distance(start_xy, direction, radius + STOP_GAP_M)
