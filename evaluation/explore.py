"""`acoustic-slam explore`: online simulated exploration, scored and written to disk."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.figures import plot_map, plot_map_steps, write_ply
from evaluation.output import output_directory
from evaluation.scoring import min_clearance, perimeter_coverage, place_points, score_backend, timing_summary
from evaluation.simulated_world import SimulatedWorld
from frontend import mls
from frontend.array import DEFAULT_ARRAY
from frontend.errors import AcousticSlamError
from sim import OdometryNoise, Pose, ShoeboxRoom
from slam.dead_reckoning import DeadReckoningBackend
from slam.ekf import EkfBackend
from slam.factor_graph import FactorGraphBackend
from slam.loop import Backend, run_online
from slam.planner import PlannerSettings

REPORT_SCHEMA = 1
BACKENDS = ("factor-graph", "ekf", "dead-reckoning")


@dataclass(frozen=True)
class Scenario:
    """Every setting of a run, defaults written out (the thesis text's scenario)."""

    room: tuple[float, float, float] = (10.0, 10.0, 10.0)
    start: tuple[float, float, float] = (1.5, 1.5, 5.0)
    heading_deg: float = 0.0
    steps: int = 1000
    excitation: str = "mls"
    mls_order: int = 15
    snr_db: float | None = None
    odometry_noise: tuple[float, float] = (0.0, 0.0)
    frontend: str = "default"
    backend: str = "all"
    seed: int = 0
    reflection: float = 0.2
    image_order: int = 2
    planner: dict = field(default_factory=lambda: asdict(PlannerSettings()))

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise AcousticSlamError(f"--steps must be at least 1, got {self.steps}")
        if self.excitation not in ("mls", "ideal"):
            raise AcousticSlamError(f"--excitation must be mls or ideal, got {self.excitation!r}")
        if self.frontend not in ("default", "thesis"):
            raise AcousticSlamError(f"--frontend must be thesis or default, got {self.frontend!r}")
        if self.backend not in ("all", *BACKENDS):
            raise AcousticSlamError(f"--backend must be one of {', '.join(BACKENDS)} or all, got {self.backend!r}")


def run_exploration(scenario: Scenario, progress=None) -> tuple[dict, dict]:
    """Run the scenario; returns the report (DESIGN.md schema 1) and the arrays behind it."""
    room = ShoeboxRoom(scenario.room, scenario.reflection)
    start = Pose(*scenario.start, np.deg2rad(scenario.heading_deg))
    excitation = mls(scenario.mls_order) if scenario.excitation == "mls" else None
    rng = np.random.default_rng(scenario.seed)
    world = SimulatedWorld(
        room, start, DEFAULT_ARRAY, excitation=excitation, snr_db=scenario.snr_db,
        odometry_noise=OdometryNoise(*scenario.odometry_noise), rng=rng, image_order=scenario.image_order,
    )
    start_tuple = (start.x, start.y, start.z, start.heading)
    backends: list[Backend] = []
    if scenario.backend in ("all", "factor-graph"):
        backends.append(FactorGraphBackend(start_tuple, scenario.odometry_noise))
    if scenario.backend in ("all", "ekf"):
        backends.append(EkfBackend(start_tuple, scenario.odometry_noise))
    if scenario.backend in ("all", "dead-reckoning"):
        backends.append(DeadReckoningBackend(start_tuple))
    _, timings = run_online(
        world, backends, scenario.steps, array=DEFAULT_ARRAY, excitation=excitation,
        frontend_method=scenario.frontend, planner=PlannerSettings(**scenario.planner), progress=progress,
    )
    truth = np.array([[p.x, p.y, p.z, p.heading] for p in world.truth])
    true_planes = room.planes
    report: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "scenario": asdict(scenario),
        "steps": scenario.steps,
        "backends": {},
        "planner": {
            "min_clearance_m": min_clearance(room.dimensions, truth[:, :2]),
            "collisions": world.collisions,
            "perimeter_coverage": perimeter_coverage(room.dimensions, truth[:, :2]),
        },
        "timing_ms": timing_summary(asdict(timings)),
    }
    arrays: dict[str, Any] = {"truth": truth, "dimensions": room.dimensions, "runs": {}}
    for backend in backends:
        poses = backend.poses()
        report["backends"][backend.name] = score_backend(backend.accepted, poses, backend.walls(), truth, true_planes)
        arrays["runs"][backend.name] = (backend.accepted, poses)
    return report, arrays


def write_tum(path: Path, poses: np.ndarray) -> None:
    """TUM trajectory: `timestamp tx ty tz qx qy qz qw`, one step per second."""
    with path.open("w") as out:
        for step, (x, y, z, heading) in enumerate(poses):
            out.write(f"{step:.1f} {x:.9f} {y:.9f} {z:.9f} 0 0 {np.sin(heading / 2):.9f} {np.cos(heading / 2):.9f}\n")


def explore(scenario: Scenario, out: Path, progress=None) -> dict:
    """Run the scenario and write its results to `out` (see `evaluation.output`: a new or
    empty directory, or an earlier output of this program; written whole or not at all).
    `out` is checked before the run, so a refused directory costs no time."""
    with output_directory(out, "explore") as staging:
        began = time.perf_counter()
        report, arrays = run_exploration(scenario, progress)
        report["wall_time_s"] = time.perf_counter() - began
        try:
            _write_results(staging, report, arrays)
        except OSError as exc:
            raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return report


def _write_results(directory: Path, report: dict, arrays: dict) -> None:
    (directory / "report.json").write_text(json.dumps(report, indent=2))
    write_tum(directory / "trajectory_truth.tum", arrays["truth"])
    for name, (_, poses) in arrays["runs"].items():
        write_tum(directory / f"trajectory_{name}.tum", poses)
    primary, (accepted, poses) = next(iter(arrays["runs"].items()))
    plot_map(directory / "map.png", arrays["dimensions"], arrays["truth"], arrays["runs"])
    plot_map_steps(directory / "map_steps.png", arrays["dimensions"], accepted, poses, primary)
    write_ply(directory / "map.ply", place_points(accepted, poses))


def default_out_dir() -> Path:
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")
