"""Rooms: shoeboxes (the built-in engine's), and floor plans extruded to a height (any simple
polygon, for pyroomacoustics). Both give their true planes, their floor plan, and the
geometry the robot's body and the scores need (fits, free distance, distances to surfaces)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError
from sim.floor_plan import checked_polygon, free_distance, inside_polygon, segment_distances, wall_planes, wall_segments
from sim.validation import finite_vector

#: Wall order used everywhere in `sim`: the low and high wall of each axis (as pyroomacoustics).
WALL_NAMES = ("west", "east", "south", "north", "floor", "ceiling")
DEFAULT_REFLECTION = 0.2


@dataclass(frozen=True, eq=False)
class ShoeboxRoom:
    """A box [0, L] x [0, W] x [0, H] with the origin at a corner and z up.

    Attributes
    ----------
    dimensions : (3,) array
        L, W, H (m).
    reflection : (6,) array
        Pressure reflection coefficient of each wall, in WALL_NAMES order, each in (-1, 1).
    """

    dimensions: NDArray[np.float64]
    reflection: NDArray[np.float64]

    def __init__(self, dimensions: ArrayLike, reflection: ArrayLike | float = DEFAULT_REFLECTION):
        dims = finite_vector(dimensions, 3, "room dimensions")
        if np.any(dims <= 0):
            raise SimulationError(f"room dimensions must be positive, got {dims.tolist()}")
        if np.ndim(reflection) == 0:
            coeffs = np.full(6, float(reflection))  # type: ignore[arg-type]
        else:
            coeffs = finite_vector(reflection, 6, "reflection coefficients")
        if not np.all(np.isfinite(coeffs)) or np.any(np.abs(coeffs) >= 1):
            raise SimulationError(
                f"reflection coefficients must lie in (-1, 1), got {coeffs.tolist()}"
            )
        dims.setflags(write=False)
        coeffs.setflags(write=False)
        object.__setattr__(self, "dimensions", dims)
        object.__setattr__(self, "reflection", coeffs)

    @property
    def planes(self) -> NDArray[np.float64]:
        """The six walls as rows (nx, ny, nz, d) with n . p + d = 0 and n pointing inwards."""
        planes = np.zeros((6, 4))
        for axis in range(3):
            planes[2 * axis, axis] = 1.0  # low wall: x_axis = 0
            planes[2 * axis + 1, axis] = -1.0  # high wall: -x_axis + L = 0
            planes[2 * axis + 1, 3] = self.dimensions[axis]
        return planes

    def contains(self, point: ArrayLike, margin: float = 0.0) -> bool:
        """Whether `point` lies inside the room at least `margin` metres from every wall."""
        p = np.asarray(point, dtype=np.float64)
        return bool(np.all(p >= margin) and np.all(p <= self.dimensions - margin))

    def distances_to_walls(self, point: ArrayLike) -> NDArray[np.float64]:
        """Signed distance (m) from `point` to each wall, positive inside the room."""
        p = finite_vector(point, 3, "point")
        return self.planes[:, :3] @ p + self.planes[:, 3]

    @property
    def floor_plan(self) -> NDArray[np.float64]:
        """The floor's corners counter-clockwise from the origin, (4, 2)."""
        length, width = self.dimensions[:2]
        return np.array([[0.0, 0.0], [length, 0.0], [length, width], [0.0, width]])

    @property
    def height(self) -> float:
        """H (m)."""
        return float(self.dimensions[2])

    def fits(self, xy: NDArray[np.float64], radius: float) -> bool:
        """Whether a disc of `radius` at `xy` lies inside the floor plan."""
        return bool(np.all(xy >= radius) and np.all(xy <= self.dimensions[:2] - radius))

    def free_distance(self, start_xy: NDArray[np.float64], direction: NDArray[np.float64], clearance: float) -> float:
        """How far a point can go from `start_xy` along the unit `direction` before it comes
        within `clearance` of a wall."""
        low, high = clearance, self.dimensions[:2] - clearance
        limits = []
        for axis in range(2):
            if direction[axis] > 1e-12:
                limits.append((high[axis] - start_xy[axis]) / direction[axis])
            elif direction[axis] < -1e-12:
                limits.append((low - start_xy[axis]) / direction[axis])
        return max(0.0, min(limits, default=np.inf))

    def surface_distances(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each point's distance (m) to the nearest wall, floor or ceiling (for a box, the
        nearest of its six planes, as the thesis scores)."""
        return np.min(np.abs(points @ self.planes[:, :3].T + self.planes[:, 3]), axis=1)


@dataclass(frozen=True, eq=False)
class PolygonRoom:
    """A floor plan (any simple polygon, counter-clockwise) extruded from z = 0 to `height`.

    Attributes
    ----------
    floor_plan : (V, 2) array
        The corners (m); wall i runs from corner i to corner i + 1.
    height : float
        Floor to ceiling (m).
    reflection : float
        Pressure reflection coefficient of every surface, in (-1, 1).
    """

    floor_plan: NDArray[np.float64]
    height: float
    reflection: float = DEFAULT_REFLECTION

    def __init__(self, floor_plan: ArrayLike, height: float, reflection: float = DEFAULT_REFLECTION):
        corners = checked_polygon(floor_plan)
        if not (np.isfinite(height) and height > 0):
            raise SimulationError(f"the room height must be positive, got {height}")
        if not abs(reflection) < 1:
            raise SimulationError(f"the reflection coefficient must lie in (-1, 1), got {reflection}")
        corners.setflags(write=False)
        object.__setattr__(self, "floor_plan", corners)
        object.__setattr__(self, "height", float(height))
        object.__setattr__(self, "reflection", float(reflection))

    @property
    def planes(self) -> NDArray[np.float64]:
        """The walls in floor-plan order, then the floor and the ceiling, rows (nx, ny, nz, d),
        normals into the room."""
        return np.vstack([wall_planes(self.floor_plan), [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, -1.0, self.height]])

    @property
    def segments(self) -> NDArray[np.float64]:
        """The walls seen from above, (V, 2, 2)."""
        return wall_segments(self.floor_plan)

    def contains(self, point: ArrayLike, margin: float = 0.0) -> bool:
        """Whether `point` lies inside the room at least `margin` metres from every surface."""
        p = finite_vector(point, 3, "point")
        return bool(margin <= p[2] <= self.height - margin and self.fits(p[:2], margin))

    def fits(self, xy: NDArray[np.float64], radius: float) -> bool:
        """Whether a disc of `radius` at `xy` lies inside the floor plan."""
        return bool(inside_polygon(xy, self.floor_plan)[0] and np.min(segment_distances(xy, self.segments)) >= radius)

    def free_distance(self, start_xy: NDArray[np.float64], direction: NDArray[np.float64], clearance: float) -> float:
        """How far a point can go from `start_xy` along the unit `direction` before it comes
        within `clearance` of a wall (its face or its end)."""
        return max(0.0, free_distance(self.segments, np.asarray(start_xy, dtype=np.float64), direction, clearance))

    def surface_distances(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each point's distance (m) to the nearest surface, walls as finite rectangles (a
        wall's plane also runs through the room where the floor plan is not convex)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not p.size:
            return np.zeros(0)
        beyond = np.maximum(np.maximum(-p[:, 2], p[:, 2] - self.height), 0.0)
        to_walls = np.hypot(segment_distances(p[:, :2], self.segments), beyond[:, None])
        outside = np.where(inside_polygon(p[:, :2], self.floor_plan), 0.0, np.min(to_walls, axis=1))
        floor = np.hypot(np.abs(p[:, 2]), outside)
        ceiling = np.hypot(np.abs(self.height - p[:, 2]), outside)
        return np.min(np.column_stack([to_walls, floor, ceiling]), axis=1)


#: Either kind of room.
Room = ShoeboxRoom | PolygonRoom
