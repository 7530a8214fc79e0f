"""Higher-order echoes: which echoes known planes explain as images, which planes lie behind
others. A second-order image's bisector plane is a phantom wall; in a convex room a plane
behind a nearer one facing the same way cannot be a wall."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

#: An echo whose image source lies this near (m) the second-order image of two known planes
#: is that image, not a wall (more where the image source itself is less certain); the least
#: tolerance, `AssociationSettings.explained_m`, is the user's.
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
