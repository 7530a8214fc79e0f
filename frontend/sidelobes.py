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
from numpy.typing import NDArray

from frontend.pulse import HALF_WIDTH

#: How far (samples) the sinc's sidelobes are taken out: beyond, the sinc misfits the pulses
#: of real chains more than their sidelobes weigh (a longer reach timed walls worse).
SINC_REACH = 16
#: How far the tabulated pulse's are (through 300-8000 Hz: median wall direction error 0.084 ->
#: 0.069 deg against 16 samples, on 390 saved hybrid poses).
TABULATED_REACH = 64
#: The table holds the pulse at 1/TABLE_STEPS of a sample, over a period of TABLE_PERIOD
#: samples (its tail beyond half of it, a few ten-thousandths of its height, folds back).
TABLE_STEPS = 16
TABLE_PERIOD = 2048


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
        frequency = np.arange(size // 2 + 1) / TABLE_PERIOD  # cycles per sample
        top = (spectrum.size - 1) / n
        fine = np.where(frequency <= top, np.interp(frequency, np.arange(spectrum.size) / n, spectrum), 0.0)
        pulse = np.roll(np.fft.irfft(fine, size), size // 2)
        return cls(float(bandwidth), TABULATED_REACH, pulse / pulse[size // 2])

    def at(self, offsets: NDArray[np.float64]) -> NDArray[np.float64]:
        """The pulse at `offsets` (samples from its centre)."""
        if self.table is None:
            return np.sinc(self.bandwidth * offsets)
        grid = offsets * TABLE_STEPS + self.table.size // 2
        return np.interp(grid, np.arange(self.table.size), self.table)

    def summed(self, tau: NDArray[np.float64], amplitude: NDArray[np.float64], offsets: NDArray[np.int64],
               width: int) -> NDArray[np.float64]:
        """Every pulse's sidelobes (HALF_WIDTH < |k - round(tau)| <= reach) within its own row
        of a flat array of rows `width` long starting at `offsets`, summed into one flat array."""
        taps = np.concatenate([np.arange(-self.reach, -HALF_WIDTH), np.arange(HALF_WIDTH + 1, self.reach + 1)])
        row = np.searchsorted(offsets, np.rint(tau), side="right") - 1
        index = np.rint(tau).astype(np.int64)[:, None] + taps[None, :]
        values = amplitude[:, None] * self.at(index - tau[:, None])
        inside = (index >= offsets[row][:, None]) & (index < offsets[row][:, None] + width)
        return np.bincount(index[inside], weights=values[inside], minlength=offsets.size * width).astype(np.float64, copy=False)
