"""`acoustic-slam explore`: online simulated exploration, scored and written to disk."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from evaluation.figures import animate_exploration, plot_map, plot_map_steps, plot_rir
from evaluation.map_export import write_map_ply
from evaluation.output import output_directory
from evaluation.result import BackendRun, ExplorationResult, FirstStep, PlannerScores
from evaluation.scoring import min_clearance, perimeter_coverage, place_points, score_backend
from evaluation.settings import Excitation, Settings
from evaluation.simulated_world import SimulatedWorld
from frontend import ExcitationSignal, exponential_sweep, impulse_responses, mls, observe_walls
from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError
from sim import OdometryNoise, PolygonRoom, Pose, ShoeboxRoom
from sim.room import Room
from sim.engines import AcousticEngine, BuiltinEngine, Engine, HybridEngine
from slam.backends import make_backend
from slam.geometry import PlanarMotion
from slam.loop import World, run_online


#: The exponential sweep's band (Hz).
SWEEP_BAND_HZ = (50.0, 20000.0)


def simulated_world(settings: Settings) -> tuple[SimulatedWorld, ExcitationSignal]:
    """The simulator of `settings.scenario`, and the excitation it plays (None: ideal)."""
    scenario = settings.scenario
    room = scenario.world_room()
    start = Pose(*scenario.start, np.deg2rad(scenario.heading_deg))
    excitation: ExcitationSignal = None
    if scenario.excitation is Excitation.MLS:
        excitation = mls(scenario.mls_order)
    elif scenario.excitation is Excitation.SWEEP:  # as long as the MLS period, over the audible band
        excitation = exponential_sweep(SWEEP_BAND_HZ[0], SWEEP_BAND_HZ[1], (2**scenario.mls_order - 1) / DEFAULT_ARRAY.fs,
                                       DEFAULT_ARRAY.fs)
    engine: AcousticEngine
    if isinstance(room, ShoeboxRoom) and scenario.engine is Engine.BUILTIN:
        engine = BuiltinEngine(room, scenario.image_order, scenario.arrival_pulse, diffuse=scenario.diffuse_tail)
    else:  # the scenario has checked that a polygon comes with pyroomacoustics
        engine = HybridEngine(room if isinstance(room, PolygonRoom) else scenario.room, 1.0 - scenario.wall_reflection**2,
                              scenario.scattering, scenario.material, scenario.hybrid_order, scenario.rays)
    world = SimulatedWorld(
        room, start, DEFAULT_ARRAY, excitation=excitation, snr_db=scenario.snr_db,
        odometry_noise=OdometryNoise(*scenario.odometry_noise), rng=np.random.default_rng(scenario.seed), engine=engine,
        band_hz=scenario.transducer_band, latency_samples=int(round(scenario.latency_ms * 1e-3 * DEFAULT_ARRAY.fs)),
        microphone_error_m=scenario.microphone_error_mm * 1e-3, speed_of_sound=scenario.speed_of_sound,
        loudspeaker_distortion=scenario.loudspeaker_distortion,
    )
    return world, excitation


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
    world, excitation = simulated_world(settings)
    return run_world(settings, world, settings.scenario.steps, DEFAULT_ARRAY, excitation, world.room,
                     world.truth_array, lambda: world.collisions, progress)


def run_world(
    settings: Settings,
    world: World,
    steps: int,
    array: ArrayGeometry,
    excitation: ExcitationSignal,
    room: Room | None,
    truth: Callable[[], NDArray[np.float64]],
    collisions: Callable[[], int | None],
    progress: Callable[[int], None] | None = None,
    steer: bool = True,
) -> ExplorationResult:
    """Run the backends of `settings` in any world and score them.

    Parameters
    ----------
    settings : Settings
    world : World
        The simulator, or a replayed dataset.
    steps : int
        Moves (steps + 1 measurements).
    array : ArrayGeometry
        The robot's array as the world has it.
    excitation : (N,) array, Sweep or None
        What the world's recordings must be deconvolved by (None: they are RIRs).
    room : ShoeboxRoom, PolygonRoom or None
        The true room, for scoring walls and the planner (None: the trajectories are scored
        and the walls are not).
    truth : callable
        The true poses (K, 4) once the run is over.
    collisions : callable
        How many collisions the world counted (None where nobody counted).
    progress : callable, optional
    steer : bool
        Whether the planner steers (False for a replay, whose path is recorded).
    """
    began = time.perf_counter()
    x, y, z, heading = (float(v) for v in truth()[0])  # the world's true start pose, known to every backend
    backends = [
        make_backend(kind, (x, y, z, heading), settings.scenario.odometry_noise, array.source,
                     association=settings.association, factor_graph=settings.factor_graph, ekf=settings.ekf)
        for kind in settings.scenario.backend.kinds()
    ]
    first = _FirstMeasurement(world)
    timings = run_online(
        first, backends, steps, array=array, excitation=excitation, frontend=settings.frontend,
        planner=settings.planner, progress=progress, steer=steer,
    )
    true_poses = truth()
    assert first.recording is not None  # the loop measures at least once
    rirs = impulse_responses(first.recording, excitation)
    heard = observe_walls(rirs, array.fs, array=array, c=array.c, settings=settings.frontend)
    step0 = FirstStep(array.fs, rirs, np.array([o.delays for o in heard]).reshape(-1, array.n_microphones),
                      None if room is None else first_order_delays(room.planes, true_poses[0], array))
    runs = []
    for backend in backends:
        poses = backend.poses()
        pose_index, wall_points = backend.accepted
        scores = score_backend(pose_index, wall_points, poses, backend.walls(), true_poses, room)
        runs.append(BackendRun(backend.name, poses, pose_index, wall_points, backend.walls(), scores, backend.wall_sigmas()))
    planner = PlannerScores(
        None if room is None else min_clearance(room, true_poses[:, :2]), collisions(),
        None if room is None else perimeter_coverage(room, true_poses[:, :2]),
    )
    return ExplorationResult(settings, true_poses, room, None if room is None else room.planes, tuple(runs), planner, timings,
                             time.perf_counter() - began,
                             first_step=step0)


class _FirstMeasurement:
    """A world that keeps its first recording (for the RIR figure), otherwise the world itself."""

    def __init__(self, world: World):
        self._world = world
        self.recording: NDArray[np.float64] | None = None

    def measure(self) -> NDArray[np.float64]:
        recording = self._world.measure()
        if self.recording is None:
            self.recording = recording
        return recording

    def move(self, forward_m: float, turn_rad: float) -> PlanarMotion | None:
        return self._world.move(forward_m, turn_rad)


def first_order_delays(planes: NDArray[np.float64], pose: NDArray[np.float64], array: ArrayGeometry) -> NDArray[np.float64]:
    """When each wall's first-order echo reaches each microphone (samples), (W, M): the
    loudspeaker mirrored in the wall, seen from the pose (x, y, z, heading)."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    source = rotation @ array.source + pose[:3]
    microphones = array.microphones @ rotation.T + pose[:3]
    images = source[None, :] - 2.0 * (planes[:, :3] @ source + planes[:, 3])[:, None] * planes[:, :3]
    return np.linalg.norm(images[:, None, :] - microphones[None, :, :], axis=2) * array.fs / array.c


