"""Thesis Tables 4.3 and 4.4: peak-timing error of the baseline and quadratic peak pickers.

Thesis mode follows appendix B line by line, so that it gives the thesis's printed figures:
McGovern's rir.m returning the unique rounded bins (amplitudes) beside the unique raw arrival
times, both with MATLAB's 1-based +1; B.2's sinc_interp, which overwrites (never adds) the
positive samples of each +-2 sample Peterson pulse; B.3's find_one_peak with its thresholds
0.015 and 0.002; B.4's quad_fit; B.5's calc_error with its sequential pairing; and for Table
4.4 one MLS-15 period through `conv`, MATLAB's `xcorr`, its second half, normalised. Its
"baseline" there is the quadratic peaks rounded. (The thesis's "9 and 729 virtual sources"
are n = 1 and n = 4: 7 and 75 distinct arrival times.)

Default mode is this project's pipeline on the same room: the simulator's Peterson RIR (every
arrival added), the steady-state MLS recording deconvolved exactly, and the pulse-fit peaks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import fftconvolve

from frontend.mls import deconvolve, mls
from frontend.peaks import PeakMethod, find_peaks, quadratic_vertex
from sim import Pulse, ShoeboxRoom, image_sources, record, room_response

FS = 44100.0
C = 343.0
ROOM = (4.0, 4.0, 4.0)
SOURCE = (3.0, 2.0, 2.0)
RECEIVER = (2.0, 2.0, 2.0)
REFLECTION = 0.2
MLS_ORDER = 15
#: find_one_peak's thresholds (appendix B.3): the peak level and the window's sample level.
PEAK_THRESHOLD = 0.015
SAMPLE_THRESHOLD = 0.002
#: calc_error's pairing distance (appendix B.5), in samples.
PAIRING_SAMPLES = 2.0

#: The thesis's figures: (n, method) -> average RMS error in samples.
THESIS_TABLE_4_3 = {(1, "baseline"): 0.3002, (1, "quadratic"): 0.0281, (4, "baseline"): 0.2990, (4, "quadratic"): 0.0276}
THESIS_TABLE_4_4 = {(1, "baseline"): 0.2990, (1, "quadratic"): 0.0344, (4, "baseline"): 0.3199, (4, "quadratic"): 0.0435}


def matlab_round(x: ArrayLike) -> NDArray[np.float64]:
    """MATLAB's round: halves away from zero (numpy's rint rounds them to even)."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def thesis_peak_list(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """rir.m as appendix B calls it: (amplitude of each unique rounded bin, normalised to the
    largest; each unique raw arrival time fs d / 343 + 1), both sorted by time."""
    images = image_sources(ShoeboxRoom(ROOM, REFLECTION), SOURCE, n)
    distance = images.distances_to(RECEIVER)[0]
    bins = matlab_round(FS * distance / C) + 1
    raw = np.unique(FS * distance / C + 1)
    unique_bins, which = np.unique(bins, return_inverse=True)
    amplitude = np.bincount(which, weights=images.gains / distance).astype(np.float64, copy=False)
    amplitude /= np.max(np.abs(amplitude))
    if unique_bins.size != raw.size:  # rir.m would fail to concatenate [listh rawtime]
        raise ValueError(f"{unique_bins.size} bins for {raw.size} arrival times")
    return amplitude, raw


def sinc_interp(amplitudes: NDArray[np.float64], raw_times: NDArray[np.float64]) -> NDArray[np.float64]:
    """Appendix B.2: each pulse's positive samples overwrite the RIR (1-based: h[k - 1] is
    MATLAB's out(k))."""
    out = np.zeros(int(matlab_round(np.max(raw_times))) + 10)
    for amplitude, tau in zip(amplitudes, raw_times):
        for j in range(-2, 3):
            current = int(matlab_round(tau)) + j
            value = amplitude * np.sinc(3.0 / 5.0 * (current - tau))
            if value > 0:
                out[current - 1] = value
    return out


