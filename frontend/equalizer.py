"""Equalizing the transducer chain with its own direct sound.

The direct sound is the measured system response itself: the loudspeaker, the microphones and
the converters, seen over the array's fixed, known distances. Where it is not the pulse the
frontend models (sinc(B (k - tau)): a band-passed chain rings, a sweep's deconvolution leaves
its own shape), each channel is filtered by target / measured, with the target a sinc pulse at
the direct sound's own delay and amplitude over the band the chain passes, and the division
regularized where the chain passes little (Wiener). Every arrival goes through the same chain,
so every echo comes out as the pulse the frontend models, at its own time.

That pulse spans a band with sharp edges, so it rings: its sidelobes fall off only as one over
the distance, and the direct sound's, far the strongest arrival, still lie on echoes hundreds
of samples later. The direct sound alone, equalized, is known over the whole response, so its
ringing can be taken out (`Equalized.without_direct_ringing`).

The direct sound is measured on a window of BEFORE_SAMPLES + AFTER_SAMPLES samples, which cannot
tell the chain below one cycle over that window (689 Hz at 44.1 kHz). Where the chain has a low
edge (a band-pass: `passes_lowest` tells, below), that edge rings for milliseconds, past the
window: there the division restores what the window holds, not the chain, and the chain's slow
ringing is left on every later arrival, the direct sound's far the strongest. Through such a
chain the echoes are timed without that band (`Equalized.rirs`, the target tapered to zero below
it: the band carries less than a thousandth of the pulse's timing information); the diffuse
floor is measured with it added back (`Equalized.low_band`), as the threshold on that floor was
set, but for what lies below one or two cycles over the floor's own window (`peaks.LOCAL_WINDOW`
either side of an echo: 230 to 460 Hz, a raised cosine). That is no floor but a slow wander, the
chain's ringing after the direct sound and after every strong echo, and it lifted the floors of
the echoes near them: in `bench_real_rooms.py`'s hybrid rooms through a 100-8000 Hz chain (13
seeds) 42.7 % of the walls within 4 m were heard, with 1.95 usable observations a pose matching
no wall; without it 91.7 % and 0.13, as through 300-8000 Hz.

A chain that passes the lowest frequencies (a loudspeaker's low-pass alone) keeps them: there
they are the echoes' own, and taking them out costs walls (an exponential sweep through such a
loudspeaker heard 80 % of them, and 76 % without that band). A chain has a low edge where the
direct sound's window passes the lowest frequencies much less than its peak, or where the
whole response passes them much less than the window does: an edge below 689 Hz (20 or 50
Hz) passes the window's few samples nearly whole, but not the whole response, which holds the
ringing that makes up the difference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
from numpy.typing import NDArray

from frontend.peaks import LOCAL_WINDOW

#: The direct sound is taken this many samples before and after its arrival, the end tapered.
BEFORE_SAMPLES = 8
AFTER_SAMPLES = 56
#: The chain passes the band where the direct sound's spectrum is above this fraction of its
#: peak; the division is regularized by this fraction of the peak power.
PASSBAND_FRACTION = 0.1
REGULARIZATION = 1e-2
#: Below this frequency (cycles per sample: one cycle over the direct sound's window) the
#: target of a chain with a low edge falls to zero as a raised cosine.
RESOLVED_FREQUENCY = 1.0 / (BEFORE_SAMPLES + AFTER_SAMPLES)
#: The lowest frequencies (cycles per sample; 21.5 Hz at 44.1 kHz): a chain passes them where
#: the whole response holds at least LOWEST_PASSED of what the direct sound's window holds there.
LOWEST_FREQUENCY = 1.0 / 2048
LOWEST_PASSED = 0.3
#: The low band added back for the floors rises from zero at 0 Hz to whole at this frequency
#: (two cycles over the floor's window), as a raised cosine: half at one cycle over it. A
#: sharp edge there would lay its own ringing over the whole response.
FLOOR_FREQUENCY = 1.0 / LOCAL_WINDOW


@dataclass(frozen=True, eq=False)
class Equalized:
    """RIRs equalized with their own direct sound.

    Attributes
    ----------
    rirs : (M, N) array
        Each channel's chain equalized to a sinc pulse, without the band below
        RESOLVED_FREQUENCY where the chain has a low edge.
    bandwidth : float
        That pulse's bandwidth B, as a fraction of the Nyquist band.
    direct : (M, N) array
        The direct sound alone (the samples the equalizer measured it on), equalized the same
        way: its pulse and its ringing over the whole response.
    low_band : (M, N) array or None
        Where the chain has a low edge, the band below RESOLVED_FREQUENCY that `rirs` leaves
        out, of everything but the direct sound's window (None: nothing left out).
    pulse_spectrum : (K,) array
        The equalized pulse's spectrum over the first K bins of an N-point transform (real:
        the pulse is symmetric), 1 where the chain passed the target whole: its shape beyond
        the model's support (`frontend.sidelobes`).
    """

    rirs: NDArray[np.float64]
    bandwidth: float
    direct: NDArray[np.float64]
    low_band: NDArray[np.float64] | None
    pulse_spectrum: NDArray[np.float64]

    def without_direct_ringing(self, delays: NDArray[np.float64], kept: int) -> NDArray[np.float64]:
        """The equalized RIRs less the direct sound's ringing, except within `kept` samples of
        its arrival at each channel's `delays` (samples), where the direct sound stays whole."""
        ringing = self.direct.copy()
        for channel, delay in enumerate(delays):
            centre = int(np.rint(delay))
            ringing[channel, max(centre - kept, 0) : centre + kept + 1] = 0.0
        return self.rirs - ringing


