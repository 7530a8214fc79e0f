"""Thesis Tables 4.1, 4.2 and 5.1: appendix A's mapping run, line by line.

Thesis mode follows the appendix code exactly, which is what its tables came from (its
parameters differ from the text's): the robot starts at (1, 1, 5) heading +x in the 10 m cube
with reflection 0.2 and n = 2; each step it places the array and the loudspeaker 0.15 m ahead
(A.1), computes McGovern's rounded RIR per microphone with MATLAB's 1-based sample index
(A.2: out(k) holds the arrival at round(fs d / 343) + 1, and A.3 reads k as the delay, a
+1 sample bias), optionally reconstructs it through three MLS-15 periods (A.4 do_mls_rir),
groups the samples above 0 (ideal) or 0.002 (MLS) in lockstep with a 25-sample window up to
sample 771 (A.3 find_peak_group), drops the first group (the direct sound), locates each
virtual source with the closed form and halves it (d_r = d_v / 2), scores the wall points with
A.7's compute_error (in the robot's frame, not rotated by its heading), and moves with A.6's
controller as written, on perfect odometry.

The thesis's "average RMS error" (A.1) is sqrt(sum of squared errors) / N. Beside it this
module gives the true RMS: every wall point placed in the world with the true pose (rotated),
its distance to the nearest wall of the room.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import fftconvolve

from evaluation.thesis_tables import matlab_round
from frontend.grouping import group_lockstep
from frontend.localization import locate_thesis
from frontend.mls import mls
from sim import ShoeboxRoom, image_sources

FS = 44100.0
C = 343.0
ROOM = (10.0, 10.0, 10.0)
REFLECTION = 0.2
IMAGE_INDEX = 2
START = (1.0, 1.0, 5.0)
EDGE = 0.15
SOURCE_AHEAD = 0.15
MLS_ORDER = 15
MLS_PERIODS = 3
#: find_peak_group (A.3): the de-noising level of an ideal and of an MLS RIR, the window, and
#: the MATLAB index at which the search ends.
IDEAL_THRESHOLD = 0.0
MLS_THRESHOLD = 0.002
WINDOW = 25
FINISH = 771
#: robot_update (A.6).
MOVE = 0.2
SEARCH = 0.3
DESIRED = 1.0
TURN_THRESHOLD = 1.0
GAIN = 0.1

#: The thesis's printed figures: timesteps -> (average RMS error (m), reflector samples).
THESIS_TABLE_4_1 = {1: (0.0294, 3), 10: (0.0101, 30), 50: (0.0053, 92), 150: (0.0455, 277),
                    300: (0.0498, 595), 500: (0.0361, 966), 1000: (0.0275, 1973)}
THESIS_TABLE_4_2 = {1: (0.0434, 2), 10: (0.0127, 20), 50: (0.0059, 72), 150: (0.0543, 216),
                    300: (0.0555, 454), 500: (0.0410, 743), 1000: (0.0311, 1507)}
#: Table 5.1: timesteps -> (difference in average RMS error (m), MLS / ideal samples); "average" last.
THESIS_TABLE_5_1 = {1: (0.014, 0.667), 10: (0.0026, 0.667), 50: (0.0006, 0.783), 150: (0.0088, 0.780),
                    300: (0.0057, 0.763), 500: (0.0049, 0.769), 1000: (0.0036, 0.764), "average": (0.0057, 0.742)}
TIMESTEPS = (1, 10, 50, 150, 300, 500, 1000)


def appendix_microphones(x: float, y: float, angle_deg: float) -> NDArray[np.float64]:
    """generate_room's four microphone positions (4, 3) for the array base at (x, y, 5)."""
    mic_d = np.sqrt(3) / 3 * EDGE
    z = START[2]
    positions = [(x, y, z + np.sqrt(6) / 3 * EDGE)]
    for offset in (180.0, 60.0, -60.0):
        positions.append((x + mic_d * np.cos((offset + angle_deg) * np.pi / 180),
                          y + mic_d * np.sin((offset + angle_deg) * np.pi / 180), z))
    return np.array(positions)


