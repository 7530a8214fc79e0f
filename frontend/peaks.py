"""Echo peaks in one RIR with sub-sample timing (thesis section 3.4, appendix B.3-B.4).

Three estimators behind `find_peaks`:

- BASELINE: the maximum sample (the thesis's baseline, quantisation RMS 1/sqrt(12) sample).
- QUADRATIC: the thesis's least-squares parabola over the >= 3 consecutive samples around
  the maximum that stay above the threshold and fall away from it.
- DEFAULT: a least-squares fit of the band-limited pulse sinc(B (k - tau)) (thesis eq. 2.3),
  which has no interpolation bias; B is measured on the strongest (direct-sound) peak.

Detection is the same for all three: local maxima above a threshold set from the measured
noise floor (a robust spread of the samples past the search range), never from a fixed
level, and not within the sidelobes of a much stronger peak.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from frontend.errors import AcousticSlamError
from frontend.pulse import (HALF_WIDTH, estimate_bandwidth, fit_isolated, fit_pulses, refit_with, refit_without, sinc_rows,
                            within_reach)
from frontend.sidelobes import Sidelobes

#: Detection threshold in robust standard deviations of the noise floor: with Gaussian noise
#: the chance that one of 30 000 noise samples passes 6 sigma is about 3e-5.
NOISE_SIGMAS = 6.0
#: Below this fraction of the strongest sample nothing counts as a peak (noiseless RIRs).
RELATIVE_FLOOR = 1e-4
#: A local maximum within SIDELOBE_SAMPLES of a much stronger peak, below twice that peak's
#: sidelobe envelope (the measured sidelobe level falling as 1 / distance), is taken for its
#: sidelobe; a pulse without sidelobes (Peterson's) drops nothing.
SIDELOBE_SAMPLES = 8
#: Pulses whose tails stay below this fraction of their peak count as free of sidelobes;
#: for them the fit's residual is searched again for arrivals hidden beside stronger ones.
NO_SIDELOBES = 1e-3
#: Near an arrival the map predicts, peaks count from this many noise sigmas, within this
#: many samples of the prediction.
EXPECTED_SIGMAS = 3.0
EXPECTED_WINDOW = 4
RESIDUAL_ROUNDS = 2
#: A fit leaving more residual energy than HIDDEN_SIGMAS^2 noise variances and
#: (HIDDEN_FRACTION x amplitude)^2 may hide an arrival beside it.
HIDDEN_SIGMAS = 4.0
HIDDEN_FRACTION = 1e-4
#: A pulse that rings (a band-limited chain's sinc) is fitted again this many times with its
#: neighbours' sidelobes taken out (`frontend.sidelobes`).
SIDELOBE_ROUNDS = 1
#: Only the sidelobes of pulses above this many noise sigmas are taken out: a sinc's sidelobes
#: (at most a fifth of the pulse for B = 0.5) then stand four sigmas out of the noise. Taking
#: out the weaker pulses' too doubled the factor graph's wall error at 10 dB.
SIDELOBE_SIGMAS = 20.0


class PeakMethod(enum.Enum):
    """How a peak is timed: the maximum sample, the thesis's parabola, or this project's pulse fit."""

    BASELINE = "baseline"
    QUADRATIC = "quadratic"
    DEFAULT = "default"


@dataclass(frozen=True, eq=False)
class Peaks:
    """Peaks found in one RIR, in order of arrival.

    Attributes
    ----------
    delays_samples : (P,) array
        Arrival times in samples (sample k is time k / fs).
    amplitudes : (P,) array
        Peak amplitudes (the fitted pulse amplitude for DEFAULT, else the sample value).
    threshold : float
        The detection threshold used.
    noise_sigma : float
        The noise floor it was derived from (robust standard deviation of the samples).
    bandwidth : float or None
        The pulse bandwidth B used by DEFAULT.
    fit_residuals : (P,) array or None
        DEFAULT's residual energy of each pulse fit over its 5 samples (a model-error gauge).
    local_floors : (P,) array or None
        DEFAULT's floor around each peak (see `local_floor`).
    """

    delays_samples: NDArray[np.float64]
    amplitudes: NDArray[np.float64]
    threshold: float
    noise_sigma: float
    bandwidth: float | None = None
    fit_residuals: NDArray[np.float64] | None = None
    local_floors: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.delays_samples.size)


#: The noise floor is measured on at most this many samples (evenly strided) past the search.
NOISE_SAMPLES = 1024


def noise_sigma(samples: NDArray[np.float64]) -> NDArray[np.float64]:
    """Robust standard deviation (1.4826 x median absolute deviation) along the last axis,
    measured on about NOISE_SAMPLES evenly strided samples."""
    if samples.shape[-1] == 0:
        return np.zeros(samples.shape[:-1])
    strided = samples[..., :: max(1, samples.shape[-1] // NOISE_SAMPLES)]
    # about the median: the exact MLS deconvolution keeps the noise's own mean, a constant
    # offset as large as the noise per sample
    centre = _median(strided)
    return 1.4826 * _median(np.abs(strided - centre[..., None]))


def _median(samples: NDArray[np.float64]) -> NDArray[np.float64]:
    """np.median along the last axis, by one partition (half the time of np.median here)."""
    n = samples.shape[-1]
    middle = np.partition(samples, [(n - 1) // 2, n // 2], axis=-1)
    return 0.5 * (middle[..., (n - 1) // 2] + middle[..., n // 2])


def noise_floors(rirs: NDArray[np.float64], search_end: int) -> list[float]:
    """Noise sigma of each row, measured on its last quarter past `search_end` (where a
    measured RIR has decayed into the noise), or on the whole row when fewer than 1024 samples
    lie past the search (a conservative over-estimate where echoes remain)."""
    width = rirs.shape[1]
    if width - search_end < 1024:
        return [float(v) for v in noise_sigma(rirs)]
    start = max(search_end, width - max((width - search_end) // 4, 1024))
    return [float(v) for v in noise_sigma(rirs[:, start:])]


def detection_threshold(noise: float, rir: NDArray[np.float64], sigmas: float = NOISE_SIGMAS) -> float:
    """`sigmas` noise sigmas, and at least RELATIVE_FLOOR of the strongest sample."""
    return max(sigmas * noise, RELATIVE_FLOOR * float(np.max(np.abs(rir))))


def local_maxima(
    rir: NDArray[np.float64], threshold: float, start: int, end: int, sidelobe_level: float = 0.0
) -> NDArray[np.int64]:
    """Indices k in [start, end) with rir[k] > threshold, rir[k] > rir[k-1], rir[k] >= rir[k+1],
    kept at least HALF_WIDTH + 1 samples from both ends, sidelobes of stronger peaks removed."""
    lo = max(start, HALF_WIDTH + 1)
    hi = min(end, rir.size - HALF_WIDTH - 1)
    if hi <= lo:
        return np.zeros(0, dtype=np.int64)
    centre = rir[lo:hi]
    is_peak = (centre > threshold) & (centre > rir[lo - 1 : hi - 1]) & (centre >= rir[lo + 1 : hi + 1])
    index = np.flatnonzero(is_peak) + lo
    if index.size < 2 or sidelobe_level < NO_SIDELOBES:
        return index
    return index[~_in_sidelobes(rir[index].astype(np.float64), index, float(sidelobe_level))]


@njit(cache=True)
def _in_sidelobes(values, index, sidelobe_level):
    """Which of the sorted peaks lie under twice the sidelobe envelope of another within
    SIDELOBE_SAMPLES: a sinc's sidelobes fall as 1 / distance, so the measured level (at 3
    samples and beyond) is scaled that way, with a margin of 2 for several peaks' adding up."""
    n = index.size
    dominated = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for k in range(i + 1, n):  # pairs in both directions, nearest first
            distance = index[k] - index[i]
            if distance > SIDELOBE_SAMPLES:
                break
            envelope = 2.0 * sidelobe_level * 3.0 / max(distance, 2.0)
            dominated[i] = dominated[i] or envelope * values[k] > values[i]
            dominated[k] = dominated[k] or envelope * values[i] > values[k]
    return dominated


