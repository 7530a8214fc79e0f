"""`acoustic-slam record` and `evaluate`: a simulated run saved as a SOFA dataset, and any
SingleRoomMIMOSRIR dataset replayed offline through the same loop, frontend and backends.

A replay is a `World` whose measurements are the file's RIRs and whose moves are the recorded
ones: the planner does not steer. Where the file has no odometry, it is synthesized from
consecutive listener poses with `--odometry-noise` and `--seed` (the simulator's wheel model:
a distance error and a heading drift, half of which turns the direction of travel).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.explore import run_world, simulated_world, write_results
from evaluation.output import output_directory, output_file
from evaluation.result import ExplorationResult
from evaluation.settings import Settings, apply_mapping, to_dict
from evaluation.simulated_world import SimulatedWorld
from evaluation.sofa_dataset import DatasetInfo, DatasetWriter, is_our_dataset, open_dataset
from frontend import ExcitationSignal, impulse_responses
from frontend.array import DEFAULT_ARRAY
from frontend.errors import AcousticSlamError
from frontend.observe import RESPONSE_SAMPLES
from frontend.sweep import Sweep
from sim import ShoeboxRoom
from sim.room import Room
from slam.geometry import PlanarMotion


class RecordingWorld:
    """The simulator, with every measurement's RIRs and true pose and every move's odometry
    written to a dataset as the run goes."""

    def __init__(self, world: SimulatedWorld, excitation: ExcitationSignal, writer: DatasetWriter, samples: int):
        self._world, self._excitation, self._writer, self._samples = world, excitation, writer, samples
        self._index = 0

    def measure(self) -> NDArray[np.float64]:
        """The RIRs the ears would work on (deconvolved here, once; the ideal excitation's
        cut or padded to the file's length), written to the file."""
        rirs = impulse_responses(self._world.measure(), self._excitation)[:, : self._samples]
        if rirs.shape[1] < self._samples:
            rirs = np.pad(rirs, ((0, 0), (0, self._samples - rirs.shape[1])))
        pose = self._world.pose
        self._writer.add(self._index, rirs, (pose.x, pose.y, pose.z, pose.heading))
        return rirs

    def move(self, forward_m: float, turn_rad: float) -> PlanarMotion:
        """The simulator's move; its odometry is filed with the next measurement."""
        motion = self._world.move(forward_m, turn_rad)
        self._index += 1
        self._writer.odometry(self._index, (motion.dx_m, motion.dy_m, motion.dheading_rad))
        return motion


def record(settings: Settings, path: Path, progress: Callable[[int], None] | None = None) -> ExplorationResult:
    """Simulate the run of `settings` and save every measurement in one SOFA file at `path`.

    Parameters
    ----------
    settings : Settings
    path : Path
        The .sofa file; an existing file is replaced only if acoustic-slam wrote it.
    progress : callable, optional

    Returns
    -------
    ExplorationResult
        The run as `explore` would score it.
    """
    with output_file(Path(path), is_our_dataset, "SOFA dataset") as partial:
        world, excitation = simulated_world(settings)
        samples = RESPONSE_SAMPLES if excitation is None or isinstance(excitation, Sweep) else min(RESPONSE_SAMPLES, excitation.size)
        # SOFA's RoomCornerA/B describe a box; a polygon room travels in the settings it carries
        corners = world.room.dimensions if isinstance(world.room, ShoeboxRoom) else None
        writer = DatasetWriter(partial, settings.scenario.steps + 1, DEFAULT_ARRAY, samples, corners, to_dict(settings))
        try:
            recording = RecordingWorld(world, excitation, writer, samples)
            result = run_world(settings, recording, settings.scenario.steps, DEFAULT_ARRAY, None, world.room,
                               world.truth_array, lambda: world.collisions, progress)
        finally:
            writer.close(world.collisions)
    return result


class DatasetWorld:
    """A recorded dataset as a World: measurement after measurement, and the moves between."""

    def __init__(self, read: Callable[[int], NDArray[np.float64]], odometry: NDArray[np.float64], measurements: int):
        self._read, self._odometry, self._measurements = read, odometry, measurements
        self._index = 0

    def measure(self) -> NDArray[np.float64]:
        """The next measurement's RIRs, (R, N)."""
        return self._read(self._index)

    def move(self, forward_m: float, turn_rad: float) -> PlanarMotion | None:
        """The recorded odometry to the next measurement (the command is ignored); None after
        the last."""
        self._index += 1
        if self._index >= self._measurements:
            return None
        return PlanarMotion(*(float(v) for v in self._odometry[self._index]))


def synthesized_odometry(poses: NDArray[np.float64], noise: tuple[float, float], rng: np.random.Generator) -> NDArray[np.float64]:
    """Odometry (M, 3) from consecutive true poses (x, y, z, heading): each move's relative
    planar pose in the earlier pose's frame, its distance in error by T (a fraction) and its
    heading drifting by R degrees a metre, half of the drift turning the direction of travel.
    Row 0 is zero."""
    translation_fraction, heading_deg_per_m = noise
    odometry = np.zeros((poses.shape[0], 3))
    for m in range(1, poses.shape[0]):
        (x0, y0, _, h0), (x1, y1, _, h1) = poses[m - 1], poses[m]
        c, s = np.cos(h0), np.sin(h0)
        dx, dy = c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0)
        distance = np.hypot(dx, dy)
        scale = 1.0 + translation_fraction * rng.standard_normal()
        drift = np.deg2rad(heading_deg_per_m * distance) * rng.standard_normal()
        # the wheels' errors, undone: the odometry counts what the wheels would report
        turn = -0.5 * drift
        odometry[m] = [(np.cos(turn) * dx - np.sin(turn) * dy) / scale, (np.sin(turn) * dx + np.cos(turn) * dy) / scale,
                       (h1 - h0 - drift + np.pi) % (2 * np.pi) - np.pi]
    return odometry


