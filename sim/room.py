"""Shoebox rooms: dimensions, per-wall reflection coefficients and the true wall planes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError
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
