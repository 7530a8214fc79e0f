"""What the microphones record: an excitation played through the true RIRs, plus noise."""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError
from sim.validation import finite_array


def periodic_recording(excitation: ArrayLike, rirs: ArrayLike) -> NDArray[np.float64]:
    """The steady-state recording of one period of a periodic excitation, per channel.

    With the excitation repeating every N samples and the RIR shorter than N, one period of
    the recording after the first is the circular convolution of one period with the RIR
    (thesis eq. 2.6 read the other way). It is computed as the linear convolution at a fast
    FFT length (N = 2^m - 1 factors badly) with the tail past N folded back onto the start.

    Parameters
    ----------
    excitation : (N,) array
        One period of the excitation signal.
    rirs : (M, L) array
        One RIR per channel, L <= N.

    Returns
    -------
    (M, N) array
    """
    x = finite_array(excitation, "excitation")
    h = np.atleast_2d(finite_array(rirs, "RIRs"))
    if x.ndim != 1 or x.size < 2:
        raise SimulationError("the excitation must be one period: a 1-D signal of at least 2 samples")
    period = x.size
    last = _last_nonzero(h)
    if last >= period:
        raise SimulationError(
            f"the excitation period ({period} samples) is shorter than the RIR ({last + 1} samples): "
            "the tail would time-alias onto the start; use a longer sequence"
        )
    if last < 0:
        return np.zeros((h.shape[0], period))
    length = scipy.fft.next_fast_len(period + last, real=True)
    spectrum = np.fft.rfft(h[:, : last + 1], n=length, axis=1) * _spectrum(x.tobytes(), length)[None, :]
    linear = np.fft.irfft(spectrum, n=length, axis=1)
    recording = linear[:, :period].copy()
    recording[:, :last] += linear[:, period : period + last]
    return recording


def fold_to_period(rirs: ArrayLike, period: int) -> NDArray[np.float64]:
    """RIRs longer than an excitation's period folded onto it, h[k] + h[k + N] + ...: what a
    steady-state periodic measurement of a long room response records (time aliasing)."""
    h = np.atleast_2d(np.asarray(rirs, dtype=np.float64))
    if h.shape[1] <= period:
        return h
    padded = np.zeros((h.shape[0], -(-h.shape[1] // period) * period))
    padded[:, : h.shape[1]] = h
    return padded.reshape(h.shape[0], -1, period).sum(axis=1)


@functools.lru_cache(maxsize=8)
def _spectrum(signal_bytes: bytes, length: int) -> NDArray[np.complex128]:
    spectrum = np.fft.rfft(np.frombuffer(signal_bytes, dtype=np.float64), n=length)
    spectrum.setflags(write=False)
    return spectrum


def add_noise(
    recording: ArrayLike, snr_db: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """`recording` plus white Gaussian noise at `snr_db` (recording power over noise power).

    The noise power is set per channel from that channel's mean square.
    """
    y = np.atleast_2d(finite_array(recording, "recording"))
    if not np.isfinite(snr_db):
        raise SimulationError(f"the SNR must be a finite number of dB, got {snr_db}")
    power = np.mean(y**2, axis=1, keepdims=True)
    if np.any(power == 0):
        raise SimulationError("cannot set an SNR on a silent channel")
    sigma = np.sqrt(power / 10.0 ** (snr_db / 10.0))
    return y + sigma * rng.standard_normal(y.shape)


def record(
    rirs: ArrayLike,
    excitation: ArrayLike | None,
    *,
    snr_db: float | None = None,
    rng: np.random.Generator | None = None,
) -> NDArray[np.float64]:
    """One measurement: the periodic recording of `excitation`, or the RIRs themselves.

    `excitation=None` is the ideal excitation (an impulse): the recording is the true RIR.
    Noise is added when `snr_db` is given, and then `rng` is required.
    """
    h = np.atleast_2d(finite_array(rirs, "RIRs"))
    y = h.copy() if excitation is None else periodic_recording(excitation, h)
    if snr_db is None:
        return y
    if rng is None:
        raise SimulationError("adding noise needs a numpy random Generator (rng)")
    return add_noise(y, snr_db, rng)


def _last_nonzero(rirs: NDArray[np.float64]) -> int:
    nonzero = np.flatnonzero(np.any(rirs != 0, axis=0))
    return int(nonzero[-1]) if nonzero.size else -1