def replay(path: Path, settings: Settings, *, odometry_given: bool = False,
           progress: Callable[[int], None] | None = None) -> ExplorationResult:
    """Replay the dataset at `path` through the frontend and every backend of `settings`.

    Parameters
    ----------
    path : Path
        A SingleRoomMIMOSRIR file with four or more receivers (ours or any other tool's).
    settings : Settings
        The settings (already including the file's own, see `settings_for`).
    odometry_given : bool
        Whether odometry noise was asked for (--odometry-noise): then odometry is synthesized
        from the poses with it even where the file has its own.
    progress : callable, optional

    Returns
    -------
    ExplorationResult
        With `dataset` saying what the file held.
    """
    with open_dataset(path) as (info, read):
        poses, box = _in_room_frame(info)
        room: Room | None = None if box is None else ShoeboxRoom(box)
        if box is None and settings.scenario.room_polygon is not None:  # a recording of ours in a polygon room
            room = settings.scenario.world_room()
        if info.odometry is None or odometry_given:
            odometry = synthesized_odometry(poses, settings.scenario.odometry_noise, np.random.default_rng(settings.scenario.seed))
        else:
            odometry = info.odometry
        world = DatasetWorld(read, odometry, info.measurements)
        result = run_world(settings, world, info.measurements - 1, info.array, None, room, lambda: poses,
                           lambda: None, progress, steer=False)
    return replace(result, dataset=_dataset_report(info, odometry_given))


def evaluate(path: Path, settings: Settings, out: Path, *, odometry_given: bool = False,
             progress: Callable[[int], None] | None = None) -> ExplorationResult:
    """`replay`, and write the same report, figures, TUM and PLY as `explore` to `out` (the
    rules of `evaluation.output`; checked before the replay)."""
    with output_directory(out, "evaluate") as staging:
        result = replay(path, settings, odometry_given=odometry_given, progress=progress)
        try:
            write_results(staging, result)
        except OSError as exc:
            raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return result


def _in_room_frame(info: DatasetInfo) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The poses with the room's corner A at the origin (the world frame of DESIGN.md)."""
    poses = np.array(info.poses, dtype=np.float64)
    if info.room_origin is not None:
        poses[:, :3] -= info.room_origin
    return poses, info.room


def _dataset_report(info: DatasetInfo, odometry_given: bool) -> dict[str, Any]:
    return {
        "path": str(info.path), "measurements": info.measurements, "samples": info.samples,
        "sample_rate_hz": info.array.fs, "receivers": info.array.n_microphones,
        "room_m": None if info.room is None else info.room.tolist(),
        "odometry": "synthesized" if info.odometry is None or odometry_given else "recorded",
        "written_by_acoustic_slam": info.ours,
    }


def dataset_header(path: Path) -> DatasetInfo:
    """What a dataset holds, checked but for its IRs (see `open_dataset`)."""
    with open_dataset(path, scan=False) as (info, _):
        return info


def settings_for(info: DatasetInfo, base: Settings) -> Settings:
    """`base` under the settings a dataset was recorded with (our files hold them): a replay
    of our file runs as it was recorded unless --config or a flag says otherwise."""
    if not info.settings:
        return base
    try:
        return apply_mapping(base, info.settings)
    except AcousticSlamError as exc:
        raise AcousticSlamError(f"{info.path}: its recorded settings do not fit this version of acoustic-slam: {exc}") from None
