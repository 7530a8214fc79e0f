"""The result of a run: one frozen object with its statistics, arrays and trajectories.

`report()` is its serialisation, the report.json of DESIGN.md (schema 1). The model is evo's
`main_ape.ape(...) -> Result`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.map_export import WallPatch, point_map_planes, wall_patches
from evaluation.scoring import BackendScores, place_points, timing_summary
from evaluation.settings import Settings, to_dict
from sim.room import Room
from slam.loop import StepTimings

REPORT_SCHEMA = 1


@dataclass(frozen=True)
class BackendRun:
    """What one backend estimated, and its scores."""

    name: str
    poses: NDArray[np.float64]  # (K, 4): x, y, z, heading, one per measurement
    pose_index: NDArray[np.int64]  # (P,): the pose each map point was seen from
    wall_points: NDArray[np.float64]  # (P, 3): map points, robot frame
    walls: NDArray[np.float64]  # (W, 4): estimated planes, world frame
    scores: BackendScores
    wall_sigmas: NDArray[np.float64] | None = None  # (W, 2): std of offset (m), normal angle (rad)

    def patches(self) -> list[WallPatch]:
        """The estimated planes cut to where they were heard; for a backend of points only,
        planes from its points and the directions they were heard in."""
        points = place_points(self.pose_index, self.wall_points, self.poses)
        if self.walls.size:
            return wall_patches(points, self.walls, self.wall_sigmas)
        if not points.size:
            return []
        return wall_patches(points, point_map_planes(points, self.poses[self.pose_index, :3]))


@dataclass(frozen=True)
class PlannerScores:
    """How the robot drove, along its true path (None where there is no room to measure)."""

    min_clearance_m: float | None
    collisions: int | None
    perimeter_coverage: float | None


@dataclass(frozen=True)
class FirstStep:
    """The first measurement, for the RIR figure: its RIRs, the arrivals the frontend detected
    (per wall observation, per microphone) and the true first-order arrivals (None without a
    room), all in samples."""

    fs: float  # Hz
    rirs: NDArray[np.float64]  # (M, N)
    detected: NDArray[np.float64]  # (K, M)
    true: NDArray[np.float64] | None  # (W, M)


@dataclass(frozen=True)
class ExplorationResult:
    """One run: its settings, the truth, every backend's estimates and scores, its timings."""

    settings: Settings
    truth: NDArray[np.float64]  # (K, 4): true poses
    room: Room | None  # the true room; None if unknown
    true_planes: NDArray[np.float64] | None  # (6, 4)
    backends: tuple[BackendRun, ...]
    planner: PlannerScores
    timings: StepTimings
    wall_time_s: float
    dataset: dict[str, Any] | None = None  # what a replayed dataset held (evaluate)
    first_step: FirstStep | None = None

    @property
    def steps(self) -> int:
        """How many moves the run made (poses less one)."""
        return int(self.truth.shape[0] - 1)

    def report(self) -> dict[str, Any]:
        """report.json: DESIGN.md's schema 1, plus `settings` (the whole resolved tree) and
        `wall_time_s`."""
        settings = to_dict(self.settings)
        return {
            "schema": REPORT_SCHEMA,
            "scenario": settings["scenario"],
            "steps": self.steps,
            "backends": {run.name: asdict(run.scores) for run in self.backends},
            "planner": asdict(self.planner),
            "timing_ms": timing_summary(asdict(self.timings)),
            "wall_time_s": self.wall_time_s,
            "settings": settings,
            **({} if self.dataset is None else {"dataset": self.dataset}),
        }
