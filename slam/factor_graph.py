"""The factor-graph backend: poses and wall planes estimated together by iSAM2 (GTSAM 4.3).

A Pose3 per step with a prior on the first, odometry between factors whose noise follows
`--odometry-noise`, an OrientedPlane3 landmark per confirmed wall (floor and ceiling too), and
one robust (Huber) plane factor per accepted observation with the observation's covariance.
iSAM2 gets only each step's new factors and values. Which observation joins which plane is the
shared `AssociationPolicy`'s decision.

A step reads as the algorithm: odometry, association, factors, solve, maintenance.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
from typing import ClassVar

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, W, X
from numpy.typing import NDArray

from frontend.array import DEFAULT_ARRAY
from frontend.observe import WallObservation
from frontend.settings import check_bounds, setting
from slam.association import AssociationPolicy, AssociationSettings, PoseEstimate, Sighting
from slam.geometry import PlanarMotion, odometry_sigmas, planar_pose, plane_covariance, planes_from_wall_points
from slam.incremental import MARGINALIZE_EVERY, FixedLagSolver, IncrementalSolver, Isam2Solver
from slam.plane_factor import anchored_plane_factor, plane_prior

PRIOR_SIGMAS = np.full(6, 1e-6)
WORLD = W(0)


@dataclass(frozen=True)
class FactorGraphSettings:
    """The factor graph's estimator (association is `AssociationSettings`)."""

    SECTION: ClassVar[str] = "factor_graph"

    lag_steps: int | None = setting(
        200, "fixed-lag smoother window (steps); unset: plain iSAM2 over the whole run", low=1
    )
    marginalize_every: int = setting(MARGINALIZE_EVERY, "poses leave the fixed-lag window this many at a time", low=1)
    huber_k: float = setting(1.345, "Huber loss threshold on a plane factor's whitened error", above=0.0)
    relinearize_threshold: float = setting(0.01, "iSAM2's relinearization threshold", above=0.0)
    landmark_prior_normal_sigma_rad: float = setting(
        1.0, "weak prior keeping a plane determined when the loss mutes its factors: normal (rad)", above=0.0
    )
    landmark_prior_offset_sigma_m: float = setting(10.0, "the same prior's offset sigma (m)", above=0.0)
    plane_refresh_steps: int = setting(10, "planes and smoothed poses are read back this often (steps)", low=1)
    covariance_refresh_steps: int = setting(
        5, "the current pose's marginal covariance is computed this often (steps); between, it is predicted", low=1
    )

    def __post_init__(self) -> None:
        check_bounds(self)


class _Batch:
    """A step's new factors and values, and the landmark each factor belongs to (None for
    odometry and priors), kept together so the factor indices iSAM2 returns can be filed."""

    def __init__(self) -> None:
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.owners: list[int | None] = []

    def add(self, factor: gtsam.NonlinearFactor, owner: int | None = None) -> None:
        self.graph.add(factor)
        self.owners.append(owner)


