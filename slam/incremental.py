"""The two incremental solvers the factor graph can run on, behind one small interface.

`Isam2Solver` is plain iSAM2: every pose stays in the problem, so the cost of a step grows
with the run (every pose sees the same few planes). `FixedLagSolver` is GTSAM's
IncrementalFixedLagSmoother: poses older than the lag are marginalised, while the keys it is
told to keep (the planes) are stamped with the present step at every update and so never fall
behind the window.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray


class IncrementalSolver(Protocol):
    """What the factor graph needs of an incremental solver."""

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keep: Iterable[int], step: int) -> list[int]:
        """Add the step's new factors and values; returns the new factors' indices. `keep`
        are keys that must stay in the problem (with `values`' new keys stamped `step`)."""
        ...

    def remove(self, indices: list[int], keep: Iterable[int], step: int) -> None:
        """Remove factors (those still in the problem)."""
        ...

    def estimate(self) -> gtsam.Values:
        """The whole current estimate (costs time linear in the problem)."""
        ...

    def pose(self, key: int) -> gtsam.Pose3:
        """The current estimate of one pose."""
        ...

    def covariance(self, key: int) -> NDArray[np.float64]:
        """The marginal covariance of one variable, in its tangent space."""
        ...

    def smoothed_since(self, step: int) -> int:
        """The first step whose pose is still being estimated."""
        ...


class Isam2Solver(IncrementalSolver):
    """Plain iSAM2: every pose stays in the problem."""

    def __init__(self, parameters: gtsam.ISAM2Params):
        self._isam = gtsam.ISAM2(parameters)

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keep: Iterable[int], step: int) -> list[int]:
        return [int(i) for i in self._isam.update(graph, values).getNewFactorsIndices()]

    def remove(self, indices: list[int], keep: Iterable[int], step: int) -> None:
        self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), indices)

    def estimate(self) -> gtsam.Values:
        return self._isam.calculateEstimate()

    def pose(self, key: int) -> gtsam.Pose3:
        return self._isam.calculateEstimatePose3(key)

    def covariance(self, key: int) -> NDArray[np.float64]:
        return self._isam.marginalCovariance(key)

    def smoothed_since(self, step: int) -> int:
        return 0


#: The fixed-lag smoother marginalises poses this many at a time. Marginalising the oldest pose
#: makes iSAM2 re-eliminate the chain of poses from it up to the planes (it must be eliminated
#: first), which cost most of a step; new poses are therefore stamped with their step rounded
#: down to a multiple of this, so they leave the window in batches and most steps marginalise
#: nothing (the window holds lag to lag + MARGINALIZE_EVERY steps).
MARGINALIZE_EVERY = 10


class FixedLagSolver(IncrementalSolver):
    """GTSAM's IncrementalFixedLagSmoother: poses older than `lag_steps` are marginalised,
    `marginalize_every` at a time; the keys it is told to keep stay."""

    def __init__(self, parameters: gtsam.ISAM2Params, lag_steps: int, marginalize_every: int = MARGINALIZE_EVERY):
        self._lag = lag_steps
        self._every = marginalize_every
        self._smoother = gtsam.IncrementalFixedLagSmoother(float(lag_steps), parameters)

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keep: Iterable[int], step: int) -> list[int]:
        stamps: dict = {int(key): float(step - step % self._every) for key in values.keys()}
        stamps.update({int(key): float(step) for key in keep})
        self._smoother.update(graph, values, stamps)
        return [int(i) for i in self._smoother.getISAM2Result().getNewFactorsIndices()]

    def remove(self, indices: list[int], keep: Iterable[int], step: int) -> None:
        present = self._smoother.getFactors()
        alive = [i for i in indices if i < present.size() and present.exists(i)]  # not yet marginalised
        stamps: dict = {int(key): float(step) for key in keep}
        self._smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), stamps, alive)

    def estimate(self) -> gtsam.Values:
        return self._smoother.calculateEstimate()

    def pose(self, key: int) -> gtsam.Pose3:
        return self._smoother.calculateEstimatePose3(key)

    def covariance(self, key: int) -> NDArray[np.float64]:
        return self._smoother.marginalCovariance(key)

    def smoothed_since(self, step: int) -> int:
        return max(0, step - self._lag)
