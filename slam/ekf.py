"""EKF-SLAM baseline on filterpy's ExtendedKalmanFilter: planar pose and vertical walls.

State: robot x, y, heading, then (alpha, d) per wall, the wall being cos(alpha) x +
sin(alpha) y + d = 0 with its normal into the room. The floor and ceiling are not in the
state (the robot keeps its height), so only vertical walls' observations are handed to the
association policy, the same `AssociationPolicy` the factor graph uses: it confirms walls,
tells which observation updates which wall, and which wall to take out of the state again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numba import njit
from numpy.typing import NDArray

from frontend.array import DEFAULT_ARRAY
from frontend.observe import WallObservation
from frontend.settings import check_bounds, setting
from slam.association import AssociationPolicy, AssociationSettings, PoseEstimate, Sighting
from slam.geometry import PlanarMotion, odometry_sigmas

#: Variance given to the pose coordinates the planar filter does not estimate (z, roll,
#: pitch), for the association's 6-D pose covariance.
UNESTIMATED_VARIANCE = 1e-12


@dataclass(frozen=True)
class EkfSettings:
    """The EKF's estimator (association is `AssociationSettings`)."""

    SECTION: ClassVar[str] = "ekf"

    vertical_limit: float = setting(0.05, "walls only: |n_z| of an observed normal at most this", low=0.0, high=1.0)
    measurement_floor_rad: float = setting(1e-3, "least std of a wall's measured direction (rad)", above=0.0)
    measurement_floor_m: float = setting(1e-3, "least std of a wall's measured distance (m)", above=0.0)
    new_wall_sigma_rad: float = setting(0.01, "std added to a newly confirmed wall's direction (rad)", above=0.0)
    new_wall_sigma_m: float = setting(0.1, "std added to a newly confirmed wall's offset (m)", above=0.0)

    def __post_init__(self) -> None:
        check_bounds(self)


