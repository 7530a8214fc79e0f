"""Image sources of a shoebox room, indexed as in McGovern's rir.m (thesis appendix A.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError
from sim.room import ShoeboxRoom
from sim.validation import finite_vector


@dataclass(frozen=True, eq=False)
class ImageSources:
    """Every image source of one real source, for simulation and for scoring.

    Attributes
    ----------
    positions : (K, 3) array
        Image-source positions in the world frame (m), float64.
    reflections : (K, 6) int array
        How often each path reflects off each wall (WALL_NAMES order).
    gains : (K,) array
        Product of the reflection coefficients met along the path.
    """

    positions: NDArray[np.float64]
    reflections: NDArray[np.int64]
    gains: NDArray[np.float64]

    @property
    def orders(self) -> NDArray[np.int64]:
        """Number of reflections of each path (0 for the direct sound)."""
        return self.reflections.sum(axis=1)

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def distances_to(self, points: ArrayLike) -> NDArray[np.float64]:
        """Path length (m) from every image to every point, shape (P, K) for P points."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        return np.linalg.norm(pts[:, None, :] - self.positions[None, :, :], axis=-1)


def image_sources(room: ShoeboxRoom, source: ArrayLike, n: int) -> ImageSources:
    """The (2n+1)^3 image sources of `source`, one per index triple in [-n, n]^3.

    McGovern's indexing (rir.m, eqs. 2-4 of his note): along each axis the image index q
    places the image at (-1)^q s + (q + 1/2 - (-1)^q / 2) L. An image of index q reflected
    |q| times: |ceil(q/2)| times off the high wall and the rest off the low wall.

    Parameters
    ----------
    room : ShoeboxRoom
    source : (3,) array
        Real source position in the world frame (m); must lie inside the room.
    n : int
        Image index range; n = 0 gives the direct path only.
    """
    src = finite_vector(source, 3, "source position")
    if not room.contains(src):
        raise SimulationError(f"the source {src.tolist()} lies outside the room {room.dimensions.tolist()}")
    if int(n) != n or n < 0:
        raise SimulationError(f"the image index range n must be a whole number >= 0, got {n}")
    q = np.arange(-int(n), int(n) + 1)
    sign = np.where(q % 2 == 0, 1.0, -1.0)
    offset = q + 0.5 - 0.5 * sign  # q for even q, q + 1 for odd q
    axis_coords = sign[None, :] * src[:, None] + offset[None, :] * room.dimensions[:, None]  # (3, 2n+1)
    high = np.abs(np.ceil(q / 2.0)).astype(np.int64)
    low = np.abs(q) - high

    qx, qy, qz = np.meshgrid(np.arange(q.size), np.arange(q.size), np.arange(q.size), indexing="ij")
    index = np.stack([qx.ravel(), qy.ravel(), qz.ravel()], axis=1)  # (K, 3) into q
    positions = np.stack([axis_coords[axis, index[:, axis]] for axis in range(3)], axis=1)
    reflections = np.empty((index.shape[0], 6), dtype=np.int64)
    for axis in range(3):
        reflections[:, 2 * axis] = low[index[:, axis]]
        reflections[:, 2 * axis + 1] = high[index[:, axis]]
    gains = np.prod(room.reflection[None, :] ** reflections, axis=1)
    return ImageSources(positions=positions, reflections=reflections, gains=gains)