def find_one_peak(h: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64] | None]:
    """Appendix B.3, 1-based indices returned; None when no peak is left above 0.015."""
    newh = h.copy()
    while True:
        p_i = int(np.argmax(newh))
        if newh[p_i] < PEAK_THRESHOLD:
            return newh, None
        size, cur = 1, p_i
        while h[cur - 1] >= SAMPLE_THRESHOLD and h[cur] > h[cur - 1]:  # search left
            newh[cur] = 0
            cur -= 1
            size += 1
        newh[cur] = 0
        left, cur = cur, p_i
        while h[cur + 1] >= SAMPLE_THRESHOLD and h[cur] > h[cur + 1]:  # search right
            newh[cur] = 0
            cur += 1
            size += 1
        newh[cur] = 0
        if size >= 3:
            return newh, np.arange(left, cur + 1) + 1


def quadratic_peaks(h: NDArray[np.float64]) -> NDArray[np.float64]:
    """Appendix B.1's loop: find_one_peak, then quad_fit on the untouched RIR; sorted."""
    peaks: list[float] = []
    current = h
    while True:
        current, indices = find_one_peak(current)
        if indices is None:
            return np.sort(np.array(peaks))
        peaks.append(indices[0] + quadratic_vertex(h[indices - 1]))


def calc_error(true_times: NDArray[np.float64], peaks: NDArray[np.float64]) -> float:
    """Appendix B.5, with its sequential pairing and its divide by the number of peaks found."""
    error, j = 0.0, 0
    n_true = true_times.size
    for peak in peaks:
        if abs(true_times[j] - peak) < PAIRING_SAMPLES:
            error += (true_times[j] - peak) ** 2
            j += 1
            continue
        test, found = j, False
        while test != n_true - 1:  # B.5's `while testj ~= num_true` never tries the last one
            if abs(true_times[test] - peak) < PAIRING_SAMPLES:
                found, j = True, test
                error += (true_times[j] - peak) ** 2
                j += 1
                break
            test += 1
        if not found:
            j += 1
    return float(np.sqrt(error / peaks.size))


def thesis_mls_rir(h: NDArray[np.float64], order: int = MLS_ORDER) -> NDArray[np.float64]:
    """Appendix B.1: one MLS period through conv, xcorr with the MLS, lags 0.. kept,
    normalised to its maximum, first period."""
    sequence = mls(order)
    response = fftconvolve(h, sequence)  # conv(samp_h, mls_input)
    # xcorr(response, sequence) at lags 0 .. len(response) - 1 (the shorter one zero-padded)
    lags = fftconvolve(response, sequence[::-1])[sequence.size - 1 :]
    normalised = lags / np.max(lags)
    return normalised[: sequence.size]


@dataclass(frozen=True)
class TimingRow:
    """One row of Table 4.3 or 4.4 (samples)."""

    n: int
    method: str
    thesis_samples: float | None
    ours_samples: float
    peaks_scored: int


def default_timing_error(n: int, excitation: str) -> tuple[float, int]:
    """This project's pipeline on the thesis's room: RMS timing error (samples) of the
    default pulse fit, by calc_error against the true arrival times, and the peaks scored.
    The detection level is find_one_peak's 0.015 of the strongest peak, as in thesis mode."""
    response = room_response(ShoeboxRoom(ROOM, REFLECTION), SOURCE, [RECEIVER], fs=FS, c=C, n=n, pulse=Pulse.PETERSON)
    rir = response.rirs[0]
    if excitation == "mls":
        sequence = mls(MLS_ORDER)
        rir = deconvolve(record(response.rirs, sequence), sequence)[0]
    true_times = np.unique(response.delays_samples[0])
    peaks = find_peaks(rir, PeakMethod.DEFAULT, start=3, threshold=PEAK_THRESHOLD * float(np.max(rir)))
    return calc_error(true_times, peaks.delays_samples), len(peaks)


def table_4_3() -> list[dict]:
    """Table 4.3, ideal RIR: thesis figures beside thesis mode and default mode."""
    rows = []
    for n in (1, 4):
        amplitudes, raw = thesis_peak_list(n)
        samp_h = sinc_interp(amplitudes, raw)
        quadratic = quadratic_peaks(samp_h)
        ours = {"baseline": (raw, matlab_round(raw)), "quadratic": (raw, quadratic)}
        for method, (true_times, peaks) in ours.items():
            rows.append(TimingRow(n, method, THESIS_TABLE_4_3[(n, method)], calc_error(true_times, peaks), peaks.size))
        rows.append(TimingRow(n, "default", None, *default_timing_error(n, "ideal")))
    return [asdict(row) for row in rows]


