"""Gating: how far, in Mahalanobis distance, a measured wall point lies from known planes."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

#: Uncertainty added to every comparison for the landmark's own estimate: its normal (rad) and
#: offset (m); the defaults of `AssociationSettings.landmark_sigma_*`.
LANDMARK_SIGMAS = (0.005, 0.01)


#: Planes this far apart in normal (cosine) or offset (m) are not compared further.
PREFILTER_COSINE = np.cos(np.deg2rad(30.0))
PREFILTER_OFFSET_M = 1.5


def gate_distances(
    world_planes: NDArray[np.float64],
    rotation: NDArray[np.float64],
    translation: NDArray[np.float64],
    pose_covariance: NDArray[np.float64],
    wall_points: NDArray[np.float64],
    covariances: NDArray[np.float64],
    floor_sigmas: tuple[float, float] = (0.0, 0.0),
    landmark_sigmas: tuple[float, float] = LANDMARK_SIGMAS,
) -> NDArray[np.float64]:
    """Squared Mahalanobis distances (n, m) of n wall points measured at a pose (robot frame,
    their 3 x 3 covariances) from m world planes (rows nx, ny, nz, d) seen from that pose.

    The comparison is made on the wall point (-d n of the plane in the robot frame), where the
    frontend's covariance lives; the pose's uncertainty (6 x 6, GTSAM's tangent order: body
    rotation, then body translation) is carried in through the Jacobian of the predicted
    point, and each side's plane uncertainty (`landmark_sigmas` for the landmark, `floor_sigmas`
    for the measurement: normal in rad, offset in m) becomes |w| sigma across the normal and
    sigma along it. Planes that are not roughly alike (normals more than 30 degrees apart, so
    never opposite ones, or offsets 1.5 m apart) are at infinity.
    """
    planes = np.ascontiguousarray(world_planes, dtype=np.float64).reshape(-1, 4)
    w = np.ascontiguousarray(wall_points, dtype=np.float64).reshape(-1, 3)
    normal_variance = floor_sigmas[0] ** 2 + landmark_sigmas[0] ** 2
    offset_variance = floor_sigmas[1] ** 2 + landmark_sigmas[1] ** 2
    return _gate_kernel(
        planes, np.ascontiguousarray(rotation, dtype=np.float64), np.asarray(translation, dtype=np.float64),
        np.ascontiguousarray(pose_covariance, dtype=np.float64), w,
        np.ascontiguousarray(covariances, dtype=np.float64).reshape(-1, 3, 3), normal_variance, offset_variance,
    )


@njit(cache=True)
def _gate_kernel(planes, rotation, translation, pose_covariance, w, covariances, normal_variance, offset_variance):
    n_points, n_planes = w.shape[0], planes.shape[0]
    d2 = np.full((n_points, n_planes), np.inf)
    jacobian, total, error = np.empty((3, 6)), np.empty((3, 3)), np.empty(3)
    for j in range(n_planes):
        # the plane in the robot frame: R^T n and n . t + d
        normal = np.zeros(3)
        offset = planes[j, 3]
        for r in range(3):
            offset += planes[j, r] * translation[r]
            for c in range(3):
                normal[r] += rotation[c, r] * planes[j, c]
        # a body rotation omega turns the normal by n x omega; a body translation v adds n . v
        # to d; the predicted wall point is -d n
        skew = ((0.0, -normal[2], normal[1]), (normal[2], 0.0, -normal[0]), (-normal[1], normal[0], 0.0))
        for r in range(3):
            for c in range(3):
                jacobian[r, c] = -offset * skew[r][c]
                jacobian[r, 3 + c] = -normal[r] * normal[c]
        pose_term = jacobian @ pose_covariance @ jacobian.T
        for i in range(n_points):
            distance = np.sqrt(w[i, 0] ** 2 + w[i, 1] ** 2 + w[i, 2] ** 2)
            cosine = -(w[i, 0] * normal[0] + w[i, 1] * normal[1] + w[i, 2] * normal[2]) / distance
            if cosine <= PREFILTER_COSINE or abs(offset - distance) >= PREFILTER_OFFSET_M:
                continue
            for r in range(3):
                error[r] = w[i, r] + offset * normal[r]
                for c in range(3):
                    radial = w[i, r] * w[i, c] / distance**2
                    across = (1.0 if r == c else 0.0) - radial
                    total[r, c] = covariances[i, r, c] + pose_term[r, c] + distance**2 * normal_variance * across + offset_variance * radial
            d2[i, j] = _mahalanobis3(total, error)
    return d2


@njit(cache=True)
def _mahalanobis3(s, e):
    """e^T s^-1 e for a symmetric positive definite 3 x 3 s, by its Cholesky factor."""
    l00 = np.sqrt(s[0, 0])
    l10 = s[1, 0] / l00
    l20 = s[2, 0] / l00
    l11 = np.sqrt(s[1, 1] - l10 * l10)
    l21 = (s[2, 1] - l20 * l10) / l11
    l22 = np.sqrt(s[2, 2] - l20 * l20 - l21 * l21)
    y0 = e[0] / l00
    y1 = (e[1] - l10 * y0) / l11
    y2 = (e[2] - l20 * y0 - l21 * y1) / l22
    return y0 * y0 + y1 * y1 + y2 * y2
