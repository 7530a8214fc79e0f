"""Cramer-Rao bounds: how well an echo can be timed, and a wall located, by this array.

Timing (Quazi 1981; see the project's literature notes): an arrival of a known waveform in
white noise is timed no better than sigma_tau = 1 / (2 pi beta sqrt(SNR_mf)), beta the RMS
bandwidth (a flat band f1..f2: beta^2 = (f2^3 - f1^3) / (3 (f2 - f1))) and SNR_mf the
matched-filter SNR. For this project's pulse model, sinc(B (k - tau)) sampled, the same bound
is noise / (amplitude sqrt(I(B))) with I the Fisher information per sample (`pulse`).

Geometry: a wall (n, d) seen from the robot makes its image source at s - 2 (n . s + d) n,
heard at range |m_i - image| by microphone i. With independent range errors of sigma_r, the
Fisher information of the wall's offset and the normal's two angles is J^T J / sigma_r^2,
J the ranges' derivatives; the bound is its inverse.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.pulse import timing_information


def band_timing_crb_samples(snr_mf_db: float, band_hz: tuple[float, float], fs: float) -> float:
    """Timing bound (samples) of a flat-band arrival at matched-filter SNR `snr_mf_db`."""
    low, high = band_hz
    beta = np.sqrt((high**3 - low**3) / (3.0 * (high - low)))
    return float(fs / (2.0 * np.pi * beta * np.sqrt(10.0 ** (snr_mf_db / 10.0))))


def pulse_timing_crb_samples(amplitude: float, noise_sigma: float, bandwidth: float) -> float:
    """Timing bound (samples) of one arrival of the frontend's pulse model, amplitude
    `amplitude` over white noise of `noise_sigma` per sample, pulse bandwidth `bandwidth`."""
    return float(noise_sigma / (abs(amplitude) * np.sqrt(timing_information(bandwidth))))


def _ranges(offset: float, normal: NDArray[np.float64], array: ArrayGeometry) -> NDArray[np.float64]:
    image = array.source - 2.0 * (normal @ array.source + offset) * normal
    return np.linalg.norm(array.microphones - image, axis=1)


def wall_crb(normal: ArrayLike, offset_m: float, range_sigma_m: float,
             array: ArrayGeometry = DEFAULT_ARRAY) -> tuple[float, float]:
    """One look's bound on a wall (robot frame: unit `normal` towards the robot, `offset_m`
    from the array's origin) from four ranges of standard deviation `range_sigma_m`: the
    standard deviations of its offset (m) and of its normal's direction (rad, along the
    worse of the two directions it can tilt)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    u = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)

    def ranges(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        tilted = n + theta[1] * u + theta[2] * v
        return _ranges(offset_m + theta[0], tilted / np.linalg.norm(tilted), array)

    step = 1e-6
    jacobian = np.column_stack([(ranges(e) - ranges(-e)) / (2 * step) for e in np.eye(3) * step])
    bound = np.linalg.inv(jacobian.T @ jacobian) * range_sigma_m**2
    return float(np.sqrt(bound[0, 0])), float(np.sqrt(np.max(np.linalg.eigvalsh(bound[1:, 1:]))))
