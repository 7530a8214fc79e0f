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
    explained = np.zeros(virtual.shape[:-1], dtype=bool)
    if p.shape[0] < 2:
        return explained
    normals, offsets = p[:, :3], p[:, 3]
    src = np.asarray(source, dtype=np.float64)
    images = src[..., None, :] - 2.0 * (src @ normals.T + offsets)[..., :, None] * normals  # (..., M, 3)
    used = np.eye(p.shape[0], dtype=bool)  # [m, j]: image m was mirrored in plane j
    tolerance = np.asarray(tolerance_m, dtype=np.float64)[..., None, None]
    for _ in range(2, max_order + 1):
        side = images @ normals.T + offsets  # [..., m, j]: image m against plane j
        mirrored = images[..., :, None, :] - 2.0 * side[..., :, :, None] * normals  # (..., M, P, 3)
        fresh = ~used  # [m, j]: plane j is new to image m
        close = (np.linalg.norm(mirrored - virtual[..., None, None, :], axis=-1) < tolerance) & fresh
        explained |= np.any(close, axis=(-2, -1))
        keep = fresh.reshape(-1)
        images = mirrored.reshape(*mirrored.shape[:-3], -1, 3)[..., keep, :]
        used = (used[:, None, :] | np.eye(p.shape[0], dtype=bool)[None, :, :]).reshape(-1, p.shape[0])[keep]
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
    position = np.asarray(position, dtype=np.float64)
    distance, nearer_distance = p[:, :3] @ position + p[:, 3], q[:, :3] @ position + q[:, 3]
    facing = (p[:, :3] @ q[:, :3].T) > SAME_FACING_COSINE
    nearer = nearer_distance[None, :] < distance[:, None] - BEHIND_M  # [i, j]: j nearer than i
    return np.any(facing & nearer, axis=1)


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