@njit(cache=True)
def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def measurement(
    wall_point: NDArray[np.float64], covariance: NDArray[np.float64], floor: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(alpha_r, d_r) of a wall in the robot frame and its 2 x 2 covariance, the frontend's
    wall-point covariance carried through the Jacobian of alpha = atan2(-y, -x), d = |(x, y)|:
    d alpha = (-y dx + x dy) / r^2, dd = (x dx + y dy) / r; `floor` (rad, m) added as stds."""
    x, y, _ = wall_point
    r2 = x * x + y * y
    r = np.sqrt(r2)
    jacobian = np.array([[-y / r2, x / r2, 0.0], [x / r, y / r, 0.0]])
    z = np.array([np.arctan2(-y, -x), r])
    return z, jacobian @ covariance @ jacobian.T + np.diag(np.asarray(floor) ** 2)


class _PlanarEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear motion of a planar odometry step."""

    def predict_x(self, u=0):
        self.x[0, 0], self.x[1, 0], heading = u.applied_to(self.x[0, 0], self.x[1, 0], self.x[2, 0])
        self.x[2, 0] = _wrap(heading)


def _filter(x: NDArray[np.float64], p: NDArray[np.float64]) -> _PlanarEKF:
    """A filter of the state's size holding x and P (a new one whenever walls come or go)."""
    f = _PlanarEKF(dim_x=x.shape[0], dim_z=2)
    f.x, f.P = x, p
    return f


def _wall(plane: NDArray[np.float64], height: float) -> NDArray[np.float64]:
    """(alpha, d) of a world plane's trace at the robot's height."""
    horizontal = np.hypot(plane[0], plane[1])
    return np.array([np.arctan2(plane[1], plane[0]), (plane[2] * height + plane[3]) / horizontal])


class EkfBackend:
    """EKF-SLAM over a planar pose and vertical walls; call `update` once per step.

    Parameters
    ----------
    start : (x, y, z, heading)
        The start pose (m, rad), known; z stays.
    odometry_noise : (T, R)
        Odometry error per metre driven: translation std (fraction), heading std (degrees).
    source : (3,) array
        The loudspeaker in the robot frame (m).
    settings, association : the estimator's and the association policy's settings.
    """

    name = "ekf"

    def __init__(
        self,
        start: tuple[float, float, float, float],
        odometry_noise: tuple[float, float] = (0.0, 0.0),
        source: NDArray[np.float64] = DEFAULT_ARRAY.source,
        settings: EkfSettings | None = None,
        association: AssociationSettings | None = None,
    ):
        self.settings = settings or EkfSettings()
        self._policy = AssociationPolicy(
            association or AssociationSettings(), source, lambda index: (self._poses[index][:3], float(self._poses[index][3]))
        )
        self._z = start[2]
        self._noise = odometry_noise
        self._filter = _filter(np.array([[start[0]], [start[1]], [start[3]]]), np.eye(3) * 1e-12)
        self._walls: list[int] = []  # the landmark of each wall in the state, in state order
        self._step = 0
        self._poses = [self._pose()]

    @property
    def accepted(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every observation that updated a wall still in the state: (pose index (P,), wall
        point in the robot frame (P, 3)), in order of the poses."""
        return self._policy.accepted()

    def _pose(self) -> NDArray[np.float64]:
        x = self._filter.x[:, 0]
        return np.array([x[0], x[1], self._z, x[2]])

    def update(self, odometry: PlanarMotion | None, observations: list[WallObservation]) -> None:
        """One step: the odometry of the move since the last step (None at the first), then
        the observations made at the new pose."""
        if odometry is not None:
            self._predict(odometry)
            self._step += 1
            self._poses.append(self._pose())
        limit = self.settings.vertical_limit
        vertical = [o for o in observations if abs(o.normal[2]) <= limit]
        step = self._policy.associate(self._pose_estimate(), vertical, self._wall_rows())
        for promotion in step.promoted:
            self._augment(promotion.landmark, promotion.sightings)
        # not step.merged: a filter holds no earlier pose, and its Gaussian update no robust loss
        for key, sighting in step.joined:
            self._update(self._walls.index(key), sighting)
        if self._step % self._policy.settings.retire_every_steps == 0:
            for key in self._policy.retire(self._wall_rows(), self._pose()[:3]):
                self._remove(self._walls.index(key))
        self._poses[-1] = self._pose()  # as the step's observations left it

    def _pose_estimate(self) -> PoseEstimate:
        """The planar state as the association's pose: body rotation then body translation,
        the world-frame (x, y) covariance turned into the body frame."""
        x, y, heading = self._filter.x[:3, 0]
        c, s = np.cos(heading), np.sin(heading)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        to_body = np.zeros((6, 3))
        to_body[2, 2] = 1.0
        to_body[3:5, :2] = rotation[:2, :2].T
        covariance = to_body @ self._filter.P[:3, :3] @ to_body.T + np.diag([UNESTIMATED_VARIANCE] * 2 + [0.0] * 3 + [UNESTIMATED_VARIANCE])
        return PoseEstimate(self._step, rotation, np.array([x, y, self._z]), covariance)

    def _wall_rows(self) -> dict[int, NDArray[np.float64]]:
        walls = self.walls()
        return {key: walls[i] for i, key in enumerate(self._walls)}

    def _predict(self, motion: PlanarMotion) -> None:
        heading = self._filter.x[2, 0]
        n = self._filter.dim_x
        c, s = np.cos(heading), np.sin(heading)
        jacobian = np.eye(n)
        jacobian[0, 2] = -s * motion.dx_m - c * motion.dy_m
        jacobian[1, 2] = c * motion.dx_m - s * motion.dy_m
        # the factor graph's odometry model (geometry.odometry_sigmas): along and across the
        # move in the new heading's frame, and the heading
        sigmas = odometry_sigmas(motion, *self._noise)
        turned = heading + motion.dheading_rad
        axes = np.array([[np.cos(turned), -np.sin(turned)], [np.sin(turned), np.cos(turned)]])
        noise = np.zeros((n, n))
        noise[:2, :2] = axes @ np.diag(sigmas[3:5] ** 2) @ axes.T
        noise[2, 2] = sigmas[2] ** 2
        self._filter.F, self._filter.Q = jacobian, noise
        self._filter.predict(u=motion)

    def _h(self, wall: int):
        def hx(x):
            alpha, d = x[3 + 2 * wall, 0], x[4 + 2 * wall, 0]
            return np.array([[_wrap(alpha - x[2, 0])], [np.cos(alpha) * x[0, 0] + np.sin(alpha) * x[1, 0] + d]])

        def jacobian(x):
            alpha = x[3 + 2 * wall, 0]
            h = np.zeros((2, self._filter.dim_x))
            h[0, 2], h[0, 3 + 2 * wall] = -1.0, 1.0
            h[1, 0], h[1, 1] = np.cos(alpha), np.sin(alpha)
            h[1, 3 + 2 * wall] = -np.sin(alpha) * x[0, 0] + np.cos(alpha) * x[1, 0]
            h[1, 4 + 2 * wall] = 1.0
            return h

        return hx, jacobian

    def _floor(self) -> NDArray[np.float64]:
        return np.array([self.settings.measurement_floor_rad, self.settings.measurement_floor_m])

    def _update(self, wall: int, sighting: Sighting) -> None:
        z, covariance = measurement(sighting.wall_point, sighting.covariance, self._floor())
        hx, jacobian = self._h(wall)

        def residual(a, b):
            difference = a - b
            difference[0] = _wrap(difference[0])
            return difference

        self._filter.update(z[:, None], jacobian, hx, R=covariance, residual=residual)

    def _augment(self, key: int, sightings: tuple[Sighting, ...]) -> None:
        """A confirmed wall joins the state at the mean of its sightings' walls, as uncertain
        as the last of them measured it plus the new wall's sigmas."""
        walls = np.array([_wall(s.world_plane, self._z) for s in sightings])
        mean = np.array([np.arctan2(np.mean(np.sin(walls[:, 0])), np.mean(np.cos(walls[:, 0]))), np.mean(walls[:, 1])])
        _, covariance = measurement(sightings[-1].wall_point, sightings[-1].covariance, self._floor())
        n = self._filter.dim_x
        p = np.zeros((n + 2, n + 2))
        p[:n, :n] = self._filter.P
        p[n:, n:] = covariance + np.diag([self.settings.new_wall_sigma_rad, self.settings.new_wall_sigma_m]) ** 2
        self._filter = _filter(np.vstack([self._filter.x, mean[:, None]]), p)
        self._walls.append(key)

    def _remove(self, wall: int) -> None:
        """Take a wall out of the state (marginalising a landmark in an EKF drops its rows)."""
        keep = np.delete(np.arange(self._filter.dim_x), [3 + 2 * wall, 4 + 2 * wall])
        self._filter = _filter(self._filter.x[keep], self._filter.P[np.ix_(keep, keep)])
        del self._walls[wall]

    def poses(self) -> NDArray[np.float64]:
        """Every pose's estimate as it was at its step, (K, 4): x, y, z, heading."""
        return np.array(self._poses)

    def current_pose(self) -> NDArray[np.float64]:
        """The current pose estimate (x, y, z, heading)."""
        return self._pose()

    def walls(self) -> NDArray[np.float64]:
        """The walls in the state, world frame, rows (nx, ny, nz, d)."""
        x = self._filter.x[3:, 0].reshape(-1, 2)
        return np.column_stack([np.cos(x[:, 0]), np.sin(x[:, 0]), np.zeros(len(x)), x[:, 1]])

    def wall_extents(self) -> NDArray[np.float64]:
        """Where each wall was heard from end to end, (W, 2, 3), world frame."""
        extents = self._policy.extents(self._wall_rows())
        return np.array([extents[key] for key in self._walls]).reshape(-1, 2, 3)

    def wall_sigmas(self) -> NDArray[np.float64]:
        """Each wall's standard deviations from the filter's covariance, rows (offset m, angle rad)."""
        variances = np.diag(self._filter.P)[3:].reshape(-1, 2)
        return np.sqrt(variances[:, ::-1])
