"""Scores of a run against the true room: map RMS, trajectory error, walls, planner safety."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from sim.floor_plan import segment_distances, wall_segments
from sim.room import Room

WALL_MATCH_DEG = 5.0
WALL_MATCH_M = 0.1
COVERAGE_SPACING_M = 0.1
COVERAGE_RADIUS_M = 2.5
MIN_POINTS_FOR_PLANE = 10


def place_points(pose_index: NDArray[np.int64], wall_points: NDArray[np.float64], poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wall points (robot frame, (P, 3)) seen at poses `pose_index` (P,), placed in the world
    with the poses (K, 4: x, y, z, heading)."""
    index = np.asarray(pose_index, dtype=np.int64)
    if index.size == 0:
        return np.zeros((0, 3))
    local = np.asarray(wall_points, dtype=np.float64).reshape(-1, 3)
    world = np.stack([*_turned(local[:, 0], local[:, 1], poses[index, 3]), local[:, 2]], axis=1)
    return world + poses[index, :3]


def _turned(
    x: NDArray[np.float64], y: NDArray[np.float64], angle: NDArray[np.float64] | float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, y) turned by `angle` (rad) about the vertical."""
    c, s = np.cos(angle), np.sin(angle)
    return c * x - s * y, s * x + c * y


def distance_to_nearest_plane(points: NDArray[np.float64], planes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each point's distance (m) to the nearest of the planes (rows nx, ny, nz, d, n unit)."""
    return np.min(np.abs(points @ planes[:, :3].T + planes[:, 3]), axis=1)


@dataclass(frozen=True)
class WallScore:
    """One estimated plane against the true plane nearest in angle."""

    normal: list[float]
    offset_m: float
    offset_error_m: float
    angle_error_deg: float
    true_index: int | None  # None: it matches no true plane within 5 degrees and 0.1 m


def match_planes(estimated: NDArray[np.float64], true: NDArray[np.float64]) -> list[WallScore]:
    """Each estimated plane against the true ones: of those within WALL_MATCH_DEG the nearest
    in offset (a room that is not convex has parallel walls), else the nearest in angle."""
    rows = []
    for plane in estimated:
        normal = plane[:3] / np.linalg.norm(plane[:3])
        angles = np.degrees(np.arccos(np.clip(true[:, :3] @ normal, -1.0, 1.0)))
        offsets = np.abs(plane[3] / np.linalg.norm(plane[:3]) - true[:, 3])
        index = int(np.argmin(np.where(angles <= WALL_MATCH_DEG, offsets, np.inf))) if np.any(angles <= WALL_MATCH_DEG) \
            else int(np.argmin(angles))
        offset_error = float(plane[3] / np.linalg.norm(plane[:3]) - true[index, 3])
        matched = angles[index] <= WALL_MATCH_DEG and abs(offset_error) <= WALL_MATCH_M
        rows.append(WallScore(normal.tolist(), float(plane[3] / np.linalg.norm(plane[:3])), offset_error,
                              float(angles[index]), index if matched else None))
    return rows


def fit_planes_to_points(points: NDArray[np.float64], true: NDArray[np.float64]) -> NDArray[np.float64]:
    """For a backend without plane landmarks: a least-squares plane through the points nearest
    each true wall (the true walls only sort the points; the fit is the backend's own)."""
    if points.shape[0] == 0:
        return np.zeros((0, 4))
    nearest = np.argmin(np.abs(points @ true[:, :3].T + true[:, 3]), axis=1)
    planes = []
    for wall in range(true.shape[0]):
        group = points[nearest == wall]
        if group.shape[0] < MIN_POINTS_FOR_PLANE:
            continue
        centre = group.mean(axis=0)
        normal = np.linalg.svd(group - centre, full_matrices=False)[2][-1]
        if normal @ true[wall, :3] < 0:
            normal = -normal
        planes.append([*normal, -normal @ centre])
    return np.array(planes).reshape(-1, 4)


def planar_alignment(estimated_xy: NDArray[np.float64], true_xy: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]] | None:
    """The rotation (rad, about the vertical) and translation (m) that best map the estimated
    positions (K, 2) onto the true ones in least squares (Kabsch / Umeyama without scale, as
    evo's aligned APE); None where the positions do not fix a rotation (fewer than two apart)."""
    a, b = np.asarray(estimated_xy, dtype=np.float64), np.asarray(true_xy, dtype=np.float64)
    centred_a, centred_b = a - a.mean(axis=0), b - b.mean(axis=0)
    if a.shape[0] < 2 or np.max(np.linalg.norm(centred_a, axis=1)) < 1e-6:
        return None
    cross = centred_a.T @ centred_b  # sum of a_i b_i^T
    angle = float(np.arctan2(cross[0, 1] - cross[1, 0], cross[0, 0] + cross[1, 1]))
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return angle, b.mean(axis=0) - rotation @ a.mean(axis=0)


@dataclass(frozen=True)
class AlignedScores:
    """A backend's scores once its whole estimate (trajectory and map) is moved by the planar
    rigid transform that best aligns its trajectory to the truth: what the map's shape is worth
    apart from how well the start anchored its position and heading."""

    rotation_deg: float
    translation_m: list[float]
    ate_rmse_m: float
    wall_offset_rmse_m: float | None
    wall_angle_rmse_deg: float | None


