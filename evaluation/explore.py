"""`acoustic-slam explore`: online simulated exploration, scored and written to disk."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from evaluation.figures import plot_map, plot_map_steps, write_ply
from evaluation.output import output_directory
from evaluation.result import BackendRun, ExplorationResult, PlannerScores
from evaluation.scoring import min_clearance, perimeter_coverage, place_points, score_backend
from evaluation.settings import Excitation, Settings
from evaluation.simulated_world import SimulatedWorld
from frontend import mls
from frontend.array import DEFAULT_ARRAY
from frontend.errors import AcousticSlamError
from sim import OdometryNoise, Pose, ShoeboxRoom
from slam.backends import make_backend
from slam.loop import run_online


def run_exploration(settings: Settings, progress: Callable[[int], None] | None = None) -> ExplorationResult:
    """Run the scenario of `settings` in the simulator.

    Parameters
    ----------
    settings : Settings
        The whole tree; `settings.scenario` is the world and the run.
    progress : callable, optional
        Called with the step index after every step.

    Returns
    -------
    ExplorationResult
        Its `report()` is report.json.
    """
    began = time.perf_counter()
    scenario = settings.scenario
    room = ShoeboxRoom(scenario.room, scenario.reflection)
    start = Pose(*scenario.start, np.deg2rad(scenario.heading_deg))
    excitation = mls(scenario.mls_order) if scenario.excitation is Excitation.MLS else None
    rng = np.random.default_rng(scenario.seed)
    world = SimulatedWorld(
        room, start, DEFAULT_ARRAY, excitation=excitation, snr_db=scenario.snr_db,
        odometry_noise=OdometryNoise(*scenario.odometry_noise), rng=rng, image_order=scenario.image_order,
    )
    start_pose = (start.x, start.y, start.z, start.heading)
    backends = [
        make_backend(kind, start_pose, scenario.odometry_noise, DEFAULT_ARRAY.source, association=settings.association,
                     factor_graph=settings.factor_graph, ekf=settings.ekf)
        for kind in scenario.backend.kinds()
    ]
    timings = run_online(
        world, backends, scenario.steps, array=DEFAULT_ARRAY, excitation=excitation, frontend=settings.frontend,
        planner=settings.planner, progress=progress,
    )
    truth = world.truth_array()
    runs = []
    for backend in backends:
        poses = backend.poses()
        pose_index, wall_points = backend.accepted
        scores = score_backend(pose_index, wall_points, poses, backend.walls(), truth, room.planes)
        runs.append(BackendRun(backend.name, poses, pose_index, wall_points, backend.walls(), scores))
    planner = PlannerScores(
        min_clearance(room.dimensions, truth[:, :2]), world.collisions, perimeter_coverage(room.dimensions, truth[:, :2])
    )
    return ExplorationResult(
        settings, truth, room.dimensions, room.planes, tuple(runs), planner, timings, time.perf_counter() - began
    )


def write_tum(path: Path, poses: NDArray[np.float64]) -> None:
    """TUM trajectory: `timestamp tx ty tz qx qy qz qw`, one step per second."""
    with path.open("w") as out:
        for step, (x, y, z, heading) in enumerate(poses):
            out.write(f"{step:.1f} {x:.9f} {y:.9f} {z:.9f} 0 0 {np.sin(heading / 2):.9f} {np.cos(heading / 2):.9f}\n")


def explore(settings: Settings, out: Path, progress: Callable[[int], None] | None = None) -> ExplorationResult:
    """Run the scenario and write its results to `out` (see `evaluation.output`: a new or
    empty directory, or an earlier output of this program; written whole or not at all).
    `out` is checked before the run, so a refused directory costs no time."""
    with output_directory(out, "explore") as staging:
        result = run_exploration(settings, progress)
        try:
            write_results(staging, result)
        except OSError as exc:
            raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return result


def write_results(directory: Path, result: ExplorationResult) -> None:
    """report.json, the TUM trajectories, the figures and the PLY map of a run."""
    (directory / "report.json").write_text(json.dumps(result.report(), indent=2))
    write_tum(directory / "trajectory_truth.tum", result.truth)
    for run in result.backends:
        write_tum(directory / f"trajectory_{run.name}.tum", run.poses)
    primary = result.backends[0]
    plot_map(directory / "map.png", result.room, result.truth, result.backends)
    plot_map_steps(directory / "map_steps.png", result.room, primary)
    write_ply(directory / "map.ply", place_points(primary.pose_index, primary.wall_points, primary.poses))


def default_out_dir() -> Path:
    """runs/<timestamp>, where a run goes when no --out is given."""
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")
