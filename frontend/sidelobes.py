"""What a pulse lays beyond the model's support: its sidelobes.

Each arrival is fitted as A sinc(B (k - tau)) on the 5 samples nearest it (`frontend.pulse`).
A band-limited pulse rings past them onto its neighbours' supports, so the strong pulses'
sidelobes are taken out of the response before each pulse is fitted again
(`frontend.peaks.find_peaks_per_channel`). Unequalized, the sinc's own sidelobes are taken,
out to SINC_REACH samples. A chain equalized with its own direct sound (`frontend.equalizer`)
gives a pulse that is not the sinc beyond its support: the band the equalizer restored,
softened where the chain passes little (its division is regularized) and, through a
band-pass, without the band the direct sound cannot resolve. Its sidelobes then differ from
the sinc's by 1 to 5 % of the pulse within 20 samples, and an echo's equally strong neighbour
20 to 40 samples away bent its timing by some 0.02 to 0.05 samples. `Sidelobes.of_spectrum`
tabulates that pulse from its own spectrum, out to TABULATED_REACH samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
from numba import njit
from numpy.typing import NDArray

from frontend.pulse import HALF_WIDTH

#: How far (samples) the sinc's sidelobes are taken out: beyond, the sinc misfits the pulses
#: of real chains more than their sidelobes weigh (a longer reach timed walls worse).
SINC_REACH = 16
#: How far the tabulated pulse's are (through 300-8000 Hz: median wall direction error 0.084 ->
#: 0.069 deg against 16 samples, on 390 saved hybrid poses).
TABULATED_REACH = 64
#: The table holds the pulse at 1/TABLE_STEPS of a sample, over a period of TABLE_PERIOD
#: samples (its tail beyond half of it, a few ten-thousandths of its height, folds back; the
#: band's edge is then known to 1 / 1024 cycle a sample, which puts the sidelobes of a sharp-edged
#: band 0.2 % of the pulse's height off).
TABLE_STEPS = 16
TABLE_PERIOD = 1024


@dataclass(frozen=True, eq=False)
class Sidelobes:
    """The pulse beyond its model's support, as a function of the offset from its centre.

    Attributes
    ----------
    bandwidth : float
        The sinc model's B (fraction of the Nyquist band).
    reach : int
        Sidelobes are taken out to this many samples either side of the pulse.
    table : (TABLE_PERIOD * TABLE_STEPS,) array, optional
        The pulse (1 at its centre) at offsets (i - len/2) / TABLE_STEPS; None: the sinc.
    """

    bandwidth: float
    reach: int = SINC_REACH
    table: NDArray[np.float64] | None = None

    @classmethod
    def of_spectrum(cls, spectrum: NDArray[np.float64], n: int, bandwidth: float) -> Sidelobes:
        """The zero-phase pulse whose spectrum over bins 0, 1, ... of an n-point transform is the
        real `spectrum` (zero above it), tabulated: the spectrum taken at the table's bins, one
        every n / TABLE_PERIOD of them (interpolated where n is not a multiple of TABLE_PERIOD)."""
        size = TABLE_PERIOD * TABLE_STEPS
        fine = np.zeros(size // 2 + 1)
        if n % TABLE_PERIOD == 0:  # the table's bins are among the spectrum's
            coarse = spectrum[:: n // TABLE_PERIOD]
            fine[: coarse.size] = coarse
        else:
            frequency = np.arange(fine.size) / TABLE_PERIOD  # cycles per sample
            inside = frequency <= (spectrum.size - 1) / n
            fine[inside] = np.interp(frequency[inside], np.arange(spectrum.size) / n, spectrum)
        pulse = np.roll(scipy.fft.irfft(fine, size), size // 2)
        return cls(float(bandwidth), TABULATED_REACH, pulse / pulse[size // 2])

    def at(self, offsets: NDArray[np.float64]) -> NDArray[np.float64]:
        """The pulse at `offsets` (samples from its centre), as `summed` takes it."""
        x = np.asarray(offsets, dtype=np.float64)
        return _pulse_at_all(x.reshape(-1), float(self.bandwidth), self._table()).reshape(x.shape)

    def _table(self) -> NDArray[np.float64]:
        return np.zeros(0) if self.table is None else self.table

    def summed(self, tau: NDArray[np.float64], amplitude: NDArray[np.float64], offsets: NDArray[np.int64],
               width: int) -> NDArray[np.float64]:
        """Every pulse's sidelobes (HALF_WIDTH < |k - round(tau)| <= reach) within its own row
        of a flat array of rows `width` long starting at `offsets`, summed into one flat array."""
        out = np.zeros(offsets.size * width)
        _add_sidelobes(np.asarray(tau, dtype=np.float64), np.asarray(amplitude, dtype=np.float64),
                       np.asarray(offsets, dtype=np.int64), int(width), int(self.reach), float(self.bandwidth),
                       self._table(), out)
        return out


@njit(cache=True)
def _pulse_at(x, bandwidth, table):
    """The pulse at offset x: the sinc's where `table` is empty, else the table's, linear
    between its steps (0 off its ends)."""
    if table.size == 0:
        if x == 0.0:
            return 1.0
        return np.sin(np.pi * bandwidth * x) / (np.pi * bandwidth * x)
    position = x * TABLE_STEPS + table.size // 2
    i = int(np.floor(position))
    if i < 0 or i + 1 >= table.size:
        return 0.0
    w = position - i
    return (1.0 - w) * table[i] + w * table[i + 1]


@njit(cache=True)
def _pulse_at_all(x, bandwidth, table):
    out = np.empty(x.size)
    for j in range(x.size):
        out[j] = _pulse_at(x[j], bandwidth, table)
    return out


@njit(cache=True)
def _add_sidelobes(tau, amplitude, offsets, width, reach, bandwidth, table, out):
    """`Sidelobes.summed` into `out`, each pulse as `_pulse_at` takes it."""
    for p in range(tau.size):
        centre = int(np.rint(tau[p]))
        row = np.searchsorted(offsets, centre, side="right") - 1
        low, high = offsets[row], offsets[row] + width
        for tap in range(-reach, reach + 1):
            if abs(tap) <= HALF_WIDTH:
                continue
            k = centre + tap
            if k < low or k >= high:
                continue
            out[k] += amplitude[p] * _pulse_at(k - tau[p], bandwidth, table)