def equalize(rirs: NDArray[np.float64], direct_delays: NDArray[np.float64]) -> Equalized:
    """The RIRs (M, N) with each channel's chain equalized to a sinc pulse, given each channel's
    direct-sound delay (samples): the pulse of every channel is put where `aligned_delays`
    puts its direct sound."""
    m, n = rirs.shape
    # in single precision, as the deconvolution (`frontend.mls.deconvolve`)
    spectra = scipy.fft.rfft(rirs.astype(np.float32), axis=1)
    frequency = np.fft.rfftfreq(n)  # cycles per sample, 0 .. 0.5
    window = np.zeros((m, n), dtype=np.float32)
    taper = np.hanning(2 * AFTER_SAMPLES)[AFTER_SAMPLES:]
    for channel, delay in enumerate(direct_delays):
        start = max(int(np.floor(delay)) - BEFORE_SAMPLES, 0)
        stop = min(int(np.floor(delay)) + AFTER_SAMPLES, n)
        shape = np.ones(stop - start)
        tail = stop - (int(np.floor(delay)))
        shape[-tail:] = taper[:tail]
        window[channel, start:stop] = rirs[channel, start:stop] * shape
    direct = scipy.fft.rfft(window, axis=1)
    power = np.abs(direct) ** 2
    mean_power = np.mean(power, axis=0)
    passes = mean_power >= PASSBAND_FRACTION**2 * mean_power.max()
    passed = int(np.flatnonzero(passes)[-1]) + 1  # the target's bins: none above the band's top
    bandwidth = min(2.0 * float(frequency[passed - 1]), 1.0)
    amplitude = np.sqrt(power.max(axis=1, keepdims=True))
    delays = aligned_delays(direct[:, :passed], np.asarray(direct_delays, dtype=np.float64), n)[:, None]
    target = (amplitude / bandwidth) * _delay_spectrum(delays, passed, n)
    regularized = power[:, :passed] + REGULARIZATION * power.max(axis=1, keepdims=True)
    gain = target * np.conj(direct[:, :passed]) / regularized
    # what the division makes of the direct sound: the target, softened where the chain passes little
    pulse = np.mean(power[:, :passed] / regularized, axis=0)
    # the bins above are zero: irfft pads them
    gain = gain.astype(np.complex64)
    heard, alone = spectra[:, :passed] * gain, direct[:, :passed] * gain
    if passes_lowest(spectra, direct, frequency, mean_power):  # no low edge: the window holds the chain's low band
        out = scipy.fft.irfft(np.concatenate([heard, alone]), n, axis=1).astype(np.float64)
        return Equalized(out[:m], bandwidth, out[m:], None, pulse)
    resolved = 0.5 - 0.5 * np.cos(np.pi * np.minimum(frequency[:passed] / RESOLVED_FREQUENCY, 1.0))
    low = np.flatnonzero(resolved < 1.0)[-1] + 1  # the low band's bins
    heard[:, :low] *= resolved[:low]
    alone[:, :low] *= resolved[:low]
    out = scipy.fft.irfft(np.concatenate([heard, alone]), n, axis=1).astype(np.float64)
    # the low band from its slow wander up, but the direct sound's window's (its bins alone:
    # the rest is zero)
    floor_band = 0.5 - 0.5 * np.cos(np.pi * np.minimum(frequency[:low] / FLOOR_FREQUENCY, 1.0))
    left = (spectra[:, :low] - direct[:, :low]) * gain[:, :low] * (1.0 - resolved[:low]) * floor_band
    low_band = scipy.fft.irfft(left, n, axis=1).astype(np.float64)
    return Equalized(out[:m], bandwidth, out[m:], low_band, pulse * resolved)


