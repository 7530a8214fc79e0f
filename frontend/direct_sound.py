"""The direct sound: where it arrives, the pulse shape it shows, the system's latency and the
speed of sound it implies.

The loudspeaker-microphone distances are fixed by the array, so the direct sound is found
where the geometry puts it (late by the system's latency: the converters' buffers, the
transducers' own delay, which a real chain always has), it is the cleanest pulse in every
channel (so the pulse bandwidth is measured on it), and its delays measure the latency and c:
t_i = L + d_i / c, the latency alone (c known) or both by least squares. The latency is
common to every arrival, so it comes out of every echo's delay.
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
    latency_samples : float
        How late the direct sound came against the geometry, c assumed (0 when the latency
        is not looked for).
    """

    delays_samples: NDArray[np.float64]
    bandwidth: float
    model_misfit: float
    latency_samples: float = 0.0


def measure_direct_sound(rirs: NDArray[np.float64], array: ArrayGeometry, fs: float, c: float,
                         max_latency_samples: int = 0) -> DirectSound:
    """Fit the direct sound of every channel near its expected arrival d_i fs / c, looked for
    up to `max_latency_samples` later (the strongest sample of each channel there: the direct
    sound is by far the loudest arrival)."""
    expected = array.direct_distances_m * fs / c
    coarse = 0.0
    if max_latency_samples > 0:
        reach = min(int(np.ceil(expected.max())) + max_latency_samples + DIRECT_SEARCH_SAMPLES + 1, rirs.shape[1])
        strongest = np.argmax(np.abs(rirs[:, :reach]), axis=1)
        coarse = float(np.median(strongest - expected))
        expected = expected + max(coarse, 0.0)
    peaks = np.empty(len(rirs), dtype=np.int64)
    for i, (channel, centre) in enumerate(zip(rirs, expected)):
        lo = max(int(np.floor(centre)) - DIRECT_SEARCH_SAMPLES, HALF_WIDTH + 1)
        hi = min(int(np.ceil(centre)) + DIRECT_SEARCH_SAMPLES + 1, channel.size - HALF_WIDTH - 1)
        if hi <= lo or channel[lo:hi].max() <= 0:
            raise AcousticSlamError(
                f"no direct sound in channel {i + 1} near sample {centre:.1f}: is the array geometry, "
                "the sample rate or the recording's start wrong, or is the recording all noise?"
            )
        peaks[i] = lo + int(np.argmax(channel[lo:hi]))
    bandwidth = estimate_bandwidth(rirs, peaks)
    width = rirs.shape[1]
    offsets = np.arange(len(rirs)) * width
    tau, amplitude, cost = fit_isolated(rirs.reshape(-1), (offsets + peaks).astype(np.float64), bandwidth)
    misfit = float(np.max(np.sqrt(cost / 3.0) / np.abs(amplitude)))
    delays = tau - offsets
    latency = float(np.mean(delays - array.direct_distances_m * fs / c)) if max_latency_samples > 0 else 0.0
    return DirectSound(delays_samples=delays, bandwidth=bandwidth, model_misfit=misfit, latency_samples=latency)


#: The direct sound supports a measured c only if the fit leaves at most this RMS residual
#: (samples): 0.02 samples is 0.16 mm of path. Microphones off their nominal places by a
#: millimetre leave some 0.1 sample, and would bend c by a percent (3 cm at a wall 3 m away).
SPEED_FIT_TOLERANCE_SAMPLES = 0.02


def estimate_speed_of_sound(direct_delays_samples: NDArray[np.float64], array: ArrayGeometry, fs: float,
                            with_latency: bool = False) -> tuple[float, float, float]:
    """Least-squares speed of sound (m/s) and latency (samples) from the direct-sound delays,
    and the fit's RMS residual (samples): d_i = c t_i through the origin, or t_i = L + d_i / c
    with the latency L free (the array's three distinct distances, 0.13 to 0.24 m, determine
    both)."""
    distances = array.direct_distances_m
    times = direct_delays_samples / fs
    if not with_latency:
        c = float(np.sum(distances**2) / np.sum(distances * times))
        latency = 0.0
    else:
        spread = distances - distances.mean()  # least squares in closed form: np.polyfit's line, cheaper
        slope = float(spread @ (times - times.mean()) / (spread @ spread))
        c, latency = 1.0 / slope, float((times.mean() - slope * distances.mean()) * fs)
    residual = direct_delays_samples - (latency + distances * fs / c)
    return c, latency, float(np.sqrt(np.mean(residual**2)))


def speed_of_sound_spread(residual_samples: float, array: ArrayGeometry, fs: float, c: float,
                          with_latency: bool = False) -> tuple[float, int]:
    """The relative standard error of `estimate_speed_of_sound`'s c (sigma_c / c) that delay
    errors as large as its fit's RMS `residual_samples` leave on it (microphones off their
    places, noise), and the fit's degrees of freedom left."""
    distances = array.direct_distances_m
    spread = float(np.sum((distances - distances.mean()) ** 2) if with_latency else np.sum(distances**2))
    freedom = distances.size - (2 if with_latency else 1)
    delay_sigma = residual_samples * np.sqrt(distances.size / max(freedom, 1)) / fs  # seconds, each delay
    return float(delay_sigma * c / np.sqrt(spread)), freedom
