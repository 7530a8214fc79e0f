"""The map as wall patches: each plane cut to where it was heard, for the figures and the PLY.

A wall is a patch, not an infinite plane: the map points heard off it (the nearest plane,
within NEAR_M) give its extent along the wall; a wall is heard at the robot's height only, so
its patch reaches up to the mapped floor and ceiling (or UNBOUNDED_HALF_HEIGHT_M either side). A backend that keeps points only
(dead reckoning) gets its planes from its points and the directions they were heard in.

`write_map_ply` writes one ASCII PLY: the map points and the four corners of each patch as
vertices (property `kind`: 0 map point, 1 patch corner; `plane`: the plane a vertex belongs
to, -1 for none), two triangles per patch as faces, and an element `plane` of
(nx, ny, nz, d, sigma_offset_m, sigma_angle_rad) rows (NaN where the estimator gives no
uncertainty). open3d reads the points (`read_point_cloud`, or `t.io.read_point_cloud` with
the properties) and the patches (`read_triangle_mesh`); the extra element is standard PLY.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

#: A map point this near its nearest plane was heard off it (m).
NEAR_M = 0.1
#: A wall's echoes come from the robot's height only: without a mapped floor and ceiling to
#: bound it, its patch reaches this far above and below where it was heard (m).
UNBOUNDED_HALF_HEIGHT_M = 0.25
#: A map of points only: points heard in directions this close are one wall (degrees), if
#: they are at least this many and this fraction of all points.
DIRECTION_GROUP_DEG = 10.0
MIN_GROUP_POINTS = 10
MIN_GROUP_FRACTION = 0.05


@dataclass(frozen=True)
class WallPatch:
    """One plane cut to where it was heard.

    Attributes
    ----------
    plane : (4,) array
        n . p + d = 0, world frame, |n| = 1.
    sigma : (2,) array
        Standard deviations of the offset (m) and of the normal's angle (rad); NaN if unknown.
    corners : (4, 3) array or None
        The patch's corners in order round it (None: fewer than two points were heard off it).
    points : int
        How many map points were heard off it.
    """

    plane: NDArray[np.float64]
    sigma: NDArray[np.float64]
    corners: NDArray[np.float64] | None
    points: int

    @property
    def segment(self) -> NDArray[np.float64] | None:
        """The patch seen from above, (2, 2): the ends of a vertical wall's extent (None for a
        floor or ceiling, or an unheard plane)."""
        if self.corners is None or abs(self.plane[2]) > 0.7:
            return None
        return self.corners[[0, 1], :2]


def plane_axes(normal: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors in the plane: along a wall (horizontal) and up it; for a floor or
    ceiling, x and y as near as the plane allows."""
    n = normal / np.linalg.norm(normal)
    if abs(n[2]) > 0.7:
        u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    else:
        u = np.array([-n[1], n[0], 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def heard_off(points: NDArray[np.float64], planes: NDArray[np.float64]) -> NDArray[np.int64]:
    """For each map point (P, 3), the plane (W, 4) it was heard off: its nearest, if within
    NEAR_M, else -1; a floor's or ceiling's first. (Where the robot stood in the plane of a
    wall, beyond the wall's end, its floor and ceiling points lie in that plane too; a wall's
    own points are at the robot's height, far from both.)"""
    owner = np.full(points.shape[0], -1, dtype=np.int64)
    if planes.size and points.size:
        distances = np.abs(points @ planes[:, :3].T + planes[:, 3])  # (P, W)
        horizontal = np.abs(planes[:, 2]) > 0.7
        on_horizontal = np.any((distances <= NEAR_M) & horizontal[None, :], axis=1)
        distances = np.where(on_horizontal[:, None] & ~horizontal[None, :], np.inf, distances)
        nearest = np.argmin(distances, axis=1)
        owner = np.where(distances[np.arange(points.shape[0]), nearest] <= NEAR_M, nearest, -1)
    return owner


def wall_patches(points: NDArray[np.float64], planes: NDArray[np.float64],
                 sigmas: NDArray[np.float64] | None = None) -> list[WallPatch]:
    """Each plane (W, 4) with the extent of the map points (P, 3) heard off it."""
    planes = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sigmas = np.full((planes.shape[0], 2), np.nan) if sigmas is None or not len(sigmas) else np.asarray(sigmas).reshape(-1, 2)
    owner = heard_off(points, planes)
    horizontal = planes[np.abs(planes[:, 2]) > 0.7]
    patches = []
    for index, plane in enumerate(planes):
        heard = points[owner == index]
        corners = None
        if heard.shape[0] >= 2:
            u, v = plane_axes(plane[:3])
            foot = -plane[3] * plane[:3]
            a, b = (heard - foot) @ u, (heard - foot) @ v
            low, high = b.min(), b.max()
            if abs(plane[2]) < 0.3:  # a wall: heard at the robot's height only, so up to the
                centre = foot + 0.5 * (a.min() + a.max()) * u  # mapped floor and ceiling
                heights = [-(h[0] * centre[0] + h[1] * centre[1] + h[3]) / h[2] for h in horizontal]
                if len(heights) >= 2:
                    low, high = min(heights) - foot[2], max(heights) - foot[2]
                else:
                    low, high = low - UNBOUNDED_HALF_HEIGHT_M, high + UNBOUNDED_HALF_HEIGHT_M
            corners = np.array([foot + a0 * u + b0 * v for a0, b0 in
                                ((a.min(), low), (a.max(), low), (a.max(), high), (a.min(), high))])
        patches.append(WallPatch(plane, sigmas[index], corners, int(heard.shape[0])))
    return patches


def point_map_planes(points: NDArray[np.float64], observers: NDArray[np.float64]) -> NDArray[np.float64]:
    """Planes (W, 4) for a map of points only (dead reckoning), normals into the room.

    An echo's wall point is the wall's point nearest the robot, so the direction from the
    robot (`observers`, (P, 3): where each point was heard from) to the point is the wall's
    outward normal. Points are grouped by that direction (within DIRECTION_GROUP_DEG); a group
    holding at least MIN_GROUP_FRACTION of the points is a plane: its normal the group's mean
    direction reversed, its offset the median over its points (robust to the odd outlier).
    Fitting planes to the points alone (open3d's RANSAC `segment_plane` was tried) cannot
    work here: the wall ahead gives nearly the same point at every step, the points of the
    walls ahead and behind line up along the robot's path into a vertical "plane", and all
    wall points lie in the horizontal plane at the robot's height."""
    cloud = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    directions = cloud - np.asarray(observers, dtype=np.float64).reshape(-1, 3)
    directions /= np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    planes = []
    for members in _direction_groups(directions):
        if members.size < max(MIN_GROUP_POINTS, MIN_GROUP_FRACTION * cloud.shape[0]):
            continue
        normal = -np.mean(directions[members], axis=0)
        normal /= np.linalg.norm(normal)
        planes.append([*normal, float(np.median(-cloud[members] @ normal))])
    return np.array(planes, dtype=np.float64).reshape(-1, 4)


def _direction_groups(directions: NDArray[np.float64]) -> list[NDArray[np.int64]]:
    """Indices of the points whose directions agree within DIRECTION_GROUP_DEG of a group's
    first, greedily in order."""
    cosine = np.cos(np.deg2rad(DIRECTION_GROUP_DEG))
    left = np.arange(directions.shape[0])
    groups = []
    while left.size:
        close = directions[left] @ directions[left[0]] >= cosine
        groups.append(left[close])
        left = left[~close]
    return groups


def write_map_ply(path: Path, points: NDArray[np.float64], patches: list[WallPatch]) -> None:
    """The map points and the wall patches as one ASCII PLY (see the module's notes)."""
    xyz = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    owner = heard_off(xyz, np.array([p.plane for p in patches]).reshape(-1, 4))
    vertices = [np.column_stack([xyz, np.zeros(xyz.shape[0]), owner])]
    faces = []
    first = xyz.shape[0]
    for index, patch in enumerate(patches):
        if patch.corners is None:
            continue
        vertices.append(np.column_stack([patch.corners, np.ones(4), np.full(4, index)]))
        faces += [(first, first + 1, first + 2), (first, first + 2, first + 3)]
        first += 4
    table = np.vstack(vertices)
    header = "\n".join([
        "ply", "format ascii 1.0", "comment acoustic-slam map: points (kind 0) and wall patches (kind 1), metres",
        f"element vertex {table.shape[0]}", "property double x", "property double y", "property double z",
        "property uchar kind", "property int plane",
        f"element face {len(faces)}", "property list uchar int vertex_indices",
        f"element plane {len(patches)}", "property double nx", "property double ny", "property double nz",
        "property double d", "property double sigma_offset_m", "property double sigma_angle_rad", "end_header",
    ])
    with path.open("w") as out:
        out.write(header + "\n")
        for x, y, z, kind, plane in table:
            out.write(f"{x:.9f} {y:.9f} {z:.9f} {int(kind)} {int(plane)}\n")
        for face in faces:
            out.write(f"3 {face[0]} {face[1]} {face[2]}\n")
        for patch in patches:
            values = [*patch.plane, *patch.sigma]
            out.write(" ".join("nan" if not np.isfinite(v) else f"{v:.9g}" for v in values) + "\n")

