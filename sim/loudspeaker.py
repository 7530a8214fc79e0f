"""A loudspeaker that distorts: a Hammerstein model, the driver's own low-pass then a
memoryless polynomial, y = s + k s^2 + k s^3 with s the low-passed signal scaled to a peak of
one and k the distortion level (0.05: harmonics some 26 dB down at full drive). A memoryless
curve alone would leave a +-1 MLS untouched (its square is constant); the driver's inertia
that comes first is what makes an MLS measurement show distortion peaks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: The driver's low-pass: one pole at this frequency (Hz).
DRIVER_CUTOFF_HZ = 4000.0


def distorted(signal: NDArray[np.float64], fs: float, level: float, periodic: bool) -> NDArray[np.float64]:
    """What the loudspeaker radiates when driven with `signal` (one period, if `periodic`:
    the low-pass then wraps round, as in a steady-state measurement); `level` 0 is the
    driver's low-pass alone."""
    x = np.asarray(signal, dtype=np.float64)
    size = x.size if periodic else 2 * x.size
    frequency = np.fft.rfftfreq(size, 1.0 / fs)
    low_passed = np.fft.irfft(np.fft.rfft(x, size) / (1.0 + 1j * frequency / DRIVER_CUTOFF_HZ), size)[: x.size]
    s = low_passed / np.max(np.abs(low_passed))
    return s + level * s**2 + level * s**3
