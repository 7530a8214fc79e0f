"""The exponential sine sweep (Farina 2000) and its deconvolution, beside the MLS.

x(t) = sin(2 pi f1 L (exp(t / L) - 1)), L = T / ln(f2 / f1). Its inverse filter is the sweep
reversed in time with an envelope falling 6 dB an octave, exp(-t / L), scaled so that the
sweep through it is a unit pulse. A loudspeaker's harmonic distortion of order k comes out of
the deconvolution L ln(k) earlier than the linear response: before the direct sound, where it
cannot be taken for an echo. (An MLS spreads the same distortion over the whole response as
spikes that look like echoes.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.fft import irfft, next_fast_len, rfft
from scipy.signal import fftconvolve

from frontend.errors import AcousticSlamError

#: Raised-cosine fades at the ends of the sweep (s), against the clicks of a hard start.
FADE_S = 0.01


@dataclass(frozen=True, eq=False)
class Sweep:
    """One exponential sweep and its inverse filter.

    Attributes
    ----------
    signal : (N,) array
        What the loudspeaker plays.
    inverse : (N,) array
        The inverse filter: `signal` convolved with it is a unit pulse at sample N - 1.
    rate : float
        L (s): harmonic k arrives L ln(k) before the linear response.
    fs : float
    """

    signal: NDArray[np.float64]
    inverse: NDArray[np.float64]
    rate: float
    fs: float

    def harmonic_lead_samples(self, order: int) -> float:
        """How many samples before the linear response harmonic `order` comes out."""
        return float(self.rate * np.log(order) * self.fs)


def exponential_sweep(low_hz: float, high_hz: float, duration_s: float, fs: float) -> Sweep:
    """A sweep from `low_hz` to `high_hz` over `duration_s` at `fs`, with its inverse."""
    if not (0.0 < low_hz < high_hz <= fs / 2) or duration_s <= 2 * FADE_S:
        raise AcousticSlamError(f"a sweep needs 0 < f1 < f2 <= fs / 2 and a duration over {2 * FADE_S} s")
    n = int(round(duration_s * fs))
    t = np.arange(n) / fs
    rate = duration_s / np.log(high_hz / low_hz)
    signal = np.sin(2.0 * np.pi * low_hz * rate * (np.exp(t / rate) - 1.0))
    fade = int(FADE_S * fs)
    window = np.ones(n)
    window[:fade] = 0.5 - 0.5 * np.cos(np.pi * np.arange(fade) / fade)
    window[n - fade:] = window[:fade][::-1]
    signal *= window
    inverse = signal[::-1] * np.exp(-t / rate)
    peak = np.max(fftconvolve(signal, inverse))
    return Sweep(signal, inverse / peak, float(rate), float(fs))


def deconvolve_sweep(recording: ArrayLike, sweep: Sweep, rir_samples: int) -> NDArray[np.float64]:
    """The linear impulse responses (M, rir_samples) from recordings of the sweep (M, K),
    K >= N: the recording through the inverse filter, from sample N - 1 on (the harmonics
    lie before it and are left out)."""
    y = np.atleast_2d(np.asarray(recording, dtype=np.float64))
    n = sweep.signal.size
    if y.shape[1] < n:
        raise AcousticSlamError(f"a sweep recording must hold the whole sweep ({n} samples), got {y.shape[1]}")
    # output sample n - 1 + j draws on recorded samples j .. n - 1 + j alone: a circular
    # convolution as long as the samples kept holds them without wrapping round
    available = min(rir_samples, y.shape[1])
    kept = n - 1 + available
    size = next_fast_len(kept, real=True)
    spectrum = rfft(y[:, :kept], size, axis=1) * rfft(sweep.inverse, size)[None, :]
    out = np.zeros((y.shape[0], rir_samples))
    out[:, :available] = irfft(spectrum, size, axis=1)[:, n - 1 : kept]
    return out