def sidelobe_level(rir: NDArray[np.float64], peak: int) -> float:
    """Largest |sample| 3 to SIDELOBE_SAMPLES samples either side of the isolated `peak`, as a
    fraction of the peak: 0 for Peterson's truncated pulse, about 0.1 for a full-band sinc."""
    ring = np.concatenate([rir[max(peak - SIDELOBE_SAMPLES, 0) : max(peak - HALF_WIDTH, 0)], rir[peak + HALF_WIDTH + 1 : peak + SIDELOBE_SAMPLES + 1]])
    return float(np.max(np.abs(ring)) / abs(rir[peak])) if ring.size else 0.0


def quadratic_vertex(samples: NDArray[np.float64]) -> float:
    """Vertex of the least-squares parabola through samples at x = 0, 1, ... (thesis B.4)."""
    x = np.arange(samples.size, dtype=np.float64)
    design = np.stack([x**2, x, np.ones_like(x)], axis=1)
    c0, c1, _ = np.linalg.lstsq(design, samples, rcond=None)[0]
    return float(-c1 / (2.0 * c0))


def quadratic_window(rir: NDArray[np.float64], peak: int, floor: float) -> tuple[int, int]:
    """The run [left, right] around `peak` that stays >= `floor` and falls away from the peak
    on both sides (thesis B.3's left and right searches)."""
    left = peak
    while left - 1 >= 0 and rir[left - 1] >= floor and rir[left] > rir[left - 1]:
        left -= 1
    right = peak
    while right + 1 < rir.size and rir[right + 1] >= floor and rir[right] > rir[right + 1]:
        right += 1
    return left, right


