"""Data association of wall observations with plane landmarks.

An observation joins the landmark with the smallest Mahalanobis distance inside a gate;
otherwise it starts a tentative landmark, which becomes a wall once K consistent observations
from different poses agree with it. A second-order image's plane turns and shifts as the robot
moves, so it never collects K consistent observations and is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from numba import njit
from numpy.typing import NDArray

#: chi-square(3) at 99.9 %: the gate on an observation's Mahalanobis distance.
GATE_CHI2 = 16.3
#: Uncertainty added to every comparison for the landmark's own estimate.
STATE_SIGMAS = np.array([0.005, 0.005, 0.01])  # two normal-direction coordinates (rad), d (m)
CONFIRMATIONS = 3
#: Observations of a tentative landmark must come from poses this far apart (m) or turned (rad).
MIN_BASELINE_M = 0.1
MIN_BASELINE_RAD = 0.05
#: Tentative landmarks not seen for this many steps are dropped.
TENTATIVE_STEPS = 40
#: An echo whose image source lies this near (m) the second-order image of two known planes
#: is that image, not a wall (more where the image source itself is less certain).
EXPLAINED_M = 0.1


def mirror(point: NDArray[np.float64], plane: NDArray[np.float64]) -> NDArray[np.float64]:
    """`point` mirrored in the plane (nx, ny, nz, d), n unit."""
    return point - 2.0 * (plane[:3] @ point + plane[3]) * plane[:3]


def explained_as_image(
    virtual_source: NDArray[np.float64],
    source: NDArray[np.float64],
    planes: list[NDArray[np.float64]] | NDArray[np.float64],
    tolerance_m: float | NDArray[np.float64] = EXPLAINED_M,
    max_order: int = 2,
) -> NDArray[np.bool_]:
    """Whether the image source (world frame) is the loudspeaker mirrored in two to
    `max_order` different known planes in turn: a higher-order echo, whose bisector plane is a
    phantom. (A plane used twice adds nothing new: between perpendicular walls the mirrors
    commute, so floor, wall, floor is the wall's own first-order image.) In a small room third-order echoes are strong
    enough to be heard; a robot driving along a wall sees their phantom planes stay put.

    Several echoes at once: `virtual_source` and `source` (S, 3), `tolerance_m` (S,) or one
    value; the answer is then (S,), else a 0-d array."""
    p = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
    virtual = np.asarray(virtual_source, dtype=np.float64)
    echoes = virtual.reshape(-1, 3)
    sources = np.broadcast_to(np.asarray(source, dtype=np.float64), virtual.shape).reshape(-1, 3)
    tolerance = np.broadcast_to(np.asarray(tolerance_m, dtype=np.float64), virtual.shape[:-1]).reshape(-1)
    explained = _explained_kernel(
        np.ascontiguousarray(echoes), np.ascontiguousarray(sources), np.ascontiguousarray(p[:, :3]),
        np.ascontiguousarray(p[:, 3]), np.ascontiguousarray(tolerance), int(max_order),
    )
    return explained.reshape(virtual.shape[:-1])


@njit(cache=True)
def _explained_kernel(virtual, source, normals, offsets, tolerance, max_order):
    """Depth-first over the chains of distinct planes, up to max_order mirrors, per echo."""
    n_planes = normals.shape[0]
    explained = np.zeros(virtual.shape[0], dtype=np.bool_)
    images = np.empty((max_order + 1, 3))  # images[k]: the source after k mirrors
    chain = np.empty(max_order, dtype=np.int64)  # the plane of each mirror
    next_plane = np.empty(max_order, dtype=np.int64)
    for e in range(virtual.shape[0]):
        for axis in range(3):
            images[0, axis] = source[e, axis]
        depth, next_plane[0] = 0, 0
        while depth >= 0 and not explained[e]:
            j = next_plane[depth]
            if j == n_planes:
                depth -= 1
                continue
            next_plane[depth] = j + 1
            fresh = True  # a plane used twice adds nothing new
            for level in range(depth):
                fresh = fresh and chain[level] != j
            if not fresh:
                continue
            chain[depth] = j
            side = offsets[j]
            for axis in range(3):
                side += images[depth, axis] * normals[j, axis]
            distance2 = 0.0
            for axis in range(3):
                images[depth + 1, axis] = images[depth, axis] - 2.0 * side * normals[j, axis]
                distance2 += (images[depth + 1, axis] - virtual[e, axis]) ** 2
            if depth >= 1 and distance2 < tolerance[e] ** 2:
                explained[e] = True
            elif depth + 1 < max_order:
                depth += 1
                next_plane[depth] = 0
    return explained


#: A plane most (this fraction) of whose latest RETIRE_SAMPLE echoes known planes explain as
#: higher-order images is a phantom: it is not confirmed, or it is retired.
RETIRE_FRACTION = 0.5
RETIRE_SAMPLE = 20


#: Planes whose normals lie this near (cosine) face the same way; the farther one of such a
#: pair, by more than BEHIND_M, lies behind the nearer one.
SAME_FACING_COSINE = np.cos(np.deg2rad(10.0))
BEHIND_M = 0.05


def behind_nearer(
    planes: list[NDArray[np.float64]] | NDArray[np.float64],
    position: NDArray[np.float64],
    also: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Which planes (rows nx, ny, nz, d, normals into the room) lie behind a nearer plane
    facing the same way (among them and the plane `also`), seen from `position`: in a convex
    room such a plane cannot be a wall, so it explains no echo. (A phantom from two parallel
    walls explains the wall it came from, with the other wall; the wall must not be taken for
    the phantom.)"""
    p = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
    q = p if also is None else np.vstack([p, np.asarray(also, dtype=np.float64).reshape(-1, 4)])
    return _behind_kernel(np.ascontiguousarray(p), np.ascontiguousarray(q), np.asarray(position, dtype=np.float64))


@njit(cache=True)
def _behind_kernel(p, q, position):
    behind = np.zeros(p.shape[0], dtype=np.bool_)
    nearer_distance = np.array([np.dot(q[j, :3], position) + q[j, 3] for j in range(q.shape[0])])
    for i in range(p.shape[0]):
        distance = np.dot(p[i, :3], position) + p[i, 3]
        for j in range(q.shape[0]):
            if np.dot(p[i, :3], q[j, :3]) > SAME_FACING_COSINE and nearer_distance[j] < distance - BEHIND_M:
                behind[i] = True
    return behind


#: Planes this far apart in normal (cosine) or offset (m) are not compared further.
PREFILTER_COSINE = np.cos(np.deg2rad(30.0))
PREFILTER_OFFSET_M = 1.5


def candidates(world_planes: NDArray[np.float64], pose: gtsam.Pose3, measured: gtsam.OrientedPlane3) -> NDArray[np.int64]:
    """Indices of the world planes (rows nx, ny, nz, d) roughly like the measured one seen
    from `pose`: a cheap screen before the Mahalanobis test."""
    if world_planes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    rotation, translation = pose.rotation().matrix(), pose.translation()
    normals = world_planes[:, :3] @ rotation  # R^T n for each row
    offsets = world_planes[:, :3] @ translation + world_planes[:, 3]
    coefficients = measured.planeCoefficients()
    near = (normals @ coefficients[:3] > PREFILTER_COSINE) & (np.abs(offsets - coefficients[3]) < PREFILTER_OFFSET_M)
    return np.flatnonzero(near)


def mahalanobis2(
    world_plane: gtsam.OrientedPlane3,
    pose: gtsam.Pose3,
    pose_covariance: NDArray[np.float64],
    measured: gtsam.OrientedPlane3,
    covariance: NDArray[np.float64],
) -> float:
    """Squared Mahalanobis distance of a plane measured at `pose` from a world-frame plane,
    the pose's uncertainty (6 x 6, GTSAM's tangent order) carried into the prediction.

    Unit3's error vector vanishes for opposite normals as well as equal ones (the floor and
    the ceiling), so planes whose normals differ by more than a right angle never match."""
    return predicted_mahalanobis2(predict(world_plane, pose), pose_covariance, measured, covariance)


def predict(world_plane: gtsam.OrientedPlane3, pose: gtsam.Pose3) -> tuple[gtsam.OrientedPlane3, NDArray[np.float64]]:
    """The world plane seen from `pose`, and its Jacobian with respect to the pose (3 x 6)."""
    d_pose = np.zeros((3, 6), order="F")
    predicted = world_plane.transform(pose, np.zeros((3, 3), order="F"), d_pose)
    return predicted, d_pose


def predicted_mahalanobis2(
    prediction: tuple[gtsam.OrientedPlane3, NDArray[np.float64]],
    pose_covariance: NDArray[np.float64],
    measured: gtsam.OrientedPlane3,
    covariance: NDArray[np.float64],
) -> float:
    """`mahalanobis2` from a `predict`ion made once for every observation of a step."""
    predicted, d_pose = prediction
    if predicted.normal().point3() @ measured.normal().point3() <= 0.0:
        return np.inf
    d_error = np.zeros((3, 3), order="F")
    error = predicted.errorVector(measured, d_error, np.zeros((3, 3), order="F"))
    jacobian = d_error @ d_pose
    total = covariance + jacobian @ pose_covariance @ jacobian.T + np.diag(STATE_SIGMAS**2)
    return float(error @ np.linalg.solve(total, error))


@dataclass(eq=False)  # compared by identity: its fields hold arrays
class Sighting:
    """One observation of a plane: which pose, the measured plane (pose frame), its covariance."""

    pose_index: int
    plane: gtsam.OrientedPlane3
    covariance: NDArray[np.float64]
    virtual_source: NDArray[np.float64]  # world frame, where the echo's image source was
    source: NDArray[np.float64]  # world frame, where the loudspeaker was
    tolerance_m: float = EXPLAINED_M  # how near a known higher-order image explains it


@dataclass(eq=False)  # compared by identity: its fields hold arrays
class Tentative:
    """A plane seen too few times to be trusted: its world-frame estimate and its sightings."""

    world_plane: gtsam.OrientedPlane3
    sightings: list[Sighting] = field(default_factory=list)
    last_step: int = 0


def distinct_poses(sightings: list[Sighting], poses: dict[int, gtsam.Pose3]) -> int:
    """How many sightings come from poses that differ from each other by the baseline."""
    kept: list[gtsam.Pose3] = []
    for sighting in sightings:
        pose = poses[sighting.pose_index]
        if all(
            np.linalg.norm(pose.translation() - other.translation()) >= MIN_BASELINE_M
            or abs(pose.rotation().between(other.rotation()).yaw()) >= MIN_BASELINE_RAD
            for other in kept
        ):
            kept.append(pose)
    return len(kept)
