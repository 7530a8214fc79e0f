"""Wall planes from virtual sources (thesis section 3.2.3).

A first-order image source is the loudspeaker mirrored in the wall, so the wall is the
perpendicular bisector of the loudspeaker and the virtual source. The thesis puts the
loudspeaker at the array's centre instead, which makes the wall half-way to the virtual
source (d_r = d_v / 2). Planes follow DESIGN.md: n . p + d = 0, |n| = 1, n pointing from the
wall towards the robot, so d is the distance from the robot frame's origin to the wall.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wall_thesis(virtual_source: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(normals (G, 3), offsets (G,)) with the co-located approximation d_r = d_v / 2."""
    v = np.atleast_2d(np.asarray(virtual_source, dtype=np.float64))
    distance = np.linalg.norm(v, axis=1)
    return -v / distance[:, None], distance / 2.0


def wall_bisector(virtual_source: ArrayLike, source: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(normals (G, 3), offsets (G,)): the exact perpendicular bisector of source and image."""
    v = np.atleast_2d(np.asarray(virtual_source, dtype=np.float64))
    s = np.asarray(source, dtype=np.float64)
    towards_robot = s[None, :] - v
    normal = towards_robot / np.linalg.norm(towards_robot, axis=1, keepdims=True)
    midpoint = 0.5 * (s[None, :] + v)
    return normal, -np.sum(normal * midpoint, axis=1)


def wall_points(normals: NDArray[np.float64], offsets: NDArray[np.float64]) -> NDArray[np.float64]:
    """The point of each plane nearest the frame's origin: -d n (the thesis's map point)."""
    return -offsets[:, None] * normals


def wall_point_jacobian(virtual_source: NDArray[np.float64], source: NDArray[np.float64]) -> NDArray[np.float64]:
    """d(wall point)/d(virtual source) of the exact bisector, (G, 3, 3), in closed form.

    With u = s - v and q = (|s|^2 - |v|^2) / 2 the wall point is p = q u / |u|^2, so
    dp/dv = -(u v^T + q I) / |u|^2 + 2 q u u^T / |u|^4.
    """
    v = np.atleast_2d(np.asarray(virtual_source, dtype=np.float64))
    s = np.asarray(source, dtype=np.float64)
    u = s[None, :] - v
    q = 0.5 * (s @ s - np.sum(v * v, axis=1))
    length2 = np.sum(u * u, axis=1)
    outer_uv = u[:, :, None] * v[:, None, :]
    outer_uu = u[:, :, None] * u[:, None, :]
    identity = np.eye(3)[None, :, :]
    return -(outer_uv + q[:, None, None] * identity) / length2[:, None, None] + 2.0 * q[:, None, None] * outer_uu / length2[:, None, None] ** 2