def _quadratic_delays(rir: NDArray[np.float64], index: NDArray[np.int64], floor: float) -> NDArray[np.float64]:
    delays = np.empty(index.size)
    for i, peak in enumerate(index):
        left, right = quadratic_window(rir, int(peak), floor)
        if right - left + 1 < 3:  # too few samples above the floor: the 3 around the maximum
            left, right = int(peak) - 1, int(peak) + 1
        delays[i] = left + quadratic_vertex(rir[left : right + 1])
    return delays


@njit(cache=True)
def _vertex_offset(alpha: float, beta: float, gamma: float) -> float:
    """Where the parabola through samples alpha, beta, gamma (at -1, 0, 1) peaks, within half
    a sample of 0 (0 where they do not curve down)."""
    curvature = alpha - 2.0 * beta + gamma
    offset = 0.5 * (alpha - gamma) / curvature if curvature < 0 else 0.0
    return min(max(offset, -0.5), 0.5)


@njit(cache=True)
def _three_point_delays(rir, index):
    """The three-point vertex of each local maximum `index` of `rir` (samples)."""
    delays = np.empty(index.size)
    for i in range(index.size):
        k = index[i]
        delays[i] = k + _vertex_offset(rir[k - 1], rir[k], rir[k + 1])
    return delays


def find_peaks(
    rir: ArrayLike,
    method: PeakMethod = PeakMethod.DEFAULT,
    *,
    start: int = 0,
    end: int | None = None,
    threshold: float | None = None,
    bandwidth: float | None = None,
) -> Peaks:
    """Peaks of one RIR between samples `start` and `end`, timed by `method`.

    Parameters
    ----------
    rir : (N,) array
    method : PeakMethod
    start, end : int
        The search range in samples (end exclusive; default the whole RIR).
    threshold : float, optional
        Detection threshold; by default set from the noise floor past `end`.
    bandwidth : float, optional
        Pulse bandwidth B for DEFAULT; by default fitted on the RIR's strongest peak.
    """
    h = np.asarray(rir, dtype=np.float64)
    if h.ndim != 1:
        raise AcousticSlamError(f"find_peaks takes one RIR (a 1-D array), got shape {h.shape}")
    return find_peaks_per_channel(h[None, :], method, start=start, end=end, threshold=threshold, bandwidth=bandwidth)[0]


