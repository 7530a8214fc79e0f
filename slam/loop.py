"""The online loop: measure, observe, update every backend, plan, move.

`slam` talks to the world through the `World` protocol only, so the same loop runs in the
simulator, on a recorded dataset, or on a robot. The ears (`frontend.observe_recording`) turn
each recording into wall observations; the loop hands them the first backend's map, seen from
its current pose, as the echoes to listen for.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from frontend import ExcitationSignal, WallObservation, observe_recording
from frontend.array import ArrayGeometry
from frontend.settings import FrontendSettings
from slam.association import world_planes
from slam.backends import Backend
from slam.geometry import PlanarMotion, yaw_rotation
from slam.planner import PlannerSettings, plan


class World(Protocol):
    """What the robot can do: record one period per microphone, and drive."""

    def measure(self) -> NDArray[np.float64]:
        """One steady-state period of the microphones' recordings, (M, N) (or the RIRs
        themselves, for the ideal excitation or a recorded dataset)."""
        ...

    def move(self, forward_m: float, turn_rad: float) -> PlanarMotion | None:
        """Turn, then drive; returns what the odometry reports. A replayed dataset ignores the
        command and returns the recorded motion to its next measurement (None after the last)."""
        ...


STAGES = ("simulate", "frontend", "backend", "planner", "step")


@dataclass(frozen=True)
class StepTimings:
    """Per-stage wall-clock times of every step (ms), arrays of one value a step."""

    simulate: NDArray[np.float64]
    frontend: NDArray[np.float64]
    backend: NDArray[np.float64]
    planner: NDArray[np.float64]
    step: NDArray[np.float64]


def expected_planes(backend: Backend) -> NDArray[np.float64] | None:
    """The backend's walls seen from its current pose (robot frame), for the ears to listen for."""
    walls = backend.walls()
    if walls.shape[0] == 0:
        return None
    x, y, z, heading = backend.current_pose()
    normals = walls[:, :3] @ yaw_rotation(heading)  # R^T n, row-wise
    offsets = walls[:, :3] @ np.array([x, y, z]) + walls[:, 3]
    return np.column_stack([normals, offsets])


def heard_walls(observations: Sequence[WallObservation], pose: NDArray[np.float64], confidence: float) -> NDArray[np.float64]:
    """The walls of `observations` with at least `confidence`, in the world frame as seen from
    `pose` (x, y, z, heading): rows (nx, ny, nz, d), normals into the room."""
    wall_points = [-o.offset_m * o.normal for o in observations if o.first_order_confidence >= confidence]
    return world_planes(np.reshape(wall_points, (-1, 3)), yaw_rotation(pose[3]), np.asarray(pose[:3], dtype=np.float64))


def run_online(
    world: World,
    backends: Sequence[Backend],
    steps: int,
    *,
    array: ArrayGeometry,
    excitation: ExcitationSignal,
    frontend: FrontendSettings | None = None,
    planner: PlannerSettings | None = None,
    progress: Callable[[int], None] | None = None,
    steer: bool = True,
) -> StepTimings:
    """Run `steps` moves, measuring before each and once more at the end (steps + 1
    measurements); the first backend's map steers the planner.

    Parameters
    ----------
    world : World
        The simulated room, a replayed dataset, or a robot.
    backends : sequence of Backend
        Every estimator to update; the first one steers and tells the ears what to expect.
    steps : int
        How many moves (the first `planner.start_listens` of them stand still at the start).
    array : ArrayGeometry
        The robot's array, sample rate and speed of sound.
    excitation : (N,) array, Sweep or None
        The played MLS period or sweep (None: the recordings are the RIRs).
    frontend, planner : settings of the ears and of the planner.
    progress : callable, optional
        Called with the step index after every move.
    steer : bool
        Whether the planner steers; a replayed dataset moves as it was recorded.

    Returns
    -------
    StepTimings
        One entry per measurement (the last has no planning or move).
    """
    frontend = frontend or FrontendSettings()
    settings = planner or PlannerSettings()
    times: dict[str, list[float]] = {stage: [] for stage in STAGES}
    odometry: PlanarMotion | None = None
    command: tuple[float, float] | None = None
    for step in range(steps + 1):
        began = time.perf_counter()
        recording = world.measure()
        measured = time.perf_counter()
        observations = observe_recording(
            recording, excitation, array=array, settings=frontend, expected_planes=expected_planes(backends[0])
        )
        observed = time.perf_counter()
        for backend in backends:
            backend.update(odometry, observations)
        updated = planned = moved = time.perf_counter()
        if step < steps:
            # a move the odometry says fell well short ran into something the map does not hold
            blocked = command is not None and odometry is not None and command[0] > 0 and odometry.distance_m < 0.5 * command[0]
            if steer and step >= settings.start_listens:
                pose = backends[0].current_pose()
                command = plan(pose, backends[0].walls(), settings, blocked=blocked, extents=backends[0].wall_extents(),
                               heard=heard_walls(observations, pose, settings.heard_confidence))
            else:  # listening at the start pose, or a replay (whose moves are recorded)
                command = (0.0, 0.0)
            planned = time.perf_counter()
            odometry = world.move(*command)
            moved = time.perf_counter()
        times["simulate"].append(1e3 * ((measured - began) + (moved - planned)))
        times["frontend"].append(1e3 * (observed - measured))
        times["backend"].append(1e3 * (updated - observed))
        times["planner"].append(1e3 * (planned - updated))
        times["step"].append(1e3 * (moved - began))
        if progress is not None and step < steps:
            progress(step)
    return StepTimings(**{stage: np.array(values) for stage, values in times.items()})