def passes_lowest(spectra: NDArray[np.complex64], direct: NDArray[np.complex64], frequency: NDArray[np.floating],
                  mean_power: NDArray[np.floating]) -> bool:
    """Whether the chain passes the lowest frequencies, from the spectra of the whole
    responses and of their direct sounds' windows (`frequency` their bins, cycles per sample;
    `mean_power` the windows' power over the channels): the window's spectrum at 0 Hz is at
    least PASSBAND_FRACTION of its peak power, and the whole response holds at least
    LOWEST_PASSED of what the window holds below LOWEST_FREQUENCY (bin 0 left out: an MLS-15
    passes 0 Hz some 180 times weaker than any other frequency, and its deconvolution's noise
    is that much stronger there)."""
    if mean_power[0] < PASSBAND_FRACTION * mean_power.max():
        return False
    lowest = slice(1, max(int(np.searchsorted(frequency, LOWEST_FREQUENCY)), 1))
    if lowest.stop <= lowest.start:  # too short a response to tell: the window's test alone
        return True
    return bool(np.mean(np.abs(spectra[:, lowest])) >= LOWEST_PASSED * np.mean(np.abs(direct[:, lowest])))


def aligned_delays(spectra: NDArray[np.complex128], delays: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The direct sound's delays (samples) with their differences measured without a pulse
    model: every channel hears the same chain, so the phase of its spectrum (`spectra`, the
    first bins of an n-point transform) against the first channel's falls by 2 pi f times their
    difference in delay, fitted by least squares weighted by the cross-spectrum's magnitude
    (each channel first turned back by its whole samples, so the phase stays within pi). The
    mean of `delays` is kept: a pulse model's fit of a pulse not its own is off by a part that
    changes with where between samples each channel's pulse falls, and the equalizer would
    lay that part on every echo of the channel."""
    whole = np.floor(delays)
    frequency = np.arange(spectra.shape[1]) / n
    turned = spectra * np.exp(2j * np.pi * frequency[None, :] * (whole - whole[0])[:, None])
    cross = turned * np.conj(turned[0])[None, :]
    weight = np.abs(cross)
    # phase = -2 pi f d: d by least squares through the origin
    slope = np.sum(weight * frequency * np.angle(cross), axis=1) / np.maximum(np.sum(weight * frequency**2, axis=1), 1e-300)
    relative = whole - whole[0] - slope / (2.0 * np.pi)
    return relative + np.mean(delays - relative)


#: `_delay_spectrum` takes the exponential at this many bins a block and once a block.
RAMP_BLOCK = 64


def _delay_spectrum(delays: NDArray[np.float64], n_bins: int, n: int) -> NDArray[np.complex128]:
    """exp(-2 pi i k delay / n) for bins k = 0 .. n_bins - 1, one row per delay (M, 1): as the
    product of the exponential at the block's first bin and at the bin within the block, a
    few rounding units from the exponential taken at every bin (which costs half of
    `equalize`), far below the single precision the filter is applied in."""
    blocks = -(-n_bins // RAMP_BLOCK)
    coarse = np.exp(-2j * np.pi * delays * (RAMP_BLOCK * np.arange(blocks)) / n)  # (M, blocks)
    fine = np.exp(-2j * np.pi * delays * np.arange(RAMP_BLOCK) / n)  # (M, RAMP_BLOCK)
    return (coarse[:, :, None] * fine[:, None, :]).reshape(len(delays), -1)[:, :n_bins]