def appendix_source(x: float, y: float, angle_deg: float) -> NDArray[np.float64]:
    """A.1's loudspeaker, 0.15 m ahead of the array base."""
    return np.array([x + SOURCE_AHEAD * np.cos(angle_deg * np.pi / 180),
                     y + SOURCE_AHEAD * np.sin(angle_deg * np.pi / 180), START[2]])


def rounded_rir(microphone: NDArray[np.float64], source: NDArray[np.float64]) -> NDArray[np.float64]:
    """McGovern's rir.m as appendix A calls it: 1/d r^(|i|+|j|+|k|) summed into the bin
    round(fs d / 343) + 1 (MATLAB's 1-based), normalised to the largest. Index k of the
    returned array is MATLAB's out(k + 1), so the arrival sits at round(fs d / 343)."""
    images = image_sources(ShoeboxRoom(ROOM, REFLECTION), source, IMAGE_INDEX)
    distance = images.distances_to(microphone)[0]
    bins = matlab_round(FS * distance / C).astype(np.int64)
    h = np.bincount(bins, weights=images.gains / distance)
    return h / np.max(np.abs(h))


def mls_rir(h: NDArray[np.float64], sequence: NDArray[np.float64]) -> NDArray[np.float64]:
    """do_mls_rir (A.4): three periods through conv, the first 3N samples circularly
    cross-correlated with the three periods (fcxcorr), the second period kept, normalised to
    its maximum.

    Computed on one period, exactly: a correlation over 3N with a sequence of period N is the
    one over N of the response folded onto one period, and (the RIR being shorter than N) the
    three periods of the response are the first period's linear convolution `y[:N]` and twice
    the steady state `y[:N] + y[N:]` (the tail wrapped round)."""
    n = sequence.size
    if h.size >= n:
        raise ValueError(f"an RIR of {h.size} samples does not fit an MLS period of {n}")
    y = fftconvolve(h, sequence)
    folded = MLS_PERIODS * y[:n]
    folded[: y.size - n] += (MLS_PERIODS - 1) * y[n:]
    correlation = np.fft.irfft(np.fft.rfft(folded) * np.conj(np.fft.rfft(sequence)), n=n)
    # fcxcorr's lags len+1 .. 2 len (1-based) are lags 0 .. N-1 of the period-N correlation
    return correlation / np.max(correlation)


def localize_reflectors(rirs: list[NDArray[np.float64]], threshold: float) -> NDArray[np.float64]:
    """A.3: the wall points (G, 2) of one measurement, robot frame, in the order found."""
    above = [np.flatnonzero(h > threshold) for h in rirs]
    groups = group_lockstep(above, window=WINDOW, limit=FINISH - 1)[1:]  # MATLAB idx >= 771 ends it
    if not groups:
        return np.zeros((0, 2))
    delays = np.array(groups, dtype=np.float64) + 1.0  # the MATLAB index is read as the delay
    virtual = locate_thesis(delays / FS * C, EDGE)
    return virtual[:, :2] / 2.0


def compute_error(walls: NDArray[np.float64], x: float, y: float) -> float:
    """A.7: sum over the wall points of the smallest squared difference to the four walls
    translated (not rotated) into the robot's frame."""
    dimensions = ROOM
    if not walls.size:
        return 0.0
    differences = np.stack([(walls[:, 0] - (0.0 - x)) ** 2, (walls[:, 0] - (dimensions[0] - x)) ** 2,
                            (walls[:, 1] - (dimensions[1] - y)) ** 2, (walls[:, 1] - (0.0 - y)) ** 2], axis=1)
    return float(np.sum(np.min(differences, axis=1)))


def true_distances(walls: NDArray[np.float64], x: float, y: float, angle_deg: float) -> NDArray[np.float64]:
    """Each wall point placed in the world with the true pose (rotated), its distance to the
    nearest vertical wall of the room."""
    angle = angle_deg * np.pi / 180
    c, s = np.cos(angle), np.sin(angle)
    wx = walls[:, 0] * c - walls[:, 1] * s + x
    wy = walls[:, 0] * s + walls[:, 1] * c + y
    return np.min(np.abs(np.stack([wx, ROOM[0] - wx, wy, ROOM[1] - wy], axis=1)), axis=1)


