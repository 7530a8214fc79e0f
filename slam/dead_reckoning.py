"""Dead reckoning, as the thesis maps (appendix A.5, robot_map): every observation's wall
point placed with the pose the odometry integrates to; nothing is ever corrected."""

from __future__ import annotations

from array import array

import numpy as np
from numpy.typing import NDArray

from frontend.observe import WallObservation
from slam.geometry import PlanarMotion


class DeadReckoningBackend:
    """Odometry integrated, every observation kept as a map point.

    Parameters
    ----------
    start : (x, y, z, heading)
        The start pose (m, rad), known.
    """

    name = "dead_reckoning"

    def __init__(self, start: tuple[float, float, float, float]):
        self._poses = array("d", start)
        self._pose_index = array("q")
        self._wall_points = array("d")

    def update(self, odometry: PlanarMotion | None, observations: list[WallObservation]) -> None:
        """One step: the odometry of the move since the last step (None at the first), then
        the observations made at the new pose, every one of them a map point."""
        if odometry is not None:
            x, y, z, heading = self._poses[-4:]
            self._poses.extend((*odometry.applied_to(x, y, heading)[:2], z, heading + odometry.dheading_rad))
        step = len(self._poses) // 4 - 1
        for observation in observations:
            self._pose_index.append(step)
            self._wall_points.extend(observation.wall_point)

    @property
    def accepted(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every observation: (pose index (P,), wall point in the robot frame (P, 3))."""
        return np.frombuffer(self._pose_index, dtype=np.int64).copy(), np.frombuffer(self._wall_points).reshape(-1, 3).copy()

    def poses(self) -> NDArray[np.float64]:
        """Every pose the odometry integrated to, (K, 4): x, y, z, heading."""
        return np.frombuffer(self._poses).reshape(-1, 4).copy()

    def current_pose(self) -> NDArray[np.float64]:
        """The current pose estimate (x, y, z, heading)."""
        return np.array(self._poses[-4:])

    def walls(self) -> NDArray[np.float64]:
        """Dead reckoning keeps points, not planes."""
        return np.zeros((0, 4))

    def wall_sigmas(self) -> NDArray[np.float64]:
        """No planes, no uncertainty."""
        return np.zeros((0, 2))

    def wall_extents(self) -> NDArray[np.float64]:
        """No planes, no extents."""
        return np.zeros((0, 2, 3))
