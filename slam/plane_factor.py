"""A plane observation factor that takes a robust noise model (GTSAM 4.3).

GTSAM's OrientedPlane3Factor only accepts Gaussian noise models, so this CustomFactor
reproduces its error, plane.transform(pose).errorVector(measured), and chains the analytic
Jacobians that OrientedPlane3.transform and errorVector return; any noise model, Huber or
Cauchy included, can then down-weight a wrong echo.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray


def plane_factor(
    measured: NDArray[np.float64], noise: gtsam.noiseModel.Base, pose_key: int, plane_key: int
) -> gtsam.CustomFactor:
    """Factor between a Pose3 and an OrientedPlane3 landmark (world frame) for a plane
    `measured` = (nx, ny, nz, d) seen in the pose's frame; error of dimension 3."""
    measured_plane = gtsam.OrientedPlane3(np.asarray(measured, dtype=np.float64))

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        pose = values.atPose3(factor.keys()[0])
        plane = values.atOrientedPlane3(factor.keys()[1])
        if jacobians is None:
            return plane.transform(pose).errorVector(measured_plane)
        d_plane = np.zeros((3, 3), order="F")
        d_pose = np.zeros((3, 6), order="F")
        predicted = plane.transform(pose, d_plane, d_pose)
        d_error = np.zeros((3, 3), order="F")
        residual = predicted.errorVector(measured_plane, d_error, np.zeros((3, 3), order="F"))
        jacobians[0] = d_error @ d_pose
        jacobians[1] = d_error @ d_plane
        return residual

    return gtsam.CustomFactor(noise, [pose_key, plane_key], error)


def plane_prior(prior: gtsam.OrientedPlane3, noise: gtsam.noiseModel.Base, plane_key: int) -> gtsam.CustomFactor:
    """A prior on an OrientedPlane3 landmark (GTSAM's Python API has none): error
    plane.errorVector(prior), dimension 3."""

    def error(factor: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        plane = values.atOrientedPlane3(factor.keys()[0])
        if jacobians is None:
            return plane.errorVector(prior)
        d_plane = np.zeros((3, 3), order="F")
        residual = plane.errorVector(prior, d_plane, np.zeros((3, 3), order="F"))
        jacobians[0] = d_plane
        return residual

    return gtsam.CustomFactor(noise, [plane_key], error)
