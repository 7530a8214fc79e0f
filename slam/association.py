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


def explained_by_map(
    virtual_source: NDArray[np.float64],
    source: NDArray[np.float64],
    tolerance_m: float,
    confirmed: NDArray[np.float64],
    tentative: NDArray[np.float64],
    position: NDArray[np.float64],
    own: NDArray[np.float64],
) -> bool:
    """Whether the map explains one echo (seen as the plane `own`) as a higher-order image:
    second order with the confirmed and the tentative planes, third order with the confirmed
    ones; in each set, planes behind a nearer one (`own` included) explain nothing (see
    `behind_nearer`). One compiled call for what `behind_nearer` and `explained_as_image`
    do in four."""
    return bool(
        _explained_by_map_kernel(
            np.asarray(virtual_source, dtype=np.float64), np.asarray(source, dtype=np.float64), float(tolerance_m),
            np.ascontiguousarray(confirmed, dtype=np.float64).reshape(-1, 4),
            np.ascontiguousarray(tentative, dtype=np.float64).reshape(-1, 4),
            np.asarray(position, dtype=np.float64), np.ascontiguousarray(own, dtype=np.float64).reshape(1, 4),
        )
    )


@njit(cache=True)
def _explained_by_map_kernel(virtual, source, tolerance, confirmed, tentative, position, own):
    every = np.concatenate((confirmed, tentative))
    echoes, sources, tolerances = virtual.reshape(1, 3), source.reshape(1, 3), np.full(1, tolerance)
    for planes, order in ((every, 2), (confirmed, 3)):
        behind = _behind_kernel(planes, np.concatenate((planes, own)), position)
        kept = planes[~behind]
        if _explained_kernel(echoes, sources, np.ascontiguousarray(kept[:, :3]), np.ascontiguousarray(kept[:, 3]), tolerances, order)[0]:
            return True
    return False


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


def gate_distances(
    world_planes: NDArray[np.float64],
    rotation: NDArray[np.float64],
    translation: NDArray[np.float64],
    pose_covariance: NDArray[np.float64],
    wall_points: NDArray[np.float64],
    covariances: NDArray[np.float64],
    floor_sigmas: tuple[float, float] = (0.0, 0.0),
) -> NDArray[np.float64]:
    """Squared Mahalanobis distances (n, m) of n wall points measured at a pose (robot frame,
    their 3 x 3 covariances) from m world planes (rows nx, ny, nz, d) seen from that pose.

    The comparison is made on the wall point (-d n of the plane in the robot frame), where the
    frontend's covariance lives; the pose's uncertainty (6 x 6, GTSAM's tangent order: body
    rotation, then body translation) is carried in through the Jacobian of the predicted
    point, and each side's plane uncertainty (STATE_SIGMAS for the landmark, `floor_sigmas`
    for the measurement: normal in rad, offset in m) becomes |w| sigma across the normal and
    sigma along it. Planes that are not roughly alike (normals more than 30 degrees apart, so
    never opposite ones, or offsets 1.5 m apart) are at infinity.
    """
    planes = np.ascontiguousarray(world_planes, dtype=np.float64).reshape(-1, 4)
    w = np.ascontiguousarray(wall_points, dtype=np.float64).reshape(-1, 3)
    normal_variance = floor_sigmas[0] ** 2 + STATE_SIGMAS[0] ** 2
    offset_variance = floor_sigmas[1] ** 2 + STATE_SIGMAS[2] ** 2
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
    coefficients: NDArray[np.float64] = field(init=False)  # the plane as a row (nx, ny, nz, d)

    def __post_init__(self) -> None:
        self.coefficients = self.world_plane.planeCoefficients()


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
