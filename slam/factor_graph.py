"""The factor-graph backend: poses and wall planes estimated together by iSAM2 (GTSAM 4.3).

A Pose3 per step with a prior on the first, odometry between factors whose noise follows
`--odometry-noise`, an OrientedPlane3 landmark per confirmed wall (floor and ceiling too), and
one robust (Huber) plane factor per accepted observation with the observation's covariance.
iSAM2 gets only each step's new factors and values.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, W, X
from numpy.typing import NDArray

from frontend.array import DEFAULT_ARRAY
from frontend.observe import WallObservation
from slam.association import (
    CONFIRMATIONS,
    EXPLAINED_M,
    GATE_CHI2,
    RETIRE_FRACTION,
    RETIRE_SAMPLE,
    TENTATIVE_STEPS,
    Sighting,
    Tentative,
    behind_nearer,
    distinct_poses,
    explained_as_image,
    explained_by_map,
    gate_distances,
)
from slam.geometry import odometry_sigmas, planar_pose, plane_covariance, planes_from_wall_points, relative_motion
from slam.incremental import FixedLagSolver, IncrementalSolver, Isam2Solver
from slam.plane_factor import anchored_plane_factor, plane_prior

HUBER_K = 1.345
#: Observations the frontend is less sure of than this are not used.
MIN_CONFIDENCE = 0.5
PRIOR_SIGMAS = np.full(6, 1e-6)
LANDMARK_PRIOR_SIGMAS = np.array([1.0, 1.0, 10.0])
#: Least uncertainty of one observation (two normal coordinates in rad, d in m).
COVARIANCE_FLOOR = np.array([2e-4, 2e-4, 2e-4])
FLOOR_COVARIANCE = np.diag(COVARIANCE_FLOOR**2)
GATE_FLOOR_SIGMAS = (COVARIANCE_FLOOR[0], COVARIANCE_FLOOR[2])  # the same floor, as the gate takes it
PLANE_REFRESH_STEPS = 10
WORLD = W(0)
DEFAULT_LAG_STEPS = 200
#: The current pose's marginal covariance is computed this often; between, it is predicted.
COVARIANCE_REFRESH_STEPS = 5


class FactorGraphBackend:
    """Online pose-and-plane estimation; call `update` once per step."""

    name = "factor_graph"

    def __init__(
        self,
        start: tuple[float, float, float, float],
        odometry_noise: tuple[float, float] = (0.0, 0.0),
        source: NDArray[np.float64] = DEFAULT_ARRAY.source,
        lag_steps: int | None = DEFAULT_LAG_STEPS,
    ):
        self._source = np.asarray(source, dtype=np.float64)
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)  # one loss, shared by the factors
        parameters = gtsam.ISAM2Params()
        parameters.setRelinearizeThreshold(0.01)
        # Every pose sees the same few planes, so plain iSAM2's cost per step grows with the run.
        # The fixed-lag smoother marginalises poses older than the lag and keeps the planes.
        self._solver: IncrementalSolver = (
            Isam2Solver(parameters) if lag_steps is None else FixedLagSolver(parameters, lag_steps)
        )
        self._noise = odometry_noise
        self._step = 0
        self._poses: dict[int, gtsam.Pose3] = {0: planar_pose(*start)}
        self._planes: dict[int, gtsam.OrientedPlane3] = {}
        self._tentative: list[Tentative] = []
        self._sightings: dict[int, list[Sighting]] = {}  # landmark -> the echoes that built it
        self._factor_indices: dict[int, list[int]] = {}  # landmark -> its factors in iSAM2
        self._owners: list[int | None] = []  # landmark of each factor of the pending graph
        self._next_key = 0
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(0), self._poses[0], gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        self._owners.append(None)
        values = gtsam.Values()
        values.insert(X(0), self._poses[0])
        # the frame the planes are held in: the factors' anchor pose, fixed at the world origin
        # (a variable, so the fixed-lag smoother keeps it with the planes)
        graph.add(gtsam.PriorFactorPose3(WORLD, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        self._owners.append(None)
        values.insert(WORLD, gtsam.Pose3())
        self._pending: tuple[gtsam.NonlinearFactorGraph, gtsam.Values] | None = (graph, values)
        self._pose_covariance = np.diag(PRIOR_SIGMAS**2)
        self._plane_rows: NDArray[np.float64] | None = None  # the confirmed planes as rows, this step

    def update(self, odometry: tuple[float, float] | None, observations: list[WallObservation]) -> None:
        graph, values = self._pending if self._pending else (gtsam.NonlinearFactorGraph(), gtsam.Values())
        self._pending = None
        if odometry is not None:
            forward, turn = odometry
            previous = self._step
            self._step += 1
            motion = relative_motion(forward, turn)
            sigmas = odometry_sigmas(forward, *self._noise)
            graph.add(gtsam.BetweenFactorPose3(X(previous), X(self._step), motion, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
            self._owners.append(None)
            self._poses[self._step] = self._poses[previous].compose(motion)
            values.insert(X(self._step), self._poses[self._step])
            self._pose_covariance = self._pose_covariance + np.diag(sigmas**2)  # predicted, roughly
        self._plane_rows = None
        self._associate([o for o in observations if o.first_order_confidence >= MIN_CONFIDENCE], graph, values)
        self._tentative = [t for t in self._tentative if self._step - t.last_step <= TENTATIVE_STEPS]
        new_indices = self._solver.update(graph, values, [WORLD] + [L(key) for key in self._planes], self._step)
        for owner, index in zip(self._owners, new_indices):
            if owner is not None:
                self._factor_indices[owner].append(index)
        self._owners = []
        if self._step % PLANE_REFRESH_STEPS == 0:
            self._retire_phantoms()
        self._poses[self._step] = self._solver.pose(X(self._step))
        if self._step % COVARIANCE_REFRESH_STEPS == 0 or values.size() > 1:
            self._pose_covariance = self._solver.covariance(X(self._step))  # else as predicted
        if self._step % PLANE_REFRESH_STEPS == 0 or values.size() > 1:
            # the whole estimate costs time linear in the run; the planes settle fast, so
            # they are read back every few steps and whenever a new one joins
            self._read_back()

    def _associate(self, observations: list[WallObservation], graph, values) -> None:
        """Each observation joins the confirmed plane nearest in Mahalanobis distance inside the
        gate (all of a step's observations against all planes at once, again after a plane
        joins), or else, unless known planes explain it, a tentative plane."""
        pose = self._poses[self._step]
        rotation, translation = pose.rotation().matrix(), pose.translation()
        wall_points = np.array([o.wall_point for o in observations]).reshape(-1, 3)
        covariances = np.array([o.covariance for o in observations]).reshape(-1, 3, 3)
        nearest: list[int | None] = []  # the confirmed plane each observation joins, from `first` on
        first = 0
        for i, sighting in enumerate(self._sightings_of(observations, wall_points, covariances, rotation, translation)):
            if i - first == len(nearest):  # at the start, and after a plane joined the map
                keys, first = list(self._planes), i
                gate = gate_distances(
                    self._confirmed_rows(), rotation, translation, self._pose_covariance, wall_points[i:], covariances[i:], GATE_FLOOR_SIGMAS
                )
                best = np.argmin(gate, axis=1) if gate.shape[1] else np.zeros(gate.shape[0], dtype=np.int64)
                inside = gate[np.arange(gate.shape[0]), best] < GATE_CHI2 if gate.shape[1] else np.zeros(gate.shape[0], bool)
                nearest = [keys[b] if ok else None for b, ok in zip(best.tolist(), inside.tolist())]
            key = nearest[i - first]
            if key is not None:
                self._add_sighting(graph, sighting, key)
            elif self._join_tentative(sighting, wall_points[i], covariances[i], pose, rotation, graph, values):
                nearest = nearest[: i - first + 1]  # the rest again, against the new map

    def _sightings_of(self, observations, wall_points, covariances, rotation, translation) -> list[Sighting]:
        """The step's observations as sightings: measured plane, its covariance in the plane
        factor's error, image source and loudspeaker in the world, and how near a known
        higher-order image must come to explain the echo."""
        if not observations:
            return []
        spread = np.sqrt(np.diag(self._pose_covariance))  # GTSAM's tangent order
        virtual = np.array([o.virtual_source for o in observations])
        # the image source is twice as far out as the wall point, and as uncertain twice over;
        # in the world it also moves with the pose's uncertainty, the heading's times its range
        pose_spread = np.sqrt(np.sum(virtual * virtual, axis=1)) * spread[2] + np.hypot(spread[3], spread[4])
        tolerance = np.maximum(EXPLAINED_M, 6.0 * np.sqrt(np.trace(covariances, axis1=1, axis2=2)) + 3.0 * pose_spread)
        measured, bases = planes_from_wall_points(wall_points)
        plane_covariances = plane_covariance(wall_points, covariances, bases) + FLOOR_COVARIANCE
        world_virtual = virtual @ rotation.T + translation
        source = rotation @ self._source + translation
        return [
            Sighting(self._step, plane, c, v, source, float(t))
            for plane, c, v, t in zip(measured, plane_covariances, world_virtual, tolerance)
        ]

    def _join_tentative(self, sighting: Sighting, wall_point, covariance, pose: gtsam.Pose3, rotation, graph, values) -> bool:
        """File an echo no confirmed plane takes: nothing if known planes explain it, else with
        the nearest tentative plane inside the gate, or as a new one. True if that confirmed
        a plane (the map changed)."""
        world_plane = sighting.plane.transform(pose.inverse())
        if self._explained(sighting, world_plane):
            return False
        tentative_planes = np.array([t.coefficients for t in self._tentative]).reshape(-1, 4)
        distances = gate_distances(
            tentative_planes, rotation, pose.translation(), self._pose_covariance,
            wall_point, covariance, GATE_FLOOR_SIGMAS,
        )[0]
        if not (distances.size and distances.min() < GATE_CHI2):
            self._tentative.append(Tentative(world_plane, [sighting], self._step))
            return False
        tentative = self._tentative[int(np.argmin(distances))]
        tentative.sightings.append(sighting)
        tentative.last_step = self._step
        if distinct_poses(tentative.sightings, self._poses) < CONFIRMATIONS:
            return False
        # a phantom after all if most of its echoes are images of planes known since
        explained = sum(self._explained(s, tentative.world_plane, tentative) for s in tentative.sightings)
        if explained >= RETIRE_FRACTION * len(tentative.sightings):
            self._tentative.remove(tentative)
            return False
        self._promote(tentative, graph, values)
        return True

    def _explained(self, sighting: Sighting, plane: gtsam.OrientedPlane3, exclude: Tentative | None = None) -> bool:
        """Whether known planes explain the echo, seen as `plane`, as a higher-order image:
        second order with the tentative planes too, third order with the confirmed ones."""
        tentative = [t.coefficients for t in self._tentative if t is not exclude]
        return explained_by_map(
            sighting.virtual_source, sighting.source, sighting.tolerance_m, self._confirmed_rows(),
            np.array(tentative).reshape(-1, 4), self._poses[self._step].translation(), plane.planeCoefficients(),
        )

    def _confirmed_rows(self) -> NDArray[np.float64]:
        """The confirmed planes as rows (nx, ny, nz, d), in the order of `self._planes`; made
        once a step and again when the planes change."""
        if self._plane_rows is None:
            self._plane_rows = np.array([p.planeCoefficients() for p in self._planes.values()]).reshape(-1, 4)
        return self._plane_rows

    def _promote(self, tentative: Tentative, graph, values) -> None:
        key = self._next_key
        self._next_key += 1
        self._planes[key] = tentative.world_plane
        self._plane_rows = None
        values.insert(L(key), tentative.world_plane)
        # a weak prior keeps a landmark determined even when the robust loss mutes its factors
        graph.add(plane_prior(tentative.world_plane, gtsam.noiseModel.Diagonal.Sigmas(LANDMARK_PRIOR_SIGMAS), L(key)))
        self._owners.append(None)
        self._sightings[key], self._factor_indices[key] = [], []
        for sighting in tentative.sightings:
            self._add_sighting(graph, sighting, key)
        self._tentative.remove(tentative)

    def _add_sighting(self, graph, sighting: Sighting, key: int) -> None:
        graph.add(self._factor(sighting.plane, sighting.covariance, sighting.pose_index, key))
        self._owners.append(key)
        self._sightings[key].append(sighting)

    def _retire_phantoms(self) -> None:
        """Drop a confirmed plane once most of its echoes turn out to be higher-order images of
        other confirmed planes (seen before those planes were known): its factors are
        removed from iSAM2 and the landmark keeps only its weak prior. Planes behind a nearer
        one are looked at first and explain nothing."""
        position = self._poses[self._step].translation()
        behind = dict(zip(self._planes, behind_nearer(self._confirmed_rows(), position)))
        for key in sorted(self._planes, key=lambda k: not behind[k]):  # stable: behind ones first
            others = np.array([p.planeCoefficients() for k, p in self._planes.items() if k != key]).reshape(-1, 4)
            others = others[~behind_nearer(others, position, self._planes[key].planeCoefficients())]
            sightings = self._sightings[key][-RETIRE_SAMPLE:]
            explained = explained_as_image(
                np.array([s.virtual_source for s in sightings]), np.array([s.source for s in sightings]),
                others, np.array([s.tolerance_m for s in sightings]), max_order=3,
            )
            if np.count_nonzero(explained) >= RETIRE_FRACTION * len(sightings):
                del self._planes[key], self._sightings[key]
                self._plane_rows = None
                self._solver.remove(self._factor_indices.pop(key), [WORLD] + [L(k) for k in self._planes], self._step)

    @property
    def accepted(self) -> list[tuple[int, NDArray[np.float64]]]:
        """Every observation that joined a confirmed wall: (pose index, wall point in the
        robot frame), in order of the poses."""
        entries = [(s.pose_index, _wall_point(s.plane)) for sightings in self._sightings.values() for s in sightings]
        return sorted(entries, key=lambda entry: entry[0])

    def _factor(self, measured: gtsam.OrientedPlane3, covariance, pose_index: int, key: int) -> gtsam.NonlinearFactor:
        gaussian = gtsam.noiseModel.Gaussian.Covariance(covariance)  # positive definite: floored
        robust = gtsam.noiseModel.Robust.Create(self._huber, gaussian)
        return anchored_plane_factor(measured, robust, X(pose_index), WORLD, L(key))

    def _read_back(self) -> None:
        """Planes, and the poses still being smoothed, from the whole current estimate."""
        estimate = self._solver.estimate()
        for key in self._planes:
            self._planes[key] = estimate.atOrientedPlane3(L(key))
        self._plane_rows = None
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

    def current_pose(self) -> NDArray[np.float64]:
        pose = self._poses[self._step]
        return np.array([*pose.translation(), pose.rotation().yaw()])


def _wall_point(plane: gtsam.OrientedPlane3) -> NDArray[np.float64]:
    coefficients = plane.planeCoefficients()
    return -coefficients[3] * coefficients[:3]