def find_peaks_per_channel(
    rirs: ArrayLike,
    method: PeakMethod = PeakMethod.DEFAULT,
    *,
    start: int = 0,
    end: int | None = None,
    threshold: float | None = None,
    bandwidth: float | None = None,
    sidelobes: float | None = None,
    expected: NDArray[np.float64] | None = None,
    detection_sigmas: float = NOISE_SIGMAS,
    expected_sigmas: float = EXPECTED_SIGMAS,
    sidelobe_refit: bool = True,
    diffuse_sigmas: float | None = None,
    noises: list[float] | None = None,
    floor_rirs: NDArray[np.float64] | None = None,
    pulse: Sidelobes | None = None,
    max_peaks: int | None = None,
    full_end: int = 0,
) -> list[Peaks]:
    """`find_peaks` on every row of `rirs` (M, N), the pulse fits of all rows done together.
    Each row's noise sigma is `noises`, or measured on its end (`noise_floors`), and the local
    floors are measured on `floor_rirs` (M, N), or on `rirs`.

    `sidelobes` is the pulse's sidelobe level (see `sidelobe_level`); by default it is
    measured, like the bandwidth, on each row's strongest peak. `expected` (M, K) are arrival
    times (samples) where echoes are predicted: within EXPECTED_WINDOW samples of them the
    threshold is lowered to `expected_sigmas` noise sigmas (a false alarm in so few samples is
    rare, and one that is not matched in all four channels forms no group). Elsewhere it is
    `detection_sigmas` noise sigmas, unless `threshold` is given. With `sidelobe_refit`, where
    the pulse rings (see `rings`) each is fitted again with its strong neighbours' sidelobes
    taken out: `pulse`'s, the sinc's by default. With `diffuse_sigmas`, where a pulse's local
    floor is the room's diffuse tail (see `local_floor`), arrivals hidden beside it are looked
    for only if it stands that many floors out (a reverberant tail is all bent pulses, and its
    weak ones are not heard). With `max_peaks`, past sample `full_end` the search ends before
    any row's next peak once one holds that many (`search_end`; the detection threshold's
    peaks counted): a dense reverberant tail beyond `full_end` is not fitted.
    """
    h = np.atleast_2d(np.asarray(rirs, dtype=np.float64))
    if not np.all(np.isfinite(h)):
        raise AcousticSlamError("the RIR contains NaN or inf")
    n_rows, width = h.shape
    end = width if end is None else min(int(end), width)
    strongest = np.argmax(h, axis=1)
    if sidelobes is None:
        sidelobes = max(sidelobe_level(row, int(k)) for row, k in zip(h, strongest))
    noises = noise_floors(h, end) if noises is None else list(noises)
    levels = [detection_threshold(noise, row, detection_sigmas) if threshold is None else float(threshold) for noise, row in zip(noises, h)]
    indices = [local_maxima(row, level, int(start), end, sidelobes) for row, level in zip(h, levels)]
    if max_peaks is not None:
        end = search_end(indices, max_peaks, end, full_end)
        indices = [index[index < end] for index in indices]
    lowest = list(levels)  # the least threshold a row's peaks may have passed
    if expected is not None:
        lowest = [min(level, expected_threshold(noise, row, expected_sigmas)) for noise, row, level in zip(noises, h, levels)]
        indices = [
            _with_expected(row, index, times, low, int(start), end, sidelobes)
            for row, index, times, low in zip(h, indices, np.atleast_2d(expected), lowest)
        ]
    if method is PeakMethod.BASELINE:
        return [Peaks(i.astype(np.float64), row[i], lv, ns) for i, row, lv, ns in zip(indices, h, levels, noises)]
    if method is PeakMethod.QUADRATIC:
        return [
            Peaks(_quadratic_delays(row, i, lv), row[i], lv, ns) for i, row, lv, ns in zip(indices, h, levels, noises)
        ]
    if bandwidth is None:
        if np.any(strongest < HALF_WIDTH + 1) or np.any(strongest > width - HALF_WIDTH - 2):
            raise AcousticSlamError("the RIR's strongest peak is at its edge: cannot measure the pulse")
        bandwidth = estimate_bandwidth(h, strongest)
    offsets = np.arange(n_rows) * width
    flat = h.reshape(-1)
    floors = _LocalFloors(h if floor_rirs is None else np.asarray(floor_rirs, dtype=np.float64))
    initial = np.concatenate([offset + _three_point_delays(r, i) for offset, r, i in zip(offsets, h, indices)])
    tau, amplitude, cost = fit_pulses(flat, initial, bandwidth)
    tau, amplitude, cost = _without_weak(flat, tau, amplitude, cost, lowest, offsets, bandwidth)
    signal = flat  # the response the fits see: less every pulse's sidelobes where it has them
    for _ in range(SIDELOBE_ROUNDS if sidelobe_refit and rings(h, strongest, bandwidth) else 0):
        # a band-limited pulse rings past the model's support onto its neighbours': each
        # pulse is fitted again with the strong pulses' sidelobes taken out
        noise_of = np.asarray(noises)[np.searchsorted(offsets, np.rint(tau), side="right") - 1]
        strong = amplitude > SIDELOBE_SIGMAS * noise_of
        signal = flat - (pulse or Sidelobes(bandwidth)).summed(tau[strong], amplitude[strong], offsets, width)
        tau, amplitude, cost = fit_pulses(signal, tau, bandwidth)
    noise_of = np.asarray(noises)[np.searchsorted(offsets, np.rint(tau), side="right") - 1]
    # (where the direct sound shows sidelobes, of a ringing pulse or of noise, the residual of
    # the truncated model shows arrivals that are not there)
    for _ in range(RESIDUAL_ROUNDS if sidelobes < NO_SIDELOBES else 0):
        # only where a fit shows more residual than the noise leaves can an arrival hide
        bent = cost > np.maximum(HIDDEN_SIGMAS**2 * noise_of**2, (HIDDEN_FRACTION * amplitude) ** 2)
        if diffuse_sigmas is not None:
            bent[bent] = _stands_out(floors, tau[bent], amplitude[bent], noise_of[bent], offsets, diffuse_sigmas)
        if not np.any(bent):
            break
        hidden, heights = _hidden_arrivals(signal, tau, amplitude, bandwidth, levels, offsets, width, int(start), end)
        near = within_reach(hidden, tau[bent], 2 * HALF_WIDTH + 1)
        if diffuse_sigmas is not None:
            # nor is a candidate looked at that would not stand out itself, its residual's
            # peak taken for a pulse half a sample off (a bent fit may have taken some of it:
            # the walls heard in reverberant rooms stay the same, tests/frontend/test_peaks.py)
            largest = heights / np.sinc(0.5 * bandwidth)
            noise_at = np.asarray(noises)[np.searchsorted(offsets, np.rint(hidden), side="right") - 1]
            near[near] = _stands_out(floors, hidden[near], largest[near], noise_at[near], offsets, diffuse_sigmas)
        hidden = hidden[near]
        if hidden.size == 0:
            break
        tau, amplitude, cost = refit_with(signal, tau, amplitude, cost, hidden, bandwidth)
        tau, amplitude, cost = _without_weak(signal, tau, amplitude, cost, lowest, offsets, bandwidth)
        noise_of = np.asarray(noises)[np.searchsorted(offsets, np.rint(tau), side="right") - 1]
    row_of = np.searchsorted(offsets, np.rint(tau), side="right") - 1
    return [
        Peaks(tau[row_of == r] - offsets[r], amplitude[row_of == r], levels[r], noises[r], bandwidth, cost[row_of == r],
              floors.at(r, tau[row_of == r] - offsets[r]))
        for r in range(n_rows)
    ]