@dataclass(frozen=True)
class BackendScores:
    """A backend's map and trajectory against the truth (DESIGN.md's report keys); None
    where nothing was mapped to compute it from."""

    map_rms_m: float | None
    reflector_points: int
    ate_rmse_m: float | None
    wall_offset_rmse_m: float | None
    wall_angle_rmse_deg: float | None
    walls_found: int | None  # None: no true room to match against
    false_walls: int | None
    walls: list[WallScore]
    aligned: AlignedScores | None = None  # None: no truth, or a trajectory that fixes no rotation


def score_backend(
    pose_index: NDArray[np.int64], wall_points: NDArray[np.float64], poses: NDArray[np.float64],
    planes: NDArray[np.float64], truth: NDArray[np.float64] | None, room: Room | None,
) -> BackendScores:
    """Scores of one backend: its map points (pose index, robot-frame wall point), its pose
    estimates (K, 4), its planes (rows nx, ny, nz, d; none for dead reckoning, whose planes
    are fitted to its points), against the true poses (K, 4) and room (None: no room known,
    so only the trajectory is scored). A map point's error is its distance to the nearest
    true surface (`room.surface_distances`). `aligned` scores the same after the planar rigid
    transform that best aligns the trajectory to the truth (see `planar_alignment`)."""
    scores = _scores(pose_index, wall_points, poses, planes, truth, room)
    alignment = None if truth is None or room is None else planar_alignment(poses[:, :2], truth[:, :2])
    if alignment is None:
        return scores
    angle, shift = alignment
    moved = _scores(pose_index, wall_points, _moved_poses(poses, angle, shift), _moved_planes(planes, angle, shift), truth, room)
    assert moved.ate_rmse_m is not None
    return replace(scores, aligned=AlignedScores(float(np.degrees(angle)), shift.tolist(), moved.ate_rmse_m,
                                                  moved.wall_offset_rmse_m, moved.wall_angle_rmse_deg))


def _moved_poses(poses: NDArray[np.float64], angle: float, shift: NDArray[np.float64]) -> NDArray[np.float64]:
    """Poses (K, 4) turned by `angle` about the world's vertical axis, then shifted."""
    moved = poses.copy()
    moved[:, 0], moved[:, 1] = _turned(poses[:, 0], poses[:, 1], angle)
    moved[:, :2] += shift
    moved[:, 3] = poses[:, 3] + angle
    return moved


def _moved_planes(planes: NDArray[np.float64], angle: float, shift: NDArray[np.float64]) -> NDArray[np.float64]:
    """Planes (rows nx, ny, nz, d) under the same motion: n' = R n, d' = d - n' . t."""
    if planes.shape[0] == 0:
        return planes
    normals = np.stack([*_turned(planes[:, 0], planes[:, 1], angle), planes[:, 2]], axis=1)
    return np.column_stack([normals, planes[:, 3] - normals[:, :2] @ shift])


def _scores(
    pose_index: NDArray[np.int64], wall_points: NDArray[np.float64], poses: NDArray[np.float64],
    planes: NDArray[np.float64], truth: NDArray[np.float64] | None, room: Room | None,
) -> BackendScores:
    points = place_points(pose_index, wall_points, poses)
    ate = None if truth is None else float(np.sqrt(np.mean(np.sum((poses[:, :3] - truth[:, :3]) ** 2, axis=1))))
    if room is None:
        return BackendScores(None, int(points.shape[0]), ate, None, None, None, None, [])
    true_planes = room.planes
    distances = room.surface_distances(points) if points.size else np.zeros(0)
    estimated = planes if planes.shape[0] else fit_planes_to_points(points, true_planes)
    walls = match_planes(estimated, true_planes)
    matched = [w for w in walls if w.true_index is not None]
    return BackendScores(
        map_rms_m=float(np.sqrt(np.mean(distances**2))) if distances.size else None,
        reflector_points=int(points.shape[0]),
        ate_rmse_m=ate,
        wall_offset_rmse_m=float(np.sqrt(np.mean([w.offset_error_m**2 for w in matched]))) if matched else None,
        wall_angle_rmse_deg=float(np.sqrt(np.mean([w.angle_error_deg**2 for w in matched]))) if matched else None,
        walls_found=len({w.true_index for w in matched}),
        false_walls=len(walls) - len(matched),
        walls=walls,
    )


def perimeter_coverage(room: Room, trajectory_xy: NDArray[np.float64]) -> float:
    """Fraction of points every 0.1 m along the walls at the robot's height that the true
    trajectory passed within 2.5 m of."""
    pieces = []
    for a, b in wall_segments(room.floor_plan):
        count = max(int(np.linalg.norm(b - a) / COVERAGE_SPACING_M), 1)
        t = np.arange(count) / count
        pieces.append(a + t[:, None] * (b - a))
    points = np.concatenate(pieces)
    # a k-d tree of the path: a long run's path against every wall point at once would take
    # memory in proportion to both (320 MB at 50 000 steps in the thesis room)
    nearest, _ = cKDTree(trajectory_xy).query(points, distance_upper_bound=COVERAGE_RADIUS_M + 1.0)
    return float(np.mean(nearest <= COVERAGE_RADIUS_M))


def min_clearance(room: Room, trajectory_xy: NDArray[np.float64]) -> float:
    """Smallest horizontal distance of the robot's origin from a wall along its true path."""
    return float(np.min(segment_distances(trajectory_xy, wall_segments(room.floor_plan))))


def timing_summary(stages: dict[str, NDArray[np.float64]]) -> dict[str, dict[str, float]]:
    """Median and 95th percentile of each stage's per-step times (ms)."""
    return {name: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))} for name, v in stages.items() if len(v)}
