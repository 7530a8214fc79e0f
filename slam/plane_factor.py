"""Plane factors that take a robust noise model (GTSAM 4.3).

GTSAM's OrientedPlane3Factor only accepts Gaussian noise models. An observation's factor is
gtsam_unstable's LocalOrientedPlane3Factor (C++, any noise model, Huber or Cauchy included, so
a wrong echo can be down-weighted), with its anchor pose held at the world origin: its error is
measured.errorVector(predicted), in the tangent basis of the measured plane, the basis the
observation's covariance is given in. A weak prior on a plane landmark, which GTSAM's Python
API lacks, is a CustomFactor.
"""

from __future__ import annotations

import gtsam
import gtsam_unstable
import numpy as np


def anchored_plane_factor(
    measured: gtsam.OrientedPlane3, noise: gtsam.noiseModel.Base, pose_key: int, anchor_key: int, plane_key: int
) -> gtsam.NonlinearFactor:
    """Factor between a Pose3, the anchor Pose3 whose frame the plane landmark is held in,
    and the OrientedPlane3 landmark, for a plane `measured` in the pose's frame; error of
    dimension 3."""
    return gtsam_unstable.LocalOrientedPlane3Factor(measured, noise, pose_key, anchor_key, plane_key)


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