def search_end(indices: list[NDArray[np.int64]], most: int, end: int, full_end: int = 0) -> int:
    """Where a search that keeps at most `most` of every row's sorted peak `indices` past
    `full_end` ends (exclusive): at the first row's next peak, or at `end`."""
    return min([end] + [max(int(index[most]), full_end) for index in indices if index.size > most])


class _LocalFloors:
    """`local_floor` of each row of `rirs`, measured at each sample once, when first asked."""

    def __init__(self, rirs: NDArray[np.float64]) -> None:
        self._magnitudes = np.abs(rirs)
        self._known = np.full(rirs.shape, np.nan)

    def at(self, row: int, delays: NDArray[np.float64]) -> NDArray[np.float64]:
        index = np.clip(np.rint(delays).astype(np.int64), 0, self._magnitudes.shape[1] - 1)
        return _known_medians(self._magnitudes[row], self._known[row], index, LOCAL_WINDOW, LOCAL_GAP)


def stands_out(amplitudes: ArrayLike, floors: ArrayLike, noise: ArrayLike, diffuse_sigmas: float) -> NDArray[np.bool_]:
    """Which peaks can be heard over the floor they stand on: where that local floor is the
    room's diffuse tail (above DIFFUSE_FACTOR times the `noise`), those whose amplitude is
    `diffuse_sigmas` floors or more; elsewhere all (the noise's threshold picked them)."""
    floors = np.asarray(floors, dtype=np.float64)
    return (floors <= DIFFUSE_FACTOR * np.asarray(noise)) | (np.abs(amplitudes) > diffuse_sigmas * floors)