class FactorGraphBackend:
    """Online pose-and-plane estimation; call `update` once per step.

    Parameters
    ----------
    start : (x, y, z, heading)
        The start pose (m, rad), known.
    odometry_noise : (T, R)
        Odometry error per metre driven: translation std (fraction), heading std (degrees).
    source : (3,) array
        The loudspeaker in the robot frame (m).
    settings, association : the estimator's and the association policy's settings.
    """

    name = "factor_graph"

    def __init__(
        self,
        start: tuple[float, float, float, float],
        odometry_noise: tuple[float, float] = (0.0, 0.0),
        source: NDArray[np.float64] = DEFAULT_ARRAY.source,
        settings: FactorGraphSettings | None = None,
        association: AssociationSettings | None = None,
    ):
        self.settings = settings = settings or FactorGraphSettings()
        self._policy = AssociationPolicy(association or AssociationSettings(), source, self._pose_of)
        floor = self._policy.settings
        self._floor = np.diag([floor.floor_normal_sigma_rad, floor.floor_normal_sigma_rad, floor.floor_offset_sigma_m]) ** 2
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(settings.huber_k)  # one loss, shared by the factors
        parameters = gtsam.ISAM2Params()
        parameters.setRelinearizeThreshold(settings.relinearize_threshold)
        # QR, not Cholesky: the normal equations of plane factors are badly conditioned (GTSAM
        # #561, #680), and Cholesky found them indeterminate in a 0 dB run with 5 % odometry
        # (the accuracy table's cell); QR solved it at the same cost per step.
        parameters.setFactorization("QR")
        # Every pose sees the same few planes, so plain iSAM2's cost per step grows with the run.
        # The fixed-lag smoother marginalises poses older than the lag and keeps the planes.
        self._solver: IncrementalSolver = (
            Isam2Solver(parameters) if settings.lag_steps is None
            else FixedLagSolver(parameters, settings.lag_steps, settings.marginalize_every)
        )
        self._noise = odometry_noise
        self._step = 0
        self._poses: dict[int, gtsam.Pose3] = {0: planar_pose(*start)}
        self._planes: dict[int, gtsam.OrientedPlane3] = {}
        self._factor_indices: dict[int, array] = {}  # landmark -> its factors in iSAM2
        self._pending = _Batch()
        self._pending.add(gtsam.PriorFactorPose3(X(0), self._poses[0], gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        self._pending.values.insert(X(0), self._poses[0])
        # the frame the planes are held in: the factors' anchor pose, fixed at the world origin
        # (a variable, so the fixed-lag smoother keeps it with the planes)
        self._pending.add(gtsam.PriorFactorPose3(WORLD, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        self._pending.values.insert(WORLD, gtsam.Pose3())
        self._pose_covariance = np.diag(PRIOR_SIGMAS**2)

    def update(self, odometry: PlanarMotion | None, observations: list[WallObservation]) -> None:
        """One step: the odometry of the move since the last step (None at the first), then
        the observations made at the new pose."""
        batch, self._pending = self._pending, _Batch()
        if odometry is not None:
            self._add_odometry(batch, odometry)
        pose = self._poses[self._step]
        estimate = PoseEstimate(self._step, pose.rotation().matrix(), pose.translation(), self._pose_covariance)
        step = self._policy.associate(estimate, observations, self._plane_rows())
        for promotion in step.promoted:
            self._add_landmark(batch, promotion.landmark, promotion.plane, promotion.sightings)
        oldest = self._solver.smoothed_since(self._step)  # a pose the smoother let go of takes no factor
        self._add_plane_factors(batch, step.joined + tuple(m for m in step.merged if m[1].pose_index >= oldest))
        new_indices = self._solver.update(batch.graph, batch.values, self._kept(), self._step)
        for owner, index in zip(batch.owners, new_indices):
            if owner is not None:
                self._factor_indices[owner].append(index)
        if self._step % self._policy.settings.retire_every_steps == 0:
            self._retire_phantoms()
        self._poses[self._step] = self._solver.pose(X(self._step))
        grew = batch.values.size() > 1
        if self._step % self.settings.covariance_refresh_steps == 0 or grew:
            self._pose_covariance = self._solver.covariance(X(self._step))  # else as predicted
        if self._step % self.settings.plane_refresh_steps == 0 or grew:
            # the whole estimate costs time linear in the run; the planes settle fast, so
            # they are read back every few steps and whenever a new one joins
            self._read_back()

    def _add_odometry(self, batch: _Batch, odometry: PlanarMotion) -> None:
        previous = self._step
        self._step += 1
        motion = odometry.pose3()
        sigmas = odometry_sigmas(odometry, *self._noise)
        batch.add(gtsam.BetweenFactorPose3(X(previous), X(self._step), motion, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        self._poses[self._step] = self._poses[previous].compose(motion)
        batch.values.insert(X(self._step), self._poses[self._step])
        self._pose_covariance = self._pose_covariance + np.diag(sigmas**2)  # predicted, roughly

    def _add_landmark(self, batch: _Batch, key: int, plane: NDArray[np.float64], sightings: tuple[Sighting, ...]) -> None:
        landmark = gtsam.OrientedPlane3(plane)
        self._planes[key] = landmark
        self._factor_indices[key] = array("q")
        batch.values.insert(L(key), landmark)
        # a weak prior keeps a landmark determined even when the robust loss mutes its factors
        sigmas = np.array([self.settings.landmark_prior_normal_sigma_rad] * 2 + [self.settings.landmark_prior_offset_sigma_m])
        batch.add(plane_prior(landmark, gtsam.noiseModel.Diagonal.Sigmas(sigmas), L(key)))
        self._add_plane_factors(batch, [(key, s) for s in sightings])

    def _add_plane_factors(self, batch: _Batch, joined) -> None:
        """One robust plane factor per sighting: the measured plane in the pose's frame, the
        wall point's covariance carried into the plane's local coordinates, floored."""
        if not joined:
            return
        wall_points = np.array([s.wall_point for _, s in joined])
        measured, bases = planes_from_wall_points(wall_points)
        covariances = plane_covariance(wall_points, np.array([s.covariance for _, s in joined]), bases) + self._floor
        for (key, sighting), plane, covariance in zip(joined, measured, covariances):
            gaussian = gtsam.noiseModel.Gaussian.Covariance(covariance)  # positive definite: floored
            robust = gtsam.noiseModel.Robust.Create(self._huber, gaussian)
            batch.add(anchored_plane_factor(plane, robust, X(sighting.pose_index), WORLD, L(key)), key)

    def _pose_of(self, index: int) -> tuple[NDArray[np.float64], float]:
        pose = self._poses[index]
        return pose.translation(), pose.rotation().yaw()

    def _kept(self) -> list[int]:
        return [WORLD] + [L(key) for key in self._planes]

    def _plane_rows(self) -> dict[int, NDArray[np.float64]]:
        return {key: plane.planeCoefficients() for key, plane in self._planes.items()}

    def _retire_phantoms(self) -> None:
        """Planes the policy retires lose their factors (the landmark keeps its weak prior)."""
        for key in self._policy.retire(self._plane_rows(), self._poses[self._step].translation()):
            del self._planes[key]
            self._solver.remove(list(self._factor_indices.pop(key)), self._kept(), self._step)

    @property
    def accepted(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every observation that joined a confirmed wall: (pose index (P,), wall point in the
        robot frame (P, 3)), in order of the poses."""
        return self._policy.accepted()

    def _read_back(self) -> None:
        """Planes, and the poses still being smoothed, from the whole current estimate."""
        estimate = self._solver.estimate()
        for key in self._planes:
            self._planes[key] = estimate.atOrientedPlane3(L(key))
        for k in range(self._solver.smoothed_since(self._step), self._step + 1):
            if estimate.exists(X(k)):
                self._poses[k] = estimate.atPose3(X(k))

    def poses(self) -> NDArray[np.float64]:
        """Latest estimate of every pose, (K, 4): x, y, z, heading (a pose the fixed-lag
        smoother has marginalised keeps its estimate from when it left the window)."""
        self._read_back()
        return np.array([[*self._poses[k].translation(), self._poses[k].rotation().yaw()] for k in range(self._step + 1)])

    def walls(self) -> NDArray[np.float64]:
        """Confirmed wall planes, world frame, rows (nx, ny, nz, d)."""
        return np.array([plane.planeCoefficients() for plane in self._planes.values()]).reshape(-1, 4)

    def wall_sigmas(self) -> NDArray[np.float64]:
        """Each confirmed wall's marginal standard deviations, rows (offset m, normal angle rad):
        the plane's tangent space is the normal's two angles and the offset."""
        rows = []
        for key in self._planes:
            covariance = self._solver.covariance(L(key))
            rows.append((np.sqrt(covariance[2, 2]), np.sqrt(np.max(np.linalg.eigvalsh(covariance[:2, :2])))))
        return np.array(rows, dtype=np.float64).reshape(-1, 2)

    def wall_extents(self) -> NDArray[np.float64]:
        """Where each confirmed wall was heard from end to end, (W, 2, 3), world frame."""
        extents = self._policy.extents(self._plane_rows())
        return np.array([extents[key] for key in self._planes]).reshape(-1, 2, 3)

    def current_pose(self) -> NDArray[np.float64]:
        """The current pose estimate (x, y, z, heading)."""
        pose = self._poses[self._step]
        return np.array([*pose.translation(), pose.rotation().yaw()])