def write_tum(path: Path, poses: NDArray[np.float64]) -> None:
    """TUM trajectory: `timestamp tx ty tz qx qy qz qw`, one step per second."""
    with path.open("w") as out:
        for step, (x, y, z, heading) in enumerate(poses):
            out.write(f"{step:.1f} {x:.9f} {y:.9f} {z:.9f} 0 0 {np.sin(heading / 2):.9f} {np.cos(heading / 2):.9f}\n")


def explore(settings: Settings, out: Path, progress: Callable[[int], None] | None = None,
            animate: bool = False) -> ExplorationResult:
    """Run the scenario and write its results to `out` (see `evaluation.output`: a new or
    empty directory, or an earlier output of this program; written whole or not at all).
    `out` is checked before the run, so a refused directory costs no time. `animate` also
    writes exploration.gif."""
    with output_directory(out, "explore") as staging:
        result = run_exploration(settings, progress)
        try:
            write_results(staging, result)
            if animate:
                animate_exploration(staging / "exploration.gif", result.room, result.truth, result.backends[0])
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
    if result.first_step is not None:
        plot_rir(directory / "rir.png", result.first_step)
    write_map_ply(directory / "map.ply", place_points(primary.pose_index, primary.wall_points, primary.poses),
                  primary.patches())


def default_out_dir() -> Path:
    """runs/<timestamp>, where a run goes when no --out is given."""
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")