def _stands_out(floors, tau, amplitude, noise, offsets, diffuse_sigmas):
    """`stands_out` for pulses at flat delays `tau`, their floors read from `floors`."""
    row = np.searchsorted(offsets, np.rint(tau), side="right") - 1
    floor = np.zeros(tau.size)
    for r in np.unique(row):
        floor[row == r] = floors.at(int(r), tau[row == r] - offsets[r])
    return stands_out(amplitude, floor, noise, diffuse_sigmas)


def rings(rirs: NDArray[np.float64], peaks: NDArray[np.int64], bandwidth: float) -> bool:
    """Whether the pulse rings past the model's support, judged on each row's isolated peak
    at `peaks` (the direct sound): whether the samples HALF_WIDTH + 1 to SIDELOBE_SAMPLES either
    side of it are nearer the sinc's sidelobes than zero (Peterson's truncated pulse). Noise
    weighs the same on both sides of that comparison, so a noisy response does not ring."""
    width = rirs.shape[1]
    if np.any(peaks < SIDELOBE_SAMPLES) or np.any(peaks >= width - SIDELOBE_SAMPLES):
        return False
    offsets = np.arange(len(rirs)) * width
    tau, amplitude, _ = fit_isolated(rirs.reshape(-1), (offsets + peaks).astype(np.float64), bandwidth)
    taps = np.concatenate([np.arange(-SIDELOBE_SAMPLES, -HALF_WIDTH), np.arange(HALF_WIDTH + 1, SIDELOBE_SAMPLES + 1)])
    samples = rirs[np.arange(len(rirs))[:, None], peaks[:, None] + taps[None, :]]
    ringing = amplitude[:, None] * np.sinc(bandwidth * (peaks[:, None] + taps[None, :] - (tau - offsets)[:, None]))
    return bool(np.sum((samples - ringing) ** 2) < np.sum(samples**2))


def _without_weak(flat, tau, amplitude, cost, lowest, offsets, bandwidth):
    """The fit less every component a joint fit left below its row's threshold (or negative):
    that was not an arrival; its neighbours are fitted again without it."""
    row = np.searchsorted(offsets, np.rint(tau), side="right") - 1
    strong = amplitude > np.asarray(lowest)[row]
    if np.all(strong):
        return tau, amplitude, cost
    return refit_without(flat, tau, amplitude, cost, strong, bandwidth)


