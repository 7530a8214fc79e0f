"""SOFA datasets (AES69-2022, convention SingleRoomMIMOSRIR): written as a run goes, read one
measurement at a time, checked with one clear line per problem.

The standard variables are used for what they are meant for: `ListenerPosition`,
`ListenerView` and `ListenerUp` are the robot frame's origin and heading at each measurement
(the truth); `ReceiverPosition` the microphones in the listener's frame; `SourcePosition` and
`EmitterPosition` the loudspeaker; `RoomCornerA` / `RoomCornerB` the shoebox; `Data.IR` each
measurement's RIRs (M, R, N, E) and `Data.SamplingRate` their rate. What the standard has no
place for is in custom entries, all optional on reading:

- `AcousticSlamOdometry` (M, C): the odometry of the move that led to each measurement, the
  new pose in the old pose's frame (dx m, dy m, dheading rad); row 0 is zero;
- global `AcousticSlamSettings`: the settings tree of the run that recorded it, as JSON;
- global `AcousticSlamCollisions`: how often the simulated robot touched a wall.

Files are read with netCDF4 (HDF5); nothing in a file is executed (no pickle).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.version import package_version
from frontend.array import ArrayGeometry
from frontend.errors import AcousticSlamError

CONVENTION = "SingleRoomMIMOSRIR"
ODOMETRY = "AcousticSlamOdometry"
SETTINGS = "AcousticSlamSettings"
COLLISIONS = "AcousticSlamCollisions"
APPLICATION = "acoustic-slam"
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
REQUIRED = ("ListenerPosition", "ListenerView", "ReceiverPosition", "SourcePosition", "EmitterPosition",
            "Data.IR", "Data.SamplingRate")
#: The loudspeaker must ride on the robot: its position in the robot frame may vary this much (m).
SOURCE_TOLERANCE_M = 1e-3


class DatasetError(AcousticSlamError):
    """A dataset file that cannot be used, with the file and the problem in its message."""


def _heading_vector(heading: float) -> list[float]:
    return [math.cos(heading), math.sin(heading), 0.0]


class DatasetWriter:
    """A SingleRoomMIMOSRIR file written a measurement at a time (memory does not grow with
    the run). Open it with `create`, `add` every measurement, then `close`.

    Parameters
    ----------
    path : Path
        The file to write (a temporary file, which `evaluation.output.output_file` renames).
    measurements : int
        How many measurements the run makes (M).
    array : ArrayGeometry
        The robot's microphones and loudspeaker (robot frame) and sample rate.
    samples : int
        Samples per RIR (N).
    room : (3,) array or None
        The shoebox's dimensions (m), for RoomCornerB.
    settings : dict
        The run's settings tree, stored as JSON.
    """

    def __init__(self, path: Path, measurements: int, array: ArrayGeometry, samples: int,
                 room: NDArray[np.float64] | None, settings: dict[str, Any]):
        from netCDF4 import Dataset

        self._file = Dataset(path, "w", format="NETCDF4")
        self._array = array
        f = self._file
        for name, size in (("M", measurements), ("R", array.n_microphones), ("N", samples), ("E", 1), ("C", 3),
                           ("I", 1), ("S", 0)):
            f.createDimension(name, size)
        now = _now()
        attributes = {
            "Conventions": "SOFA", "Version": "2.1", "SOFAConventions": CONVENTION, "SOFAConventionsVersion": "1.0",
            "DataType": "FIR-E", "RoomType": "shoebox", "Title": "acoustic-slam simulated exploration",
            "DateCreated": now, "DateModified": now, "APIName": APPLICATION, "APIVersion": package_version(),
            "AuthorContact": "", "Organization": "", "License": "No license provided, ask the author for permission",
            "ApplicationName": APPLICATION, "ApplicationVersion": package_version(), "DatabaseName": "",
            "Comment": "RIRs deconvolved from the simulated recordings; odometry in AcousticSlamOdometry",
            SETTINGS: json.dumps(settings),
        }
        for key, value in attributes.items():
            f.setncattr(key, value)
        self._variable("ListenerPosition", ("M", "C"), Type="cartesian", Units="metre")
        self._variable("ListenerView", ("M", "C"), Type="cartesian", Units="metre")
        self._variable("ListenerUp", ("I", "C"))[:] = [[0.0, 0.0, 1.0]]
        self._variable("ReceiverPosition", ("R", "C", "I"), Type="cartesian", Units="metre")[:] = array.microphones[:, :, None]
        self._variable("SourcePosition", ("M", "C"), Type="cartesian", Units="metre")
        self._variable("SourceView", ("M", "C"), Type="cartesian", Units="metre")
        self._variable("SourceUp", ("I", "C"))[:] = [[0.0, 0.0, 1.0]]
        self._variable("EmitterPosition", ("I", "C"), Type="cartesian", Units="metre")[:] = [[0.0, 0.0, 0.0]]
        if room is not None:
            self._variable("RoomCornerA", ("I", "C"))[:] = [[0.0, 0.0, 0.0]]
            self._variable("RoomCornerB", ("I", "C"))[:] = [np.asarray(room, dtype=np.float64)]
        self._ir = f.createVariable("Data.IR", "f8", ("M", "R", "N", "E"), zlib=True, complevel=1,
                                    chunksizes=(1, array.n_microphones, samples, 1))
        self._variable("Data.SamplingRate", ("I",), Units="hertz")[:] = [array.fs]
        self._variable("Data.Delay", ("I", "R", "I"))[:] = np.zeros((1, array.n_microphones, 1))
        self._variable(ODOMETRY, ("M", "C"), Units="metre, metre, radian")[0] = [0.0, 0.0, 0.0]

    def _variable(self, name: str, dimensions: tuple[str, ...], **attributes: str):
        variable = self._file.createVariable(name, "f8", dimensions)
        for key, value in attributes.items():
            variable.setncattr(key, value)
        return variable

    def add(self, index: int, rirs: NDArray[np.float64], pose: tuple[float, float, float, float]) -> None:
        """Measurement `index`: its RIRs (R, N) and the true pose (x, y, z, heading) it was
        made at."""
        x, y, z, heading = pose
        f = self._file
        f["ListenerPosition"][index] = [x, y, z]
        f["ListenerView"][index] = _heading_vector(heading)
        c, s = math.cos(heading), math.sin(heading)
        source = self._array.source
        f["SourcePosition"][index] = [x + c * source[0] - s * source[1], y + s * source[0] + c * source[1], z + source[2]]
        f["SourceView"][index] = _heading_vector(heading)
        self._ir[index] = np.asarray(rirs, dtype=np.float64)[:, :, None]

    def odometry(self, index: int, motion: tuple[float, float, float]) -> None:
        """The odometry of the move that led to measurement `index` (dx, dy, dheading)."""
        self._file[ODOMETRY][index] = list(motion)

    def close(self, collisions: int) -> None:
        """Finish the file, with the number of collisions the simulated robot had."""
        self._file.setncattr(COLLISIONS, str(int(collisions)))  # SOFA attributes are strings
        self._file.close()


def _now() -> str:
    import time

    return time.strftime("%Y-%m-%d %H:%M:%S")


@dataclass(frozen=True)
class DatasetInfo:
    """What a dataset holds, read and checked (every measurement's IRs stay on disk)."""

    path: Path
    measurements: int
    samples: int
    array: ArrayGeometry  # microphones and loudspeaker in the robot frame, the file's rate
    poses: NDArray[np.float64]  # (M, 4): x, y, z, heading of each measurement (the truth)
    room: NDArray[np.float64] | None  # (3,) shoebox dimensions, RoomCornerA at the origin
    room_origin: NDArray[np.float64] | None  # RoomCornerA
    odometry: NDArray[np.float64] | None  # (M, 3): the recorded odometry, row m the move to m
    settings: dict[str, Any] | None  # the recording run's settings tree, if the file has one
    ours: bool  # written by acoustic-slam


def is_our_dataset(path: Path) -> bool:
    """Whether `path` is a SOFA dataset this program wrote (which `record` may replace)."""
    try:
        with Path(path).open("rb") as stream:
            if stream.read(8) != HDF5_SIGNATURE:
                return False
        from netCDF4 import Dataset

        with Dataset(path) as f:
            return bool(getattr(f, "ApplicationName", "") == APPLICATION and getattr(f, "SOFAConventions", "") == CONVENTION)
    except (OSError, RuntimeError):
        return False


@contextmanager
def open_dataset(path: Path, speed_of_sound: float = 343.0, scan: bool = True) -> Iterator[tuple[DatasetInfo, Any]]:
    """Open and check a SingleRoomMIMOSRIR dataset (`scan`: every measurement's IRs too,
    before anything is done with them).

    Yields
    ------
    (DatasetInfo, read)
        `read(m)` returns measurement m's RIRs, (R, N), emitter 0, any delay applied.

    Raises
    ------
    DatasetError
        One line naming the file and the problem: missing, empty, not HDF5, not SOFA, another
        convention, a required variable missing, truncated, dimensions that disagree, fewer
        than four receivers, a sample rate that is not positive, NaN in the IRs, a ListenerUp
        other than +z, a loudspeaker that does not ride on the robot.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file")
    if path.is_dir():
        raise DatasetError(f"{path}: a directory, not a SOFA file")
    if path.stat().st_size == 0:
        raise DatasetError(f"{path}: the file is empty, not a SOFA dataset")
    with path.open("rb") as stream:
        signature = stream.read(8)
    if signature != HDF5_SIGNATURE:
        raise DatasetError(f"{path}: not an HDF5/netCDF-4 file, so not a SOFA dataset")
    from netCDF4 import Dataset

    try:
        f = Dataset(path)
    except OSError as exc:
        raise DatasetError(f"{path}: an HDF5 file that cannot be read: truncated or corrupt ({exc.strerror or exc})") from None
    try:
        info = _check(f, path, speed_of_sound)
        ir = f["Data.IR"]
        delays = _delays(f, path, info.measurements, info.array.n_microphones)

        def read(m: int) -> NDArray[np.float64]:
            try:
                data = np.asarray(ir[m], dtype=np.float64)
            except (OSError, RuntimeError, IndexError) as exc:
                raise DatasetError(f"{path}: measurement {m} cannot be read: truncated or corrupt ({exc})") from None
            rirs = data[:, :, 0] if data.ndim == 3 else data
            if not np.all(np.isfinite(rirs)):
                raise DatasetError(f"{path}: Data.IR of measurement {m} holds NaN or inf")
            if delays[m].any():
                rirs = np.stack([np.concatenate([np.zeros(d), row])[: rirs.shape[1]] for d, row in zip(delays[m], rirs)])
            return rirs

        for m in range(info.measurements if scan else 0):  # every IR checked before any work is done
            read(m)
        yield info, read
    finally:
        f.close()


def _values(f, path: Path, name: str) -> NDArray[np.float64]:
    try:
        return np.asarray(f[name][:], dtype=np.float64)
    except (OSError, RuntimeError) as exc:
        raise DatasetError(f"{path}: {name} cannot be read: truncated or corrupt ({exc})") from None


def _rows(f, path: Path, name: str, measurements: int) -> NDArray[np.float64]:
    """A per-measurement (M, C) variable, or one row (I, C) for every measurement."""
    values = _values(f, path, name)
    if values.ndim != 2 or values.shape[1] != 3 or values.shape[0] not in (1, measurements):
        raise DatasetError(
            f"{path}: dimensions disagree: {name} has shape {values.shape}, expected ({measurements}, 3) or (1, 3) "
            f"for the {measurements} measurements of Data.IR"
        )
    return np.broadcast_to(values, (measurements, 3))


def _cartesian(values: NDArray[np.float64], kind: str) -> NDArray[np.float64]:
    """Rows of positions as SOFA's `_Type` gives them: cartesian, or spherical (azimuth and
    elevation in degrees, radius in metres)."""
    if kind.strip().lower() != "spherical":
        return values
    azimuth, elevation, radius = np.deg2rad(values[..., 0]), np.deg2rad(values[..., 1]), values[..., 2]
    return np.stack([radius * np.cos(elevation) * np.cos(azimuth), radius * np.cos(elevation) * np.sin(azimuth),
                     radius * np.sin(elevation)], axis=-1)


def _is_up(vectors: NDArray[np.float64]) -> bool:
    """Whether every row points along +z."""
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    return bool(np.all(norms > 0) and np.allclose(vectors / np.maximum(norms, 1e-300), [0.0, 0.0, 1.0], atol=1e-6))


def _type_of(f, name: str) -> str:
    return str(getattr(f[name], "Type", "cartesian"))


def _check(f, path: Path, speed_of_sound: float) -> DatasetInfo:
    if getattr(f, "Conventions", None) != "SOFA":
        raise DatasetError(f"{path}: HDF5/netCDF, but not SOFA (its Conventions attribute is not 'SOFA')")
    convention = getattr(f, "SOFAConventions", None)
    if convention != CONVENTION:
        raise DatasetError(f"{path}: SOFA convention {convention!r}; acoustic-slam reads {CONVENTION}")
    for name in REQUIRED:
        if name not in f.variables:
            raise DatasetError(f"{path}: the required variable {name} is missing")
    ir = f["Data.IR"]
    if len(ir.shape) not in (3, 4):
        raise DatasetError(f"{path}: dimensions disagree: Data.IR has shape {ir.shape}, expected (M, R, N, E)")
    measurements, receivers, samples = (int(v) for v in ir.shape[:3])
    if measurements < 1 or samples < 64:
        raise DatasetError(f"{path}: Data.IR holds {measurements} measurements of {samples} samples: too few")
    if receivers < 4:
        raise DatasetError(f"{path}: {receivers} receivers; the array needs at least four")
    rate = _values(f, path, "Data.SamplingRate").reshape(-1)
    if rate.size == 0 or not np.all(np.isfinite(rate)) or np.any(rate <= 0) or np.ptp(rate) > 0:
        raise DatasetError(f"{path}: Data.SamplingRate must be one positive rate, got {rate.tolist()}")
    receiver = _values(f, path, "ReceiverPosition")
    if receiver.ndim == 2:
        receiver = receiver[:, :, None]
    if receiver.ndim != 3 or receiver.shape[0] != receivers or receiver.shape[1] != 3:
        raise DatasetError(
            f"{path}: dimensions disagree: ReceiverPosition has shape {receiver.shape}, Data.IR has {receivers} receivers"
        )
    if np.ptp(receiver, axis=2).max(initial=0.0) > 1e-9:
        raise DatasetError(f"{path}: the receivers move relative to the listener; the array must be rigid")
    microphones = _cartesian(receiver[:, :, 0], _type_of(f, "ReceiverPosition"))
    position = _cartesian(_rows(f, path, "ListenerPosition", measurements), _type_of(f, "ListenerPosition"))
    view = _cartesian(_rows(f, path, "ListenerView", measurements), _type_of(f, "ListenerView"))
    if "ListenerUp" in f.variables:
        # ListenerView_Type is the Up's as well; files in the wild write a spherical one's Up either way
        stored = _rows(f, path, "ListenerUp", measurements)
        if not any(_is_up(_cartesian(stored, kind)) for kind in {_type_of(f, "ListenerView"), "cartesian"}):
            raise DatasetError(f"{path}: ListenerUp must be +z (the robot drives on the floor), got {stored[0].tolist()}")
    if np.any(np.abs(view[:, 2]) > 1e-6 * np.linalg.norm(view, axis=1)):
        raise DatasetError(f"{path}: ListenerView must be horizontal (the robot drives on the floor)")
    heading = np.arctan2(view[:, 1], view[:, 0])
    poses = np.column_stack([position, heading])
    source = _loudspeaker(f, path, measurements, poses)
    room, origin = _room(f, path)
    odometry = None
    if ODOMETRY in f.variables:
        odometry = _values(f, path, ODOMETRY)
        if odometry.shape != (measurements, 3):
            raise DatasetError(f"{path}: dimensions disagree: {ODOMETRY} has shape {odometry.shape}, expected ({measurements}, 3)")
    settings = None
    if SETTINGS in f.ncattrs():
        try:
            settings = json.loads(getattr(f, SETTINGS))
        except ValueError:
            raise DatasetError(f"{path}: its {SETTINGS} attribute is not valid JSON") from None
    array = ArrayGeometry(microphones=microphones, source=source, fs=float(rate[0]), c=speed_of_sound)
    ours = getattr(f, "ApplicationName", "") == APPLICATION
    return DatasetInfo(path, measurements, samples, array, poses, room, origin, odometry, settings, ours)


def _loudspeaker(f, path: Path, measurements: int, poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """The loudspeaker in the robot frame: SourcePosition plus emitter 0's EmitterPosition
    (in the source's frame, turned by SourceView), relative to the listener's pose."""
    source = _cartesian(_rows(f, path, "SourcePosition", measurements), _type_of(f, "SourcePosition"))
    emitter = _values(f, path, "EmitterPosition")
    emitter = _cartesian(emitter.reshape(-1, 3)[0], _type_of(f, "EmitterPosition"))
    source_view = (_cartesian(_rows(f, path, "SourceView", measurements), _type_of(f, "SourceView"))
                   if "SourceView" in f.variables else np.tile([1.0, 0.0, 0.0], (measurements, 1)))
    turn = np.arctan2(source_view[:, 1], source_view[:, 0])
    world = source + np.column_stack([np.cos(turn) * emitter[0] - np.sin(turn) * emitter[1],
                                      np.sin(turn) * emitter[0] + np.cos(turn) * emitter[1],
                                      np.full(measurements, emitter[2])])
    offset = world - poses[:, :3]
    c, s = np.cos(poses[:, 3]), np.sin(poses[:, 3])
    local = np.column_stack([c * offset[:, 0] + s * offset[:, 1], -s * offset[:, 0] + c * offset[:, 1], offset[:, 2]])
    if np.ptp(local, axis=0).max() > SOURCE_TOLERANCE_M:
        raise DatasetError(
            f"{path}: the loudspeaker does not ride on the robot (it moves {np.ptp(local, axis=0).max():.3f} m in the "
            "listener's frame); acoustic-slam maps from the robot's own echoes"
        )
    return local[0]


def _room(f, path: Path) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
    if "RoomCornerA" not in f.variables or "RoomCornerB" not in f.variables:
        return None, None
    a = _values(f, path, "RoomCornerA").reshape(-1, 3)[0]
    b = _values(f, path, "RoomCornerB").reshape(-1, 3)[0]
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(b > a)):
        raise DatasetError(f"{path}: RoomCornerA {a.tolist()} and RoomCornerB {b.tolist()} do not span a room")
    return b - a, a


def _delays(f, path: Path, measurements: int, receivers: int) -> NDArray[np.int64]:
    """Data.Delay of every measurement and receiver, emitter 0's, in whole samples (prepended
    to the IRs): (M, R), from SOFA's (I or M, R, I or E) or (I or M, R)."""
    if "Data.Delay" not in f.variables:
        return np.zeros((measurements, receivers), dtype=np.int64)
    delay = _values(f, path, "Data.Delay")
    given = delay.shape
    delay = delay[:, :, 0] if delay.ndim == 3 else delay
    if delay.ndim != 2 or delay.shape[0] not in (1, measurements) or delay.shape[1] not in (1, receivers):
        raise DatasetError(f"{path}: dimensions disagree: Data.Delay has shape {given}, expected (1 or {measurements}, "
                           f"{receivers}, 1 or emitters) for Data.IR's {measurements} measurements of {receivers} receivers")
    delay = np.broadcast_to(delay, (measurements, receivers))
    if not np.all(np.isfinite(delay)) or np.any(delay < 0) or not np.allclose(delay, np.rint(delay)):
        raise DatasetError(f"{path}: Data.Delay must be whole, non-negative samples, got {np.unique(delay).tolist()[:8]}")
    return np.rint(delay).astype(np.int64)
