"""EKF-SLAM baseline on filterpy's ExtendedKalmanFilter: planar pose and vertical walls.

State: robot x, y, heading, then (alpha, d) per wall, the wall being cos(alpha) x +
sin(alpha) y + d = 0 with its normal into the room. The floor and ceiling are not in the
state (the robot keeps its height). As in the factor graph, a wall is added once
CONFIRMATIONS consistent sightings from different poses agree on it and none of them is a
higher-order image of walls already known, and a wall most of whose recent echoes turn out
to be such images is taken out of the state again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numba import njit
from numpy.typing import NDArray

from frontend.array import DEFAULT_ARRAY
from frontend.observe import WallObservation
from slam.association import (
    CONFIRMATIONS,
    EXPLAINED_M,
    GATE_CHI2,
    MIN_BASELINE_M,
    RETIRE_FRACTION,
    RETIRE_SAMPLE,
    behind_nearer,
    explained_as_image,
)

VERTICAL_LIMIT = 0.05  # walls only: their normals lie within 3 degrees of horizontal
MIN_CONFIDENCE = 0.5
MEASUREMENT_FLOOR = np.array([1e-3, 1e-3])  # rad, m
TENTATIVE_GATE = np.array([0.05, 0.1])  # rad, m: sightings of one new wall agree this well
#: Every this many steps, walls whose latest echoes are mostly higher-order images of the
#: other walls leave the state (RETIRE_SAMPLE, RETIRE_FRACTION).
RETIRE_STEPS = 10


@dataclass(frozen=True, eq=False)
class _Echo:
    """Where an echo's image source and the loudspeaker were (world frame), how sure."""

    image: NDArray[np.float64]
    source: NDArray[np.float64]
    tolerance_m: float


@dataclass(eq=False)
class _Sighting:
    step: int
    world: NDArray[np.float64]  # (alpha, d) of the wall in the world
    position: NDArray[np.float64]  # where the robot was (x, y)
    echo: _Echo


@njit(cache=True)
def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def measurement(observation: WallObservation) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(alpha_r, d_r) of a wall in the robot frame and its 2 x 2 covariance, the frontend's
    wall-point covariance carried through the Jacobian of alpha = atan2(-y, -x), d = |(x, y)|:
    d alpha = (-y dx + x dy) / r^2, dd = (x dx + y dy) / r."""
    x, y, _ = observation.wall_point
    r2 = x * x + y * y
    r = np.sqrt(r2)
    jacobian = np.array([[-y / r2, x / r2, 0.0], [x / r, y / r, 0.0]])
    z = np.array([np.arctan2(-y, -x), r])
    return z, jacobian @ observation.covariance @ jacobian.T + np.diag(MEASUREMENT_FLOOR**2)


@njit(cache=True)
def _gate_walls(x, p, z, covariance):
    """Each wall's Jacobian touches only x, y, heading and its own (alpha, d), so
    S = H P H^T + R is formed from those five rows and columns of P; S is 2 x 2."""
    walls = (x.size - 3) // 2
    d2 = np.empty(walls)
    index, h = np.empty(5, dtype=np.int64), np.zeros((2, 5))
    index[0], index[1], index[2] = 0, 1, 2
    for w in range(walls):
        alpha, d = x[3 + 2 * w], x[4 + 2 * w]
        c, s = np.cos(alpha), np.sin(alpha)
        u = _wrap(z[0] - _wrap(alpha - x[2]))
        v = z[1] - (c * x[0] + s * x[1] + d)
        index[3], index[4] = 3 + 2 * w, 4 + 2 * w
        h[0, 2], h[0, 3] = -1.0, 1.0
        h[1, 0], h[1, 1], h[1, 3], h[1, 4] = c, s, -s * x[0] + c * x[1], 1.0
        total = covariance.copy()
        for r in range(2):
            for q in range(2):
                for i in range(5):
                    for j in range(5):
                        total[r, q] += h[r, i] * p[index[i], index[j]] * h[q, j]
        a, b, e = total[0, 0], total[0, 1], total[1, 1]
        d2[w] = (e * u * u - 2.0 * b * u * v + a * v * v) / (a * e - b * b)
    return d2


class _PlanarEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear motion: turn, then drive along the new heading."""

    def predict_x(self, u=0):
        forward, turn = u
        heading = self.x[2, 0] + turn
        self.x[0, 0] += forward * np.cos(heading)
        self.x[1, 0] += forward * np.sin(heading)
        self.x[2, 0] = _wrap(heading)