def expected_threshold(noise: float, rir: NDArray[np.float64], sigmas: float = EXPECTED_SIGMAS) -> float:
    """The threshold near a predicted arrival: `sigmas` noise sigmas (and at least
    RELATIVE_FLOOR of the strongest sample)."""
    return max(sigmas * noise, RELATIVE_FLOOR * float(np.max(np.abs(rir))))


def _with_expected(row, index, times, low, start, end, sidelobes):
    """`index` joined by the local maxima above `low` near the expected arrival `times`
    (within EXPECTED_WINDOW samples: floor(t) - W <= k <= ceil(t) + W)."""
    times = times[np.isfinite(times)]
    if times.size == 0:
        return index
    candidates = local_maxima(row, low, start, end, sidelobes)
    near = np.any(
        (candidates[:, None] >= np.floor(times)[None, :] - EXPECTED_WINDOW)
        & (candidates[:, None] <= np.ceil(times)[None, :] + EXPECTED_WINDOW),
        axis=1,
    )
    return np.union1d(index, candidates[near])


def _hidden_arrivals(flat, tau, amplitude, bandwidth, levels, offsets, width, start, end):
    """Starting points for arrivals the first fit missed: local maxima of the residual (the
    RIR less every fitted pulse) in the search range, above the threshold, more than a sample
    from every fitted pulse, timed by the three-point vertex of the residual; and the
    residual's value there."""
    order = np.argsort(tau)
    return _hidden_arrivals_kernel(
        flat, tau[order], amplitude[order], float(bandwidth), np.asarray(levels, dtype=np.float64), offsets.astype(np.int64),
        width, start, end,
    )


@njit(cache=True)
def _hidden_arrivals_kernel(flat, tau, amplitude, bandwidth, levels, offsets, width, start, end):
    lo, hi = max(start - HALF_WIDTH - 1, 0), min(end + HALF_WIDTH + 1, width)
    span = hi - lo
    found, heights = [], []
    residual = np.empty(span)
    values, slopes = np.empty((1, 2 * HALF_WIDTH + 1)), np.empty((1, 2 * HALF_WIDTH + 1))
    for r in range(offsets.size):
        base = offsets[r] + lo
        for k in range(span):
            residual[k] = flat[base + k]
        for p in range(tau.size):
            local = tau[p] - base
            if local < -HALF_WIDTH - 1 or local > span + HALF_WIDTH:
                continue  # another row's pulse
            first = int(np.rint(local)) - HALF_WIDTH
            low, high = max(-first, 0), min(span - first, 2 * HALF_WIDTH + 1)
            if high <= low:
                continue
            sinc_rows(first - local, low, high, min(max(HALF_WIDTH, low), high - 1), bandwidth, values, slopes, 0)
            for j in range(low, high):
                residual[first + j] -= amplitude[p] * values[0, j]
        # the local maxima of `local_maxima` (no sidelobe test: the fit took the pulses out)
        for k in range(max(start - lo, HALF_WIDTH + 1), min(end - lo, span - HALF_WIDTH - 1)):
            value = residual[k]
            if not (value > levels[r] and value > residual[k - 1] and value >= residual[k + 1]):
                continue
            after = np.searchsorted(tau, base + k)  # tau sorted: the fitted pulses either side
            if (after < tau.size and tau[after] - (base + k) <= 1.0) or (after > 0 and base + k - tau[after - 1] <= 1.0):
                continue
            found.append(base + k + _vertex_offset(residual[k - 1], value, residual[k + 1]))
            heights.append(value)
    return np.array(found, dtype=np.float64), np.array(heights, dtype=np.float64)


#: The local floor around an echo is measured this many samples either side of it, leaving out
#: the pulse itself (LOCAL_GAP samples either side).
LOCAL_WINDOW = 96
LOCAL_GAP = 4
#: Neighbouring echoes lift the local floor of a sparse response to 1.4-1.7 noise sigmas (20 dB,
#: thesis room); above three times the noise it is the room's diffuse tail.
DIFFUSE_FACTOR = 3.0