@dataclass
class _Controller:
    """robot_update's state (A.6): the robot's own pose, the true pose, the turn count."""

    robot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    world: tuple[float, float, float] = (START[0], START[1], 0.0)
    turn_flag: int = 0

    def update(self, walls: NDArray[np.float64]) -> None:
        """One move from the wall points of the current measurement (robot frame)."""
        front = right = None
        for wx, wy in walls:  # the last matching point wins, as in the loop
            if wy < 0 and -SEARCH < wx < SEARCH:
                right = (wx, -wy)
            if wx > 0 and -SEARCH < wy < SEARCH:
                front = (wx, wy)
        turning = front is not None and front[0] < TURN_THRESHOLD
        right_x, right_y = right if right is not None else (0.0, DESIRED)
        force_x = -GAIN * (right_x - DESIRED)
        force_y = -GAIN * (right_y - DESIRED)
        magnitude = min(np.sqrt(force_x**2 + force_y**2), MOVE)
        angle = np.arctan2(force_y, force_x) * 180 / np.pi
        if turning:
            self.turn_flag = (self.turn_flag + 1) % 4
        angle += 90.0 * self.turn_flag
        rx, ry, rangle = self.robot
        gx, gy, gangle = self.world
        self.robot = (rx + magnitude * np.cos(angle * np.pi / 180), ry + magnitude * np.sin(angle * np.pi / 180), angle)
        gangle = gangle + (angle - rangle)
        self.world = (gx + magnitude * np.cos(gangle * np.pi / 180), gy + magnitude * np.sin(gangle * np.pi / 180), gangle)


@dataclass(frozen=True)
class MappingRun:
    """What appendix A's run gives after each timestep.

    Attributes
    ----------
    squared_error : (T,) array
        compute_error's sum for each timestep's wall points (m^2).
    counts : (T,) int array
        Wall points found at each timestep.
    true_distances : (P,) array
        Every wall point's true distance to the nearest wall (m), in the order found.
    poses : (T, 3) array
        The true pose (x, y, heading in degrees) of each measurement.
    """

    squared_error: NDArray[np.float64]
    counts: NDArray[np.int64]
    true_distances: NDArray[np.float64]
    poses: NDArray[np.float64]

    def after(self, timesteps: int) -> dict[str, float | int | None]:
        """The run cut after `timesteps`: the thesis's average error, the true RMS, samples."""
        n = int(np.sum(self.counts[:timesteps]))
        errors = self.true_distances[:n]
        return {
            "avg_error_m": float(np.sqrt(np.sum(self.squared_error[:timesteps])) / n) if n else None,
            "formula_rms_m": float(np.sqrt(np.sum(self.squared_error[:timesteps]) / n)) if n else None,
            "rms_m": float(np.sqrt(np.mean(errors**2))) if n else None,
            "samples": n,
        }


def appendix_run(timesteps: int, excitation: str, progress: Callable[[int], None] | None = None) -> MappingRun:
    """Appendix A.1's loop for `timesteps` iterations, "ideal" or "mls". Shorter runs are
    its prefixes (the run does not depend on how long it will be). `progress` is called with
    each timestep's index."""
    sequence = mls(MLS_ORDER) if excitation == "mls" else None
    threshold = MLS_THRESHOLD if sequence is not None else IDEAL_THRESHOLD
    controller = _Controller()
    squared, counts, distances, poses = [], [], [], []
    for step in range(timesteps):
        x, y, angle = controller.world
        source = appendix_source(x, y, angle)
        rirs = [rounded_rir(microphone, source) for microphone in appendix_microphones(x, y, angle)]
        if sequence is not None:
            rirs = [mls_rir(h, sequence) for h in rirs]
        walls = localize_reflectors(rirs, threshold)
        squared.append(compute_error(walls, x, y))
        counts.append(walls.shape[0])
        distances.append(true_distances(walls, x, y, angle))
        poses.append((x, y, angle))
        controller.update(walls)
        if progress is not None:
            progress(step)
    return MappingRun(np.array(squared), np.array(counts, dtype=np.int64), np.concatenate(distances), np.array(poses))
