"""The direct sound: where it arrives, the pulse shape it shows, the speed of sound it implies.

The loudspeaker-microphone distances are fixed by the array, so the direct sound is found
where the geometry puts it, it is the cleanest pulse in every channel (so the pulse bandwidth
is measured on it), and its delays measure c: c = sum(d_i^2) / sum(d_i t_i) is the
least-squares fit of d_i = c t_i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from frontend.array import ArrayGeometry
from frontend.errors import AcousticSlamError
from frontend.pulse import HALF_WIDTH, estimate_bandwidth, fit_isolated

#: How far (samples) from its expected time the direct sound may arrive (a few % error in c).
DIRECT_SEARCH_SAMPLES = 4


@dataclass(frozen=True, eq=False)
class DirectSound:
    """The direct sound of every channel.

    Attributes
    ----------
    delays_samples : (M,) array
        Arrival in each channel (samples).
    bandwidth : float
        The pulse bandwidth B they share.
    model_misfit : float
        How far the pulse model is from the measured pulse: the largest RMS fit residual of a
        channel's direct sound over its amplitude (0 for Peterson's pulse).
    """

    delays_samples: NDArray[np.float64]
    bandwidth: float
    model_misfit: float


def measure_direct_sound(rirs: NDArray[np.float64], array: ArrayGeometry, fs: float, c: float) -> DirectSound:
    """Fit the direct sound of every channel near its expected arrival d_i fs / c."""
    expected = array.direct_distances_m * fs / c
    peaks = np.empty(len(rirs), dtype=np.int64)
    for i, (channel, centre) in enumerate(zip(rirs, expected)):
        lo = max(int(np.floor(centre)) - DIRECT_SEARCH_SAMPLES, HALF_WIDTH + 1)
        hi = min(int(np.ceil(centre)) + DIRECT_SEARCH_SAMPLES + 1, channel.size - HALF_WIDTH - 1)
        if hi <= lo or channel[lo:hi].max() <= 0:
            raise AcousticSlamError(
                f"no direct sound in channel {i + 1} near sample {centre:.1f}: is the array geometry, "
                "the sample rate or the recording's start wrong?"
            )
        peaks[i] = lo + int(np.argmax(channel[lo:hi]))
    bandwidth = estimate_bandwidth(rirs, peaks)
    width = rirs.shape[1]
    offsets = np.arange(len(rirs)) * width
    tau, amplitude, cost = fit_isolated(rirs.reshape(-1), (offsets + peaks).astype(np.float64), bandwidth)
    misfit = float(np.max(np.sqrt(cost / 3.0) / np.abs(amplitude)))
    return DirectSound(delays_samples=tau - offsets, bandwidth=bandwidth, model_misfit=misfit)


def estimate_speed_of_sound(direct_delays_samples: NDArray[np.float64], array: ArrayGeometry, fs: float) -> float:
    """Least-squares speed of sound (m/s) from the direct-sound delays."""
    distances = array.direct_distances_m
    times = direct_delays_samples / fs
    return float(np.sum(distances**2) / np.sum(distances * times))