def local_floor(rir: NDArray[np.float64], delays: NDArray[np.float64]) -> NDArray[np.float64]:
    """The floor an echo stands on, measured around it: 1.4826 x the median |sample| within
    LOCAL_WINDOW samples either side, less LOCAL_GAP samples either side of the echo. Where a
    room reverberates, the diffuse tail around each echo is far above the noise at the end of
    the response; in a sparse response the median is of empty samples and the floor is zero."""
    index = np.rint(np.asarray(delays, dtype=np.float64)).astype(np.int64)
    return 1.4826 * _local_medians(np.abs(np.ascontiguousarray(rir, dtype=np.float64)), index, LOCAL_WINDOW, LOCAL_GAP)


@njit(cache=True)
def _local_medians(magnitude, index, window, gap):
    """Median of `magnitude` (|rir|) over k - window .. k - gap - 1 and k + gap + 1 .. k +
    window (indices clipped to the response) for each k of `index`."""
    values, scratch = np.empty(2 * (window - gap)), np.empty(2 * (window - gap))
    out = np.empty(index.size)
    guess = np.nan
    for p in range(index.size):
        out[p] = guess = _local_median(magnitude, index[p], window, gap, values, scratch, guess)
    return out


@njit(cache=True)
def _known_medians(magnitude, known, index, window, gap):
    """`_local_medians` times 1.4826 at each k of `index`, read from `known` where it holds
    them (not NaN), measured and kept there where not."""
    values, scratch = np.empty(2 * (window - gap)), np.empty(2 * (window - gap))
    out = np.empty(index.size)
    guess = np.nan
    for p in range(index.size):
        if np.isnan(known[index[p]]):
            guess = _local_median(magnitude, index[p], window, gap, values, scratch, guess)
            known[index[p]] = 1.4826 * guess
        out[p] = known[index[p]]
    return out


#: `_local_median` looks for the median first within this fraction either side of its guess
#: (the last window's: in an order-6 room 85 % of the medians fall there, windows 8 samples
#: apart in the median, some 19 values of 184 to sort).
MEDIAN_BRACKET = 0.2


@njit(cache=True)
def _local_median(magnitude, k, window, gap, values, scratch, guess):
    """The median of `magnitude` around sample k (see `_local_medians`), `values` and
    `scratch` the scratch space: np.median's to the bit, found faster near a `guess` (the
    median of a window nearby, NaN if none), whose neighbourhood (MEDIAN_BRACKET either side)
    alone is sorted where the middle ranks fall in it, as they mostly do where two windows
    share most samples."""
    last = magnitude.size - 1
    n = 2 * (window - gap)
    if k - window >= 0 and k + window <= last:
        values[: window - gap] = magnitude[k - window : k - gap]
        values[window - gap :] = magnitude[k + gap + 1 : k + window + 1]
    else:
        for offset in range(gap + 1, window + 1):
            values[2 * (offset - gap - 1)] = magnitude[min(max(k - offset, 0), last)]
            values[2 * (offset - gap - 1) + 1] = magnitude[min(max(k + offset, 0), last)]
    if not guess > 0.0:  # none, or NaN
        return np.median(values)
    low, high = guess * (1.0 - MEDIAN_BRACKET), guess * (1.0 + MEDIAN_BRACKET)
    below, inside = 0, 0
    for i in range(n):
        v = values[i]
        if v < low:
            below += 1
        elif v <= high:
            scratch[inside] = v
            inside += 1
    lower, upper = (n - 1) // 2 - below, n // 2 - below  # the middle ranks among those inside
    if lower < 0 or upper >= inside:
        return np.median(values)
    for i in range(1, inside):  # insertion sort: a few values
        v, j = scratch[i], i - 1
        while j >= 0 and scratch[j] > v:
            scratch[j + 1] = scratch[j]
            j -= 1
        scratch[j + 1] = v
    return 0.5 * (scratch[lower] + scratch[upper])