class EkfBackend:
    name = "ekf"

    def __init__(self, start: tuple[float, float, float, float], odometry_noise: tuple[float, float] = (0.0, 0.0)):
        self._z = start[2]
        self._noise = odometry_noise
        self._filter = _PlanarEKF(dim_x=3, dim_z=2)
        self._filter.x = np.array([[start[0]], [start[1]], [start[3]]])
        self._filter.P = np.eye(3) * 1e-12
        self._poses = [self._pose()]
        self._tentative: list[list[_Sighting]] = []
        # per wall in the state: the observations that updated it (map points) and their echoes
        self._accepted: list[list[tuple[int, NDArray[np.float64]]]] = []
        self._echoes: list[list[_Echo]] = []

    @property
    def accepted(self) -> list[tuple[int, NDArray[np.float64]]]:
        """Every observation that updated a wall still in the state: (pose index, wall point
        in the robot frame), in order of the poses."""
        return sorted((entry for entries in self._accepted for entry in entries), key=lambda entry: entry[0])

    def _pose(self) -> NDArray[np.float64]:
        x = self._filter.x[:, 0]
        return np.array([x[0], x[1], self._z, x[2]])

    def update(self, odometry: tuple[float, float] | None, observations: list[WallObservation]) -> None:
        if odometry is not None:
            self._predict(*odometry)
        step = len(self._poses) - 1 + (odometry is not None)
        for observation in observations:
            if observation.first_order_confidence < MIN_CONFIDENCE or abs(observation.normal[2]) > VERTICAL_LIMIT:
                continue
            z, covariance = measurement(observation)
            echo = self._echo(observation)
            d2 = self._mahalanobis2(z, covariance)
            best = int(np.argmin(d2)) if d2.size and d2.min() < GATE_CHI2 else None
            if best is None:
                if not self._explained([echo], self._world_wall(z)) and not self._duplicate(z):
                    self._add_sighting(step, z, covariance, echo)
                continue
            self._update(best, z, covariance)
            self._accepted[best].append((step, observation.wall_point))
            self._echoes[best] = self._echoes[best][-(RETIRE_SAMPLE - 1) :] + [echo]
        if step % RETIRE_STEPS == 0:
            self._retire_phantoms()
        if odometry is not None:
            self._poses.append(self._pose())
        else:
            self._poses[-1] = self._pose()

    def _predict(self, forward: float, turn: float) -> None:
        translation_fraction, heading_deg_per_m = self._noise
        heading = self._filter.x[2, 0] + turn
        n = self._filter.dim_x
        jacobian = np.eye(n)
        jacobian[0, 2] = -forward * np.sin(heading)
        jacobian[1, 2] = forward * np.cos(heading)
        along = max(translation_fraction * abs(forward), 1e-4)
        yaw = max(np.deg2rad(heading_deg_per_m) * abs(forward), 1e-5)
        c, s = np.cos(heading), np.sin(heading)
        noise = np.zeros((n, n))
        noise[:2, :2] = along**2 * np.outer([c, s], [c, s]) + (forward * yaw / 2) ** 2 * np.outer([-s, c], [-s, c]) + np.eye(2) * 1e-10
        noise[2, 2] = yaw**2
        self._filter.F, self._filter.Q = jacobian, noise
        self._filter.predict(u=(forward, turn))

    def _h(self, wall: int):
        def hx(x):
            alpha, d = x[3 + 2 * wall, 0], x[4 + 2 * wall, 0]
            return np.array([[_wrap(alpha - x[2, 0])], [np.cos(alpha) * x[0, 0] + np.sin(alpha) * x[1, 0] + d]])

        def jacobian(x):
            alpha = x[3 + 2 * wall, 0]
            h = np.zeros((2, self._filter.dim_x))
            h[0, 2], h[0, 3 + 2 * wall] = -1.0, 1.0
            h[1, 0], h[1, 1] = np.cos(alpha), np.sin(alpha)
            h[1, 3 + 2 * wall] = -np.sin(alpha) * x[0, 0] + np.cos(alpha) * x[1, 0]
            h[1, 4 + 2 * wall] = 1.0
            return h

        return hx, jacobian

    def _mahalanobis2(self, z, covariance) -> NDArray[np.float64]:
        """Squared Mahalanobis distance of the measurement z from every wall in the state,
        the same innovation and Jacobian as `_h`, all walls at once."""
        return _gate_walls(self._filter.x[:, 0].copy(), self._filter.P, np.asarray(z, dtype=np.float64), np.asarray(covariance, dtype=np.float64))

    def _update(self, wall: int, z, covariance) -> None:
        hx, jacobian = self._h(wall)

        def residual(a, b):
            difference = a - b
            difference[0] = _wrap(difference[0])
            return difference

        self._filter.update(z[:, None], jacobian, hx, R=covariance, residual=residual)

    def _world(self, point: NDArray[np.float64]) -> NDArray[np.float64]:
        x, y, heading = self._filter.x[:3, 0]
        c, s = np.cos(heading), np.sin(heading)
        return np.array([x + c * point[0] - s * point[1], y + s * point[0] + c * point[1], self._z + point[2]])

    def _echo(self, observation: WallObservation) -> _Echo:
        tolerance = max(EXPLAINED_M, 6.0 * float(np.sqrt(np.trace(observation.covariance))))
        return _Echo(self._world(observation.virtual_source), self._world(DEFAULT_ARRAY.source), tolerance)

    def _world_wall(self, z) -> NDArray[np.float64]:
        """(alpha, d) of a wall seen as z = (alpha_r, d_r), in the world."""
        x, y, heading = self._filter.x[:3, 0]
        alpha = _wrap(z[0] + heading)
        return np.array([alpha, z[1] - np.cos(alpha) * x - np.sin(alpha) * y])

    def _explained(self, echoes: list[_Echo], wall: NDArray[np.float64], planes: NDArray[np.float64] | None = None) -> int:
        """How many of the echoes are second- or third-order images of walls (by default those
        in the state), not the wall `wall` (alpha, d) they seem to come from."""
        planes = self.walls() if planes is None else planes
        own = np.array([np.cos(wall[0]), np.sin(wall[0]), 0.0, wall[1]])
        planes = planes[~behind_nearer(planes, self._pose()[:3], own)]
        images, sources = np.array([e.image for e in echoes]), np.array([e.source for e in echoes])
        tolerances = np.array([e.tolerance_m for e in echoes])
        return int(np.count_nonzero(explained_as_image(images, sources, planes, tolerances, max_order=3)))

    def _retire_phantoms(self) -> None:
        """Walls behind a nearer one first: they explain nothing (see `behind_nearer`)."""
        order = np.argsort(~behind_nearer(self.walls(), self._pose()[:3]), kind="stable")
        for echoes in [self._echoes[i] for i in order]:
            wall = next(i for i, held in enumerate(self._echoes) if held is echoes)  # as others go
            others = np.delete(self.walls(), wall, axis=0)
            own = self._filter.x[3 + 2 * wall : 5 + 2 * wall, 0]
            if echoes and self._explained(echoes, own, others) >= RETIRE_FRACTION * len(echoes):
                self._remove(wall)

    def _remove(self, wall: int) -> None:
        """Take a wall out of the state (marginalising a landmark in an EKF drops its rows)."""
        f = self._filter
        keep = np.delete(np.arange(f.dim_x), [3 + 2 * wall, 4 + 2 * wall])
        f.x, f.P, f.dim_x = f.x[keep], f.P[np.ix_(keep, keep)], keep.size
        f._I = np.eye(keep.size)
        f.F, f.Q = np.eye(keep.size), np.zeros((keep.size, keep.size))
        del self._accepted[wall], self._echoes[wall]

    def _duplicate(self, z) -> bool:
        """Whether a wall in the state is already this near (it only missed the gate)."""
        x, y, heading = self._filter.x[:3, 0]
        alpha = _wrap(z[0] + heading)
        d = z[1] - np.cos(alpha) * x - np.sin(alpha) * y
        walls = self._filter.x[3:, 0].reshape(-1, 2)
        return bool(np.any((np.abs(_wrap(walls[:, 0] - alpha)) < TENTATIVE_GATE[0]) & (np.abs(walls[:, 1] - d) < 2 * TENTATIVE_GATE[1])))

    def _add_sighting(self, step: int, z, covariance, echo: _Echo) -> None:
        world = self._world_wall(z)
        sighting = _Sighting(step, world, self._filter.x[:2, 0].copy(), echo)
        for sightings in self._tentative:
            first = sightings[0].world
            if abs(_wrap(first[0] - world[0])) < TENTATIVE_GATE[0] and abs(first[1] - world[1]) < TENTATIVE_GATE[1]:
                sightings.append(sighting)
                spread = {tuple(np.round(s.position / MIN_BASELINE_M)) for s in sightings}
                if len(spread) >= CONFIRMATIONS:
                    self._tentative = [t for t in self._tentative if t is not sightings]
                    # a phantom after all if walls known since explain most of its echoes
                    mean = np.mean([s.world for s in sightings], axis=0)
                    if self._explained([s.echo for s in sightings], mean) < RETIRE_FRACTION * len(sightings):
                        self._augment(mean, covariance)
                        self._accepted.append([])
                        self._echoes.append([s.echo for s in sightings])
                return
        self._tentative.append([sighting])

    def _augment(self, world: NDArray[np.float64], covariance) -> None:
        f = self._filter
        n = f.dim_x
        x = np.vstack([f.x, world[:, None]])
        p = np.zeros((n + 2, n + 2))
        p[:n, :n] = f.P
        p[n:, n:] = covariance + np.diag([1e-4, 1e-2])
        f.x, f.P, f.dim_x = x, p, n + 2
        f._I = np.eye(n + 2)
        f.F, f.Q = np.eye(n + 2), np.zeros((n + 2, n + 2))

    def poses(self) -> NDArray[np.float64]:
        return np.array(self._poses)

    def current_pose(self) -> NDArray[np.float64]:
        return self._pose()

    def walls(self) -> NDArray[np.float64]:
        x = self._filter.x[3:, 0].reshape(-1, 2)
        return np.column_stack([np.cos(x[:, 0]), np.sin(x[:, 0]), np.zeros(len(x)), x[:, 1]])
