"""Conversions between the frontend's observations, odometry and GTSAM's types."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

#: Floors on the odometry noise (perfect odometry still needs a proper Gaussian).
MIN_TRANSLATION_SIGMA_M = 1e-4
MIN_ROTATION_SIGMA_RAD = 1e-5
#: How tightly the planar robot keeps z, roll and pitch.
PLANAR_SIGMA = 1e-6


def planar_pose(x: float, y: float, z: float, heading: float) -> gtsam.Pose3:
    """The Pose3 of a planar pose: position (m) and heading about +z (rad)."""
    return gtsam.Pose3(gtsam.Rot3.Yaw(heading), np.array([x, y, z]))


def yaw_rotation(heading: float) -> NDArray[np.float64]:
    """The rotation (3, 3) about +z by `heading` (rad): robot frame to world."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class PlanarMotion:
    """One step of planar odometry: the new pose in the old pose's frame, (dx, dy) in metres
    and the heading change in radians. A turn-then-drive move is `turn_then_drive`; recorded
    paths may move sideways and turn mid-step, and every backend takes the general form."""

    dx_m: float
    dy_m: float
    dheading_rad: float

    @classmethod
    def turn_then_drive(cls, forward_m: float, turn_rad: float) -> PlanarMotion:
        """Turn in place by `turn_rad`, then drive `forward_m` along the new heading."""
        return cls(forward_m * np.cos(turn_rad), forward_m * np.sin(turn_rad), turn_rad)

    @property
    def distance_m(self) -> float:
        """How far the move went (m)."""
        return float(np.hypot(self.dx_m, self.dy_m))

    def pose3(self) -> gtsam.Pose3:
        """The motion as a Pose3 (the new pose in the old one's frame)."""
        return gtsam.Pose3(gtsam.Rot3.Yaw(self.dheading_rad), np.array([self.dx_m, self.dy_m, 0.0]))

    def applied_to(self, x: float, y: float, heading: float) -> tuple[float, float, float]:
        """The planar pose (x, y, heading) this motion leads to from (x, y, heading)."""
        c, s = np.cos(heading), np.sin(heading)
        return x + c * self.dx_m - s * self.dy_m, y + s * self.dx_m + c * self.dy_m, heading + self.dheading_rad


def relative_motion(forward_m: float, turn_rad: float) -> gtsam.Pose3:
    """Turn in place by `turn_rad`, then drive `forward_m` along the new heading."""
    return PlanarMotion.turn_then_drive(forward_m, turn_rad).pose3()


def odometry_sigmas(motion: PlanarMotion, translation_fraction: float, heading_deg_per_m: float) -> NDArray[np.float64]:
    """Pose3 tangent sigmas [roll, pitch, yaw, x, y, z] of one move under `--odometry-noise T,R`:
    distance error T |d|, heading error R |d| degrees (half of which turns the direction of
    travel, hence a lateral error |d| R / 2), |d| the distance moved."""
    distance = motion.distance_m
    yaw = max(np.deg2rad(heading_deg_per_m) * distance, MIN_ROTATION_SIGMA_RAD)
    along = max(translation_fraction * distance, MIN_TRANSLATION_SIGMA_M)
    lateral = max(distance * np.deg2rad(heading_deg_per_m) * distance / 2.0, MIN_TRANSLATION_SIGMA_M)
    return np.array([PLANAR_SIGMA, PLANAR_SIGMA, yaw, along, lateral, PLANAR_SIGMA])


def plane_from_wall_point(wall_point: NDArray[np.float64]) -> gtsam.OrientedPlane3:
    """The plane whose point nearest the frame's origin is `wall_point` (normal towards the
    origin, so n . p + d = 0 with d = |wall_point|)."""
    return planes_from_wall_points(np.asarray(wall_point, dtype=np.float64).reshape(1, 3))[0][0]


def planes_from_wall_points(wall_points: NDArray[np.float64]) -> tuple[list[gtsam.OrientedPlane3], NDArray[np.float64]]:
    """`plane_from_wall_point` of each row of `wall_points` (n, 3), and the Unit3 bases of
    their normals (n, 3, 2), which `plane_covariance` takes."""
    distance = np.sqrt(np.sum(wall_points * wall_points, axis=1))
    normals = [gtsam.Unit3(n) for n in -wall_points / distance[:, None]]
    planes = [gtsam.OrientedPlane3(n, float(d)) for n, d in zip(normals, distance)]
    return planes, np.array([n.basis() for n in normals]).reshape(-1, 3, 2)


def plane_covariance(
    wall_point: NDArray[np.float64], covariance: NDArray[np.float64], bases: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """The wall-point covariance (m^2) carried into the plane factor's error,
    measured.errorVector(predicted): GTSAM's [B^T n_predicted, d_measured - d_predicted], B the
    measured normal's Unit3 basis. Several at once: `wall_point` (n, 3) and `covariance`
    (n, 3, 3) give (n, 3, 3). `bases` (n, 3, 2), the measured normals' bases, if the caller
    has them already.

    With w the wall point, n = -w / |w| and d = |w|: a measurement error dw turns the measured
    normal by dn = -(I - n n^T) dw / |w|, so the normal part of the error, B^T n_p = -B^T dn,
    moves by B^T dw / |w| (B^T n = 0), and the offset part by dd = w^T dw / |w|. (The normal
    part counts predicted minus measured and the offset part measured minus predicted, so
    in OrientedPlane3's local coordinates the normal-offset cross terms are the other way
    round; tests/slam/test_geometry.py checks both by Monte Carlo. docs/development.md tells
    how carrying them the other way once measured better on three seeds, and why it was
    luck.)"""
    w = np.asarray(wall_point, dtype=np.float64)
    points = w.reshape(-1, 3)
    distance = np.sqrt(np.sum(points * points, axis=1))
    if bases is None:
        bases = np.array([gtsam.Unit3(-p / r).basis() for p, r in zip(points, distance)])
    bases = np.asarray(bases).reshape(-1, 3, 2)
    jacobian = np.concatenate([np.transpose(bases, (0, 2, 1)), points[:, None, :]], axis=1) / distance[:, None, None]
    carried = jacobian @ np.asarray(covariance, dtype=np.float64).reshape(-1, 3, 3) @ np.transpose(jacobian, (0, 2, 1))
    return carried.reshape(w.shape[:-1] + (3, 3))
