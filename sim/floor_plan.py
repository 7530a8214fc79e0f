"""Floor plans: simple polygons, their walls as segments, and distances to them.

A room's walls are the edges of its floor plan, extruded from the floor (z = 0) to the
ceiling. Vertices run counter-clockwise (the room on the left of every edge), so each wall's
inward normal is the edge direction turned left. The polygon must be simple; it may be
non-convex (an L-shaped room).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError


def checked_polygon(vertices: ArrayLike) -> NDArray[np.float64]:
    """The floor plan (V, 2), refused with one line unless it is a simple polygon of at least
    three vertices listed counter-clockwise."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise SimulationError(f"a room polygon needs at least three vertices x,y; got {v.reshape(-1, 2).shape[0] if v.size % 2 == 0 else v.size / 2:g}")
    if not np.all(np.isfinite(v)):
        raise SimulationError("the room polygon contains NaN or inf")
    edges = np.roll(v, -1, axis=0) - v
    if np.any(np.linalg.norm(edges, axis=1) < 1e-9):
        raise SimulationError("the room polygon repeats a vertex: every wall needs a length")
    area = signed_area(v)
    if abs(area) < 1e-9:
        raise SimulationError("the room polygon has no area")
    if _self_intersects(v):
        raise SimulationError("the room polygon is not simple: two of its walls cross")
    if area < 0:
        raise SimulationError("the room polygon's vertices run clockwise: list them counter-clockwise "
                              "(the room on the left of each wall), i.e. in the reverse order")
    return v


def signed_area(vertices: NDArray[np.float64]) -> float:
    """Shoelace area: positive for counter-clockwise vertices."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _self_intersects(v: NDArray[np.float64]) -> bool:
    n = v.shape[0]
    segments = [(v[i], v[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbours share a vertex
            if _segments_cross(*segments[i], *segments[j]):
                return True
    return False


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return (o1 * o2 <= 0) and (o3 * o4 <= 0)


def wall_segments(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each wall from vertex i to vertex i + 1, (V, 2, 2)."""
    return np.stack([vertices, np.roll(vertices, -1, axis=0)], axis=1)


def wall_planes(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each wall's plane (V, 4), n . p + d = 0, n horizontal and pointing into the room."""
    start, end = vertices, np.roll(vertices, -1, axis=0)
    direction = (end - start) / np.linalg.norm(end - start, axis=1, keepdims=True)
    normal = np.column_stack([-direction[:, 1], direction[:, 0]])  # left of the edge
    return np.column_stack([normal, np.zeros(len(vertices)), -np.sum(normal * start, axis=1)])


def segment_distances(points: ArrayLike, segments: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance from every point (P, 2) to every segment (W, 2, 2), (P, W)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, None, :]
    a, b = segments[None, :, 0, :], segments[None, :, 1, :]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def inside_polygon(points: ArrayLike, vertices: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether each point (P, 2) lies inside the polygon (even-odd rule)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    x, y = p[:, 0:1], p[:, 1:2]
    x1, y1 = vertices[None, :, 0], vertices[None, :, 1]
    x2, y2 = np.roll(vertices, -1, axis=0)[None, :, 0], np.roll(vertices, -1, axis=0)[None, :, 1]
    straddles = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return np.sum(straddles & (x < crossing), axis=1) % 2 == 1


def free_distance(segments: NDArray[np.float64], start: NDArray[np.float64], direction: NDArray[np.float64],
                  clearance: float) -> float:
    """How far a point can go from `start` along the unit `direction` before it comes within
    `clearance` of a wall segment (a disc of that radius sweeping the floor), exactly: the
    first contact with a wall's face or with one of its ends."""
    best = np.inf
    for a, b in segments:
        edge = b - a
        length = float(np.linalg.norm(edge))
        tangent = edge / length
        normal = np.array([-tangent[1], tangent[0]])  # into the room
        approach = float(normal @ direction)
        if approach < -1e-12:  # moving towards the wall's face
            t = (float(normal @ (start - a)) - clearance) / -approach
            along = float(tangent @ (start + t * direction - a))
            if t >= -1e-12 and 0.0 <= along <= length:
                best = min(best, max(t, 0.0))
        for corner in (a, b):  # the ends: |start + t d - corner| = clearance
            offset = start - corner
            half_b = float(offset @ direction)
            c = float(offset @ offset) - clearance**2
            discriminant = half_b**2 - c
            if discriminant >= 0:
                t = -half_b - np.sqrt(discriminant)
                if t >= -1e-12 and half_b < 0:
                    best = min(best, max(t, 0.0))
    return float(best)
