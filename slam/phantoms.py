"""Higher-order echoes: which echoes known planes explain as images, which planes lie behind
others. A second-order image's bisector plane is a phantom wall; in a convex room a plane
behind a nearer one facing the same way cannot be a wall."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from frontend.images import EXPLAINED_M, explained_kernel, explained_as_image, mirror

__all__ = ["EXPLAINED_M", "behind_nearer", "explained_as_image", "explained_by_map", "mirror"]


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
        if explained_kernel(echoes, sources, np.ascontiguousarray(kept[:, :3]), np.ascontiguousarray(kept[:, 3]), tolerances, order)[0]:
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
