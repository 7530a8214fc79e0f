"""Dead reckoning, as the thesis maps (appendix A.5, robot_map): every observation's wall
point placed with the pose the odometry integrates to; nothing is ever corrected."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from frontend.observe import WallObservation


class DeadReckoningBackend:
    name = "dead_reckoning"

    def __init__(self, start: tuple[float, float, float, float]):
        self._poses = [np.array(start, dtype=np.float64)]
        self.accepted: list[tuple[int, NDArray[np.float64]]] = []

    def update(self, odometry: tuple[float, float] | None, observations: list[WallObservation]) -> None:
        if odometry is not None:
            forward, turn = odometry
            x, y, z, heading = self._poses[-1]
            heading += turn
            self._poses.append(np.array([x + forward * np.cos(heading), y + forward * np.sin(heading), z, heading]))
        step = len(self._poses) - 1
        self.accepted.extend((step, observation.wall_point) for observation in observations)

    def poses(self) -> NDArray[np.float64]:
        return np.array(self._poses)

    def current_pose(self) -> NDArray[np.float64]:
        return self._poses[-1].copy()

    def walls(self) -> NDArray[np.float64]:
        """Dead reckoning keeps points, not planes."""
        return np.zeros((0, 4))
