"""The robot's body: a planar pose carrying the array and loudspeaker of `frontend.array`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from sim.errors import SimulationError


@dataclass(frozen=True)
class Pose:
    """Where the robot frame's origin is (m, world frame) and where x points (rad about z)."""

    x: float
    y: float
    z: float
    heading: float

    def __post_init__(self) -> None:
        if not np.all(np.isfinite([self.x, self.y, self.z, self.heading])):
            raise SimulationError(f"the robot pose contains NaN or inf: {self}")

    @property
    def position(self) -> NDArray[np.float64]:
        """(x, y, z) of the robot frame's origin in the world (m)."""
        return np.array([self.x, self.y, self.z])

    @property
    def rotation(self) -> NDArray[np.float64]:
        """Rotation matrix from the robot frame to the world frame."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_world(self, points_robot: ArrayLike) -> NDArray[np.float64]:
        """Points given in the robot frame, shape (..., 3), expressed in the world frame."""
        return np.asarray(points_robot, dtype=np.float64) @ self.rotation.T + self.position

    def matrix(self) -> NDArray[np.float64]:
        """The 4 x 4 homogeneous transform robot -> world."""
        transform = np.eye(4)
        transform[:3, :3] = self.rotation
        transform[:3, 3] = self.position
        return transform


@dataclass(frozen=True, eq=False)
class Transducers:
    """The array and loudspeaker of a robot at one pose, in the world frame (m)."""

    microphones: NDArray[np.float64]
    source: NDArray[np.float64]


def transducers(pose: Pose, array: ArrayGeometry = DEFAULT_ARRAY) -> Transducers:
    """Microphone and loudspeaker positions of the robot at `pose`."""
    return Transducers(microphones=pose.to_world(array.microphones), source=pose.to_world(array.source))
