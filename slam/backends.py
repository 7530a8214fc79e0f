"""What a backend is (the `Backend` protocol), which ones there are, and how one is built."""

from __future__ import annotations

import enum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from frontend.observe import WallObservation
from slam.association import AssociationSettings
from slam.dead_reckoning import DeadReckoningBackend
from slam.ekf import EkfBackend, EkfSettings
from slam.factor_graph import FactorGraphBackend, FactorGraphSettings
from slam.geometry import PlanarMotion


class BackendKind(enum.Enum):
    """The estimators: GTSAM's factor graph, the EKF baseline, the thesis's dead reckoning."""

    FACTOR_GRAPH = "factor-graph"
    EKF = "ekf"
    DEAD_RECKONING = "dead-reckoning"


class Backend(Protocol):
    """An estimator of poses and walls, updated once per step."""

    name: str

    @property
    def accepted(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The map points: (pose index (P,), wall point in the robot frame (P, 3))."""
        ...

    def update(self, odometry: PlanarMotion | None, observations: list[WallObservation]) -> None:
        """One step: the odometry of the move since the last step (None at the first), then
        the observations made at the new pose (robot frame)."""
        ...

    def poses(self) -> NDArray[np.float64]:
        """Every pose's latest estimate, (K, 4): x, y, z, heading (m, rad)."""
        ...

    def current_pose(self) -> NDArray[np.float64]:
        """The current pose estimate (x, y, z, heading)."""
        ...

    def walls(self) -> NDArray[np.float64]:
        """The estimated wall planes, world frame, rows (nx, ny, nz, d); none for a backend
        that keeps points only."""
        ...

    def wall_sigmas(self) -> NDArray[np.float64]:
        """Standard deviations of each wall of `walls()`, rows (offset m, normal angle rad),
        from the estimator's own covariance."""
        ...

    def wall_extents(self) -> NDArray[np.float64]:
        """Where each wall of `walls()` was heard from end to end, (W, 2, 3): its two
        furthest-apart wall points, on the wall (world frame)."""
        ...


def make_backend(
    kind: BackendKind,
    start: tuple[float, float, float, float],
    odometry_noise: tuple[float, float],
    source: NDArray[np.float64],
    *,
    association: AssociationSettings | None = None,
    factor_graph: FactorGraphSettings | None = None,
    ekf: EkfSettings | None = None,
) -> Backend:
    """A backend of `kind` starting at `start` (x, y, z, heading), for odometry whose error
    per metre is `odometry_noise` (T fraction, R degrees), with the loudspeaker at `source`
    (robot frame). The factor graph and the EKF share one association policy's settings."""
    if kind is BackendKind.FACTOR_GRAPH:
        return FactorGraphBackend(start, odometry_noise, source, factor_graph, association)
    if kind is BackendKind.EKF:
        return EkfBackend(start, odometry_noise, source, ekf, association)
    return DeadReckoningBackend(start)