def table_4_4() -> list[dict]:
    """Table 4.4, MLS-15 RIR: thesis figures beside thesis mode and default mode."""
    rows = []
    for n in (1, 4):
        amplitudes, raw = thesis_peak_list(n)
        peaks = quadratic_peaks(thesis_mls_rir(sinc_interp(amplitudes, raw)))
        for method, timed in {"baseline": matlab_round(peaks), "quadratic": peaks}.items():
            rows.append(TimingRow(n, method, THESIS_TABLE_4_4[(n, method)], calc_error(raw, timed), timed.size))
        rows.append(TimingRow(n, "default", None, *default_timing_error(n, "mls")))
    return [asdict(row) for row in rows]


@dataclass(frozen=True)
class PeakFit:
    """One echo's samples and how a peak picker timed it (for Figure 4.16).

    `curve` is the fitted model sampled on `curve_samples`; all times in samples."""

    samples: NDArray[np.float64]  # (S,) sample indices shown
    values: NDArray[np.float64]  # (S,) the RIR there
    true_time: float
    estimate: float
    curve_samples: NDArray[np.float64]
    curve: NDArray[np.float64]


#: Figure 4.16 shows this arrival of Table 4.3's room (n = 1): the first echo after the direct sound.
FIGURE_ARRIVAL = 1


def figure_4_16_fits() -> tuple[PeakFit, PeakFit]:
    """The quadratic fit (thesis mode: appendix B's sinc_interp RIR, find_one_peak's samples,
    the least-squares parabola) and this project's pulse fit (the simulator's Peterson RIR),
    on the same echo of Table 4.3's room. Times are 0-based samples in both."""
    amplitudes, raw = thesis_peak_list(1)
    samp_h = sinc_interp(amplitudes, raw)
    true_time = float(raw[FIGURE_ARRIVAL] - 1.0)  # 1-based in appendix B
    # find_one_peak takes the strongest peak first: walk it until it returns this echo's samples
    current, indices = samp_h, None
    while True:
        current, found = find_one_peak(current)
        if found is None:
            raise RuntimeError("the figure's echo was not found")  # the room is fixed: cannot happen
        if abs(found[0] + quadratic_vertex(samp_h[found - 1]) - raw[FIGURE_ARRIVAL]) < PAIRING_SAMPLES:
            indices = found - 1
            break
    window = np.arange(int(true_time) - 4, int(true_time) + 6)
    coefficients = np.polyfit(indices.astype(np.float64), samp_h[indices], 2)
    fine = np.linspace(indices[0] - 0.5, indices[-1] + 0.5, 200)
    quadratic = PeakFit(window.astype(np.float64), samp_h[window], true_time, float(-coefficients[1] / (2 * coefficients[0])),
                        fine, np.asarray(np.polyval(coefficients, fine), dtype=np.float64))

    from frontend.pulse import sinc_and_slope

    response = room_response(ShoeboxRoom(ROOM, REFLECTION), SOURCE, [RECEIVER], fs=FS, c=C, n=1, pulse=Pulse.PETERSON)
    rir = response.rirs[0]
    peaks = find_peaks(rir, PeakMethod.DEFAULT, start=3, threshold=PEAK_THRESHOLD * float(np.max(rir)))
    truth = float(np.unique(response.delays_samples[0])[FIGURE_ARRIVAL])
    which = int(np.argmin(np.abs(peaks.delays_samples - truth)))
    tau, amplitude = float(peaks.delays_samples[which]), float(peaks.amplitudes[which])
    window = np.arange(int(truth) - 4, int(truth) + 6)
    fine = np.linspace(window[0], window[-1], 400)
    assert peaks.bandwidth is not None  # the default method always fits one
    pulse = amplitude * sinc_and_slope(fine - tau, peaks.bandwidth)[0]
    return quadratic, PeakFit(window.astype(np.float64), rir[window], truth, tau, fine, pulse)
