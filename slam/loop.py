"""The online loop: measure, observe, update every backend, plan, move.

`slam` talks to the world through the `World` protocol only, so the same loop runs in the
simulator, on a recorded dataset, or on a robot.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from frontend import deconvolve, observe_walls
from frontend.array import ArrayGeometry
from frontend.observe import RESPONSE_SAMPLES, WallObservation
from slam.planner import PlannerSettings, plan


class World(Protocol):
    """What the robot can do: record one period per microphone, and drive."""

    def measure(self) -> NDArray[np.float64]:
        """One steady-state period of the four microphones' recordings, (4, N)."""

    def move(self, forward_m: float, turn_rad: float) -> tuple[float, float]:
        """Turn, then drive; returns what the odometry reports, (forward_m, turn_rad)."""


class Backend(Protocol):
    name: str

    @property
    def accepted(self) -> list[tuple[int, NDArray[np.float64]]]:
        """Every observation the backend put on its map: (pose index, wall point, robot frame)."""
        ...

    def update(self, odometry: tuple[float, float] | None, observations: list[WallObservation]) -> None: ...

    def poses(self) -> NDArray[np.float64]: ...

    def current_pose(self) -> NDArray[np.float64]: ...

    def walls(self) -> NDArray[np.float64]: ...


@dataclass
class StepTimings:
    """Per-stage wall-clock times of every step (ms)."""

    frontend: list[float] = field(default_factory=list)
    backend: list[float] = field(default_factory=list)
    planner: list[float] = field(default_factory=list)
    simulate: list[float] = field(default_factory=list)
    step: list[float] = field(default_factory=list)


def _expected_planes(backend: Backend) -> NDArray[np.float64] | None:
    """The backend's walls seen from its current pose (robot frame), for the ears to listen for."""
    walls = backend.walls()
    if walls.shape[0] == 0:
        return None
    x, y, z, heading = backend.current_pose()
    c, s = np.cos(heading), np.sin(heading)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    normals = walls[:, :3] @ rotation  # R^T n, row-wise
    offsets = walls[:, :3] @ np.array([x, y, z]) + walls[:, 3]
    return np.column_stack([normals, offsets])


def run_online(
    world: World,
    backends: Sequence[Backend],
    steps: int,
    *,
    array: ArrayGeometry,
    excitation: NDArray[np.float64] | None,
    frontend_method: str = "default",
    planner: PlannerSettings | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[list[WallObservation]], StepTimings]:
    """Run `steps` steps; the first backend's map steers the planner."""
    settings = planner or PlannerSettings()
    timings = StepTimings()
    observations_per_step = []
    odometry = None
    command: tuple[float, float] | None = None
    for step in range(steps):
        began = time.perf_counter()
        recording = world.measure()
        measured = time.perf_counter()
        if excitation is None:
            rirs = recording
        else:
            rirs = deconvolve(recording, excitation, rir_samples=min(RESPONSE_SAMPLES, excitation.size))
        expected = _expected_planes(backends[0]) if frontend_method == "default" else None
        observations = observe_walls(
            rirs, array.fs, array=array, c=array.c, method=frontend_method, expected_planes=expected
        )
        observed = time.perf_counter()
        for backend in backends:
            backend.update(odometry, observations)
        updated = time.perf_counter()
        # a move the odometry says fell well short ran into something the map does not hold
        blocked = command is not None and odometry is not None and command[0] > 0 and odometry[0] < 0.5 * command[0]
        command = plan(backends[0].current_pose(), backends[0].walls(), settings, blocked=blocked)
        planned = time.perf_counter()
        odometry = world.move(*command)
        moved = time.perf_counter()
        observations_per_step.append(observations)
        timings.simulate.append(1e3 * ((measured - began) + (moved - planned)))
        timings.frontend.append(1e3 * (observed - measured))
        timings.backend.append(1e3 * (updated - observed))
        timings.planner.append(1e3 * (planned - updated))
        timings.step.append(1e3 * (moved - began))
        if progress is not None:
            progress(step)
    # the last move's odometry is applied so every backend ends at the robot's final pose
    for backend in backends:
        backend.update(odometry, [])
    return observations_per_step, timings
