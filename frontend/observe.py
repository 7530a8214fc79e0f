"""`observe_walls`: four RIRs in, wall observations in the robot frame out.

Default mode: direct sound located where the array geometry puts it (and the speed of sound
measured from it where it surely differs from the assumed one), echo peaks by the band-limited
pulse fit, groups that one point source explains, exact 3-D virtual sources with covariance,
exact bisector walls, floor and ceiling included, over every path length the SNR allows (up to
`max_path_m`).

Thesis mode: peaks at the maximum sample, the lockstep grouping over 6 m of path, the closed
form of eqs. 3.6-3.8, and the co-located wall d_r = d_v / 2 (appendix A.3).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError
from frontend.grouping import (AMPLITUDE_SIGMAS, AMPLITUDE_SPREAD, THESIS_LIMIT_SAMPLES, group_consistent, group_lockstep,
                               merged_peaks)
from frontend.images import explained_kernel, partner_kernel
from frontend.localization import locate_thesis
from frontend.mls import deconvolve_fastest
from frontend.peaks import (DIFFUSE_FACTOR, SIDELOBE_SAMPLES, PeakMethod, find_peaks, find_peaks_per_channel, noise_floors,
                            rings, stands_out)
from frontend.pulse import (HALF_WIDTH, NEIGHBOUR_ERROR, fit_merged_pulses, neighbour_timing_error, pair_timing_error,
                            timing_information)
from frontend.settings import FrontendMethod, FrontendSettings
from frontend.sidelobes import Sidelobes
from frontend.equalizer import equalize
from frontend.sweep import Sweep, deconvolve_sweep
from frontend.direct_sound import (SPEED_FIT_TOLERANCE_SAMPLES, estimate_speed_of_sound, measure_direct_sound,
                                   speed_of_sound_spread)
from frontend.walls import wall_bisector, wall_point_jacobian, wall_thesis

#: How much of an RIR `observe_walls` needs at 44.1 kHz (186 ms): every path up to the default
#: maximum (20 m, 2572 samples) and a tail past it whose last quarter gives the noise floor.
RESPONSE_SAMPLES = 8192
#: The settings a call without any uses (frozen, so one instance serves every call).
DEFAULT_SETTINGS = FrontendSettings()
#: A pulse fit whose residual energy exceeds misfit_sigmas^2 noise variances (a setting), and
#: (amplitude x the larger of MISFIT_FRACTION and MISFIT_FACTOR times the direct sound's own
#: misfit)^2, was bent by an arrival it did not resolve.
MISFIT_FRACTION = 1e-4
MISFIT_FACTOR = 4.0


@dataclass(frozen=True, eq=False)
class WallObservation:
    """One wall seen from one pose, robot frame.

    Attributes
    ----------
    normal : (3,) array
        Unit normal pointing from the wall towards the robot.
    offset_m : float
        d in n . p + d = 0: the distance from the robot frame's origin to the wall.
    covariance : (3, 3) array
        Covariance (m^2) of the wall point -d n (the point of the wall nearest the origin).
    virtual_source : (3,) array
        The image source the echo came from (m).
    delays : (4,) array
        The echo's arrival at each microphone (samples).
    first_order_confidence : float
        1.0 when nothing in this scan contradicts a clean first-order wall;
        `FrontendSettings.phantom_confidence` (0.05) when the echo was reflected behind or on
        another, nearer wall of the same scan, or when its image source is the loudspeaker
        mirrored in two or three of the scan's nearer walls (a higher-order phantom); times
        `blended_confidence` (0.3) when the echo was bent by an arrival the pulse fit could not
        separate (in two channels, or in one where the other three fix the wall poorly).
    """

    normal: NDArray[np.float64]
    offset_m: float
    covariance: NDArray[np.float64]
    virtual_source: NDArray[np.float64]
    delays: NDArray[np.float64]
    first_order_confidence: float = 1.0

    @property
    def wall_point(self) -> NDArray[np.float64]:
        """The point of the wall nearest the robot frame's origin, -d n (m)."""
        return -self.offset_m * self.normal


def _checked_rirs(rirs: ArrayLike, array: ArrayGeometry) -> NDArray[np.float64]:
    try:
        h = np.asarray(rirs, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AcousticSlamError("the RIRs must be a numeric (channels, samples) array") from exc
    if h.ndim != 2 or h.shape[0] != array.n_microphones:
        raise AcousticSlamError(
            f"expected {array.n_microphones} RIRs as a (channels, samples) array, got shape {h.shape}"
        )
    if not np.all(np.isfinite(h)):
        raise AcousticSlamError("the RIRs contain NaN or inf")
    if h.shape[1] < 64:
        raise AcousticSlamError(f"the RIRs are too short to hold an echo ({h.shape[1]} samples)")
    if not np.any(h):
        raise AcousticSlamError("the recording is silent: all RIR samples are zero")
    return h


def observe_walls(
    rirs: ArrayLike,
    fs: float,
    *,
    array: ArrayGeometry = DEFAULT_ARRAY,
    c: float = 343.0,
    method: str | FrontendMethod | None = None,
    settings: FrontendSettings | None = None,
    expected_planes: ArrayLike | None = None,
) -> list[WallObservation]:
    """Wall observations in the robot frame from one RIR per microphone.

    Parameters
    ----------
    rirs : (4, N) array
        One RIR per microphone of `array`, sample k at time k / fs after the excitation.
    fs : float
        Sample rate (Hz).
    array : ArrayGeometry
        Where the microphones and the loudspeaker are (robot frame, m).
    c : float
        Speed of sound (m/s) assumed; the direct sound may measure it instead
        (`settings.estimate_speed_of_sound`).
    method : "default" or "thesis", optional
        Overrides `settings.method`.
    settings : FrontendSettings, optional
        Thresholds and options (the defaults if not given).
    expected_planes : (K, 4) array, optional
        Walls the robot expects to see, robot frame (nx, ny, nz, d): their echoes are looked
        for with a lower threshold where they should arrive (default mode). This is the map's
        feedback to the ears: `observe_recording` takes it too.

    Returns
    -------
    list of WallObservation
        Nearest first.
    """
    settings = settings or DEFAULT_SETTINGS
    if method is not None:
        try:
            settings = replace(settings, method=FrontendMethod(method))
        except ValueError:
            choices = ", ".join(m.value for m in FrontendMethod)
            raise AcousticSlamError(f"unknown frontend method {method!r}: choose one of {choices}") from None
    if not (np.isfinite(fs) and fs > 0):
        raise AcousticSlamError(f"the sample rate must be positive, got fs = {fs}")
    if not (np.isfinite(c) and c > 0):
        raise AcousticSlamError(f"the speed of sound must be positive, got c = {c}")
    h = _checked_rirs(rirs, array)
    if settings.method is FrontendMethod.THESIS:
        return _observe_thesis(h, fs, c, array)
    return _observe_default(h, fs, c, array, settings, expected_planes)


#: What the loudspeaker played: one MLS period (periodic), a sweep (once), or None (the
#: recording is the RIR itself).
ExcitationSignal = NDArray[np.float64] | Sweep | None


def impulse_responses(recording: ArrayLike, excitation: ExcitationSignal) -> NDArray[np.float64]:
    """The RIRs the ears work on: the first RESPONSE_SAMPLES samples (all, for a shorter
    period) of each channel's recording deconvolved by the excitation, or the recording
    itself when `excitation` is None.

    Parameters
    ----------
    recording : (M, N) array
        One steady-state period per microphone (MLS), or the sweep and the room's tail.
    excitation : (N,) array, Sweep or None
        The periodic excitation played (an MLS period), or the sweep played once.

    Returns
    -------
    (M, K) array
    """
    if excitation is None:
        return np.asarray(recording, dtype=np.float64)
    if isinstance(excitation, Sweep):
        return deconvolve_sweep(recording, excitation, RESPONSE_SAMPLES)
    # an m-sequence by the fast transform, exact and quicker; any other sequence by FFT
    return deconvolve_fastest(recording, excitation, rir_samples=min(RESPONSE_SAMPLES, np.asarray(excitation).size))


def observe_recording(
    recording: ArrayLike,
    excitation: ExcitationSignal,
    *,
    array: ArrayGeometry = DEFAULT_ARRAY,
    settings: FrontendSettings | None = None,
    expected_planes: ArrayLike | None = None,
) -> list[WallObservation]:
    """Wall observations from what the microphones recorded: the ears' one entry point.

    Parameters
    ----------
    recording : (4, N) array
        One steady-state period of each microphone's recording of `excitation`, or the RIRs
        themselves when `excitation` is None (the ideal impulse).
    excitation : (N,) array, Sweep or None
        The periodic excitation played (an MLS period), the sweep, or None.
    array : ArrayGeometry
        The array, its sample rate (Hz) and assumed speed of sound (m/s).
    settings : FrontendSettings, optional
    expected_planes : (K, 4) array, optional
        The map's walls seen from the robot's current pose estimate (robot frame, rows nx, ny,
        nz, d): the ears listen for their echoes with a lower threshold (see `observe_walls`).

    Returns
    -------
    list of WallObservation
        Nearest first.
    """
    settings = settings or DEFAULT_SETTINGS
    rirs = impulse_responses(recording, excitation)
    expected = expected_planes if settings.method is FrontendMethod.DEFAULT else None
    return observe_walls(rirs, array.fs, array=array, c=array.c, settings=settings, expected_planes=expected)


def _observe_thesis(h, fs, c, array):
    """Appendix A.3: integer peaks, lockstep groups, the first group is the direct sound."""
    peak_lists = [find_peaks(channel, PeakMethod.BASELINE, end=THESIS_LIMIT_SAMPLES + 64).delays_samples.astype(np.int64) for channel in h]
    groups = group_lockstep(peak_lists)[1:]
    observations = []
    edge = float(np.linalg.norm(array.microphones[0] - array.microphones[1]))
    # integer peaks: each range is off by a uniform rounding error of a sample, variance 1/12
    range_variance = (c / fs) ** 2 / 12.0
    for group in groups:
        ranges = group * c / fs
        virtual = locate_thesis(ranges, edge)[None, :]
        normal, offset = wall_thesis(virtual)
        covariance = thesis_wall_point_covariance(ranges, edge, range_variance)
        observations.append(WallObservation(normal[0], float(offset[0]), covariance, virtual[0], group.astype(np.float64)))
    return observations


def thesis_wall_point_covariance(ranges_m: NDArray[np.float64], edge_m: float, range_variance: float) -> NDArray[np.float64]:
    """Covariance (m^2) of the thesis's wall point, half its virtual source (d_r = d_v / 2),
    from independent range errors of `range_variance` through the closed form (eqs. 3.6-3.8),
    differentiated numerically."""
    steps = np.eye(4) * 1e-6
    jacobian = np.stack([(locate_thesis(ranges_m + e, edge_m) - locate_thesis(ranges_m - e, edge_m)) / 2e-6 for e in steps], axis=1)
    return 0.25 * range_variance * jacobian @ jacobian.T


def _observe_default(h, fs, c, array, settings: FrontendSettings, expected_planes):
    max_latency = int(np.ceil(settings.max_latency_ms * 1e-3 * fs))
    direct = measure_direct_sound(h, array, fs, c, max_latency)
    if settings.equalize_misfit is not None and direct.model_misfit > settings.equalize_misfit:
        # the chain's pulse is not the model's: equalize it with its own direct sound, then look again
        equalized = equalize(h, direct.delays_samples)
        direct = measure_direct_sound(equalized.rirs, array, fs, c, max_latency)
        # the direct sound's ringing lies on every echo after it: out, but for the direct sound
        # itself, which the tests of its shape below still look at
        h = equalized.without_direct_ringing(direct.delays_samples, SIDELOBE_SAMPLES)
        ringing = equalized.rirs
        # the diffuse floor as the thresholds on it were set: with the band the echoes are timed without
        floored = h if equalized.low_band is None else h + equalized.low_band
        pulse = Sidelobes.of_spectrum(equalized.pulse_spectrum, h.shape[1], direct.bandwidth)
    else:
        ringing = floored = h
        pulse = Sidelobes(direct.bandwidth)
    speed, latency = c, direct.latency_samples
    if settings.estimate_speed_of_sound is not False:
        measured_c, fitted, residual = estimate_speed_of_sound(direct.delays_samples, array, fs, with_latency=max_latency > 0)
        if settings.estimate_speed_of_sound:
            trusted = residual <= SPEED_FIT_TOLERANCE_SAMPLES  # else the array is not where it is said to be
        else:  # only where the air is surely not as assumed: microphones off their places bend the fit too
            spread, freedom = speed_of_sound_spread(residual, array, fs, c, with_latency=max_latency > 0)
            off = abs(measured_c / c - 1.0)
            trusted = off > SPEED_CHECK_FRACTION and off > _student_quantile(freedom) * spread
        if trusted:
            speed, latency = measured_c, (fitted if max_latency > 0 else 0.0)
    return _walls_heard(h, ringing, floored, pulse, direct, fs, speed, latency, array, settings, expected_planes)


#: By default the speed of sound the direct sound measures is taken where it differs from the
#: assumed one more than its fit's residual can explain at this false rate (Student's t on
#: the fit's degrees of freedom, two with the latency free: 31.6 standard errors). The four
#: delays cannot tell the air from microphones off their places, which bend the fit too
#: (0.3 mm by up to 0.5 %, 1 mm by 1.5 %), and its residual shows those only in part: at a
#: false rate of 1 % (9.9 standard errors) two poses of 30 with microphones 1 mm off were
#: taken, at 11 and 23, and their walls put 1 to 1.5 % too far.
SPEED_FALSE_RATE = 0.001


@functools.lru_cache
def _student_quantile(freedom: int) -> float:
    """Student's t two-sided quantile at SPEED_FALSE_RATE for `freedom` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(1.0 - SPEED_FALSE_RATE / 2, freedom))


#: ... and the measured speed is taken only where it differs from the assumed one by more than
#: this fraction: a clean direct sound measures it to some 0.02 % (0.015 % high in
#: pyroomacoustics' hybrid rooms, its fractional delays), and 0.1 % (0.6 deg C) puts a wall
#: 3 m away 3 mm off.
SPEED_CHECK_FRACTION = 1e-3


def _walls_heard(h, ringing, floored, pulse, direct, fs, c, latency, array, settings: FrontendSettings, expected_planes):
    """The echoes of the responses `h` (their direct sound `direct` measured, equalized where
    it was) heard as walls, with the speed of sound `c` and the system latency `latency`."""
    samples_per_metre = fs / c
    start = direct.delays_samples.max() + settings.min_echo_path_m * samples_per_metre
    end = int(np.ceil(settings.max_path_m * samples_per_metre + latency)) + 3
    information = timing_information(direct.bandwidth)
    # a pulse that rings past the model's support (not Peterson's truncated one) lays its tail
    # on its neighbours' supports: the model's own error for pulses close together
    crowding = NEIGHBOUR_ERROR if rings(h, np.rint(direct.delays_samples).astype(np.int64), direct.bandwidth) else 0.0
    # the pulse model's own error, as the direct sound shows it, floors every peak's timing
    timing_floor = max(settings.timing_floor_samples, 2.0 * direct.model_misfit / np.sqrt(information))
    misfit = max(MISFIT_FRACTION, MISFIT_FACTOR * direct.model_misfit)
    delays, amplitudes, sigmas, noises, blended, floors = [], [], [], [], [], []
    found_delays: list[NDArray[np.float64]] = []
    found_strengths: list[NDArray[np.float64]] = []
    expected = None if expected_planes is None else _expected_delays(expected_planes, array, samples_per_metre) + latency
    # the noise as the end of the response shows it, with every arrival's ringing in: the
    # thresholds on it were set that way
    end_noises = noise_floors(ringing, end)
    for channel, peaks in enumerate(find_peaks_per_channel(
        h, PeakMethod.DEFAULT, start=int(start), end=end, bandwidth=direct.bandwidth, expected=expected,
        detection_sigmas=settings.detection_sigmas, expected_sigmas=settings.expected_sigmas,
        sidelobe_refit=settings.sidelobe_refit, diffuse_sigmas=settings.diffuse_sigmas, noises=end_noises,
        floor_rirs=floored, pulse=pulse, max_peaks=settings.max_peaks,
        full_end=int(np.ceil(settings.full_path_m * samples_per_metre + latency)),
    )):
        assert peaks.fit_residuals is not None and peaks.local_floors is not None  # the pulse fit leaves both
        found_delays.append(peaks.delays_samples - latency)
        found_strengths.append(np.abs(peaks.amplitudes) * found_delays[-1])
        # The spread a pulse fit leaves: the noise floor, or the fit's own residual where an
        # unresolved neighbour bends the pulse (3 degrees of freedom left on 5 samples).
        local = peaks.local_floors
        # where the room's diffuse tail, not the noise, is the floor around an echo (the local
        # floor well above the noise measured at the end of the response), it is the floor
        diffuse = local > DIFFUSE_FACTOR * peaks.noise_sigma
        floor = np.where(diffuse, local, peaks.noise_sigma)
        # there an echo must stand out of the floor around it by `diffuse_sigmas` (peaks of the
        # tail itself pass a threshold set by the noise at the end); the tail is no white noise,
        # and the grouping's tests across four channels keep out what chance lifts that far
        kept = stands_out(peaks.amplitudes, local, peaks.noise_sigma, settings.diffuse_sigmas)
        floor, residuals, amplitude = floor[kept], peaks.fit_residuals[kept], peaks.amplitudes[kept]
        noise = np.maximum(floor, np.sqrt(residuals / 3.0))
        spread = noise / np.maximum(np.abs(amplitude), 1e-300) / np.sqrt(information)
        # and the model's own error where a neighbour lies on the pulse's support
        crowded = neighbour_timing_error(peaks.delays_samples, peaks.amplitudes, direct.bandwidth, crowding)[kept]
        delays.append(peaks.delays_samples[kept] - latency)  # the latency out: times of flight
        amplitudes.append(amplitude)
        sigmas.append(np.sqrt(spread**2 + timing_floor**2 + crowded**2))
        noises.append(noise)
        floors.append(floor)
        blended.append(residuals > np.maximum(settings.misfit_sigmas**2 * floor**2, (misfit * amplitude) ** 2))
    groups = group_consistent(
        delays, amplitudes, sigmas, array.microphones, samples_per_metre, settings.grouping_chi2, amplitude_sigmas=noises,
        bent=blended, merged_check=_MergedEchoes(
            h, latency, direct.bandwidth, delays, floors, timing_floor, crowding, settings.misfit_sigmas, misfit, settings.grouping_chi2),
    )
    if len(groups) == 0:
        return []
    virtual = groups.located.positions
    normals, offsets = wall_bisector(virtual, array.source)
    jacobian = wall_point_jacobian(virtual, array.source)
    covariances = jacobian @ groups.located.covariances @ np.transpose(jacobian, (0, 2, 1))
    channel_strengths = np.stack([np.abs(amplitudes[ch][groups.peak_index[:, ch]]) * groups.delays_samples[:, ch]
                                  for ch in range(h.shape[0])], axis=1)
    strengths = np.median(channel_strengths, axis=1)
    # every peak found, whether or not it stood out enough to be grouped: an echo off a wall
    # too faint to be heard on its own may still show that another echo came off it as well
    found = FoundPeaks(found_delays, found_strengths, array.microphones, samples_per_metre)
    confidence = _first_order_confidence(normals, offsets, virtual, array.source, settings, strengths, found, groups.located.covariances)
    # A peak `grouping.MERGED_AMPLITUDE_RATIO` times as strong (amplitude x path) as its
    # group's weakest holds another arrival, and its fit lies between the two: it is bent as
    # well (on 390 saved band-limited hybrid poses, 17 of 81 such usable observations with one
    # merged channel matched no wall, and 11 of 26 with two). Three are the floor and ceiling
    # seen from half height, their echoes coinciding at the base microphones by symmetry: the
    # fit lies on both.
    merged = merged_peaks(channel_strengths) & ~groups.resolved
    merged &= (np.sum(merged, axis=1) <= 2)[:, None]
    # an echo bent by an unresolved neighbour gives a less certain wall, unless one channel
    # alone was bent and the other three, which the grouping then located it from, fix the
    # wall's direction to within `bent_angle_sigma_deg` (a merged peak resolved into its two
    # echoes bends neither, unless which is which is unknown)
    bent_channels = np.sum([(blended[ch][groups.peak_index[:, ch]] & ~groups.resolved[:, ch]) | groups.ambiguous[:, ch] | merged[:, ch]
                            for ch in range(h.shape[0])], axis=0)
    poorly_fixed = angle_sigmas_deg(normals, offsets, covariances) > settings.bent_angle_sigma_deg
    bent = (bent_channels >= 2) | ((bent_channels == 1) & poorly_fixed)
    confidence = np.where(bent, settings.blended_confidence * confidence, confidence)
    order = np.argsort(offsets)
    return [
        WallObservation(normals[g], float(offsets[g]), covariances[g], virtual[g], groups.delays_samples[g], float(confidence[g]))
        for g in order
    ]


#: Two arrivals further apart than this many pulse widths (1 / B samples, the sinc's first
#: zero) show as two peaks, unless one is far the weaker: one peak holds no such pair.
MERGED_SEPARATION = 1.5


@dataclass(frozen=True, eq=False)
class _MergedEchoes:
    """A peak resolved into two merged echoes (`grouping.MergedCheck`): two pulses fitted to
    the response around it, each drawn towards where and how strong its other channels say it
    is. It is those two where the fit leaves no more residual than an unbent pulse's, agrees
    with what the other channels say (the priors' chi-square within the gate), puts the two
    within MERGED_SEPARATION pulse widths and makes them together as strong as their other
    channels say."""

    responses: NDArray[np.float64]
    latency: float
    bandwidth: float
    delays: list[NDArray[np.float64]]
    floors: list[NDArray[np.float64]]
    timing_floor: float
    crowding: float  # `neighbour_timing_error`'s error per unit ratio (pulse widths; 0: none)
    misfit_sigmas: float
    misfit: float
    chi2_gate: float

    def __call__(self, channels: NDArray[np.int64], peaks: NDArray[np.int64], arrivals: NDArray[np.float64],
                 arrival_sigmas: NDArray[np.float64], amplitudes: NDArray[np.float64],
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        # the noise, or where there is little, the least misfit an unbent pulse's fit may leave
        floor = np.array([self.floors[ch][peak] for ch, peak in zip(channels, peaks)])
        floor = np.maximum(floor, self.misfit * amplitudes.max(axis=1) / self.misfit_sigmas)
        merged = np.array([self.delays[ch][peak] for ch, peak in zip(channels, peaks)]) + self.latency
        tau, spread, fitted, data, prior, samples = fit_merged_pulses(
            self.responses, channels, arrivals + self.latency, np.maximum(arrival_sigmas, self.timing_floor), amplitudes,
            (AMPLITUDE_SPREAD - 1.0) * amplitudes, floor, self.bandwidth, merged,
        )
        # the residual an unbent pulse may leave on its 5 samples, pro rata
        allowed = self.misfit_sigmas**2 * np.maximum(samples, 1) / (2 * HALF_WIDTH + 1)
        misfit = np.maximum(data / allowed, prior / self.chi2_gate)
        # the two together as strong as their other channels say (each alone is ill told apart
        # from the other where they nearly coincide), as a group's channels must agree
        total, expected = fitted.sum(axis=1), amplitudes.sum(axis=1)
        agree = np.log(AMPLITUDE_SPREAD) + AMPLITUDE_SIGMAS * floor / expected
        misfit[np.abs(np.log(np.maximum(total, 1e-300) / expected)) > agree] = np.inf
        # two arrivals so far apart would have shown as two peaks
        misfit[np.abs(tau[:, 1] - tau[:, 0]) > MERGED_SEPARATION / self.bandwidth] = np.inf
        # the two lie on each other's support: the model's own error there
        crowded = pair_timing_error(fitted, self.bandwidth, self.crowding)
        return tau - self.latency, np.sqrt(spread**2 + self.timing_floor**2 + crowded**2), misfit


def angle_sigmas_deg(normals: NDArray[np.float64], offsets: NDArray[np.float64], covariances: NDArray[np.float64]) -> NDArray[np.float64]:
    """Standard deviation (degrees) of each wall's direction: the spread of its wall point
    -d n across the normal, over the distance d."""
    across = np.eye(3)[None, :, :] - normals[:, :, None] * normals[:, None, :]
    lateral = np.einsum("gij,gjk,gki->g", across, covariances, across)
    return np.degrees(np.sqrt(np.maximum(lateral, 0.0)) / np.maximum(offsets, 1e-9))


def _expected_delays(planes: ArrayLike, array: ArrayGeometry, samples_per_metre: float) -> NDArray[np.float64]:
    """Arrival (samples) at every microphone of the first-order echo of each plane, (M, K)."""
    p = np.atleast_2d(np.asarray(planes, dtype=np.float64)).reshape(-1, 4)
    if p.shape[0] == 0:
        return np.zeros((array.n_microphones, 0))
    normals = p[:, :3] / np.linalg.norm(p[:, :3], axis=1, keepdims=True)
    offsets = p[:, 3] / np.linalg.norm(p[:, :3], axis=1)
    images = array.source[None, :] - 2.0 * (normals @ array.source + offsets)[:, None] * normals
    return np.linalg.norm(array.microphones[:, None, :] - images[None, :, :], axis=2) * samples_per_metre


#: The in-scan image test mirrors in at most this many of the scan's walls, nearest first.
MAX_EXPLAINERS = 12
#: Its tolerance grows with the echo's path by this much per metre: the mirrors' angle
#: errors (a few tenths of a degree through a band-limited chain) move an image so.
IMAGE_TOLERANCE_PER_PATH = 0.02
#: A wall the scan did not hear shows in the response where every channel has a peak within
#: this many samples of its echo's arrival, all shifted alike by up to the error its position
#: takes from the echo's image and the heard wall: PARTNER_SHIFT_PER_PATH of the echo's path
#: (the wall's angle error), or PARTNER_SPREAD_SIGMAS standard deviations of the image's
#: position where more (a far image through a band-limited chain is known to 0.1 m) ...
PARTNER_TOLERANCE_SAMPLES = 1.0
PARTNER_SHIFT_PER_PATH = 0.01
PARTNER_SPREAD_SIGMAS = 3.0
#: ... at least this many times as strong (amplitude x path) as the echo it would explain
#: (a first-order echo loses one reflection less; absorption and the diffuse field spread it).
PARTNER_STRENGTH = 0.5


@dataclass(frozen=True, eq=False)
class FoundPeaks:
    """Every peak the pulse fit found in each channel, heard or not: times of flight (samples)
    and strengths (|amplitude| x time of flight)."""

    delays: list[NDArray[np.float64]]
    strengths: list[NDArray[np.float64]]
    microphones: NDArray[np.float64]
    samples_per_metre: float

    @functools.cached_property
    def flat(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Every channel's delays and strengths end to end, and where each channel starts."""
        starts = np.concatenate([[0], np.cumsum([d.size for d in self.delays])]).astype(np.int64)
        return np.concatenate(self.delays).astype(np.float64), np.concatenate(self.strengths).astype(np.float64), starts


@njit(cache=True)
def _echo_in_every_channel(delays, strengths, starts, arrivals, strength, shift, tolerance):
    """Whether, for one of the images whose arrivals (K, M; samples) are given, every channel
    of the flat peaks (`FoundPeaks.flat`) has a peak `strength` strong where its echo arrives:
    one in channel 0 within `shift` of the image's arrival there, and one in every other
    channel within `tolerance` of its arrival moved alike."""
    for k in range(arrivals.shape[0]):
        for p in range(starts[0], starts[1]):
            if strengths[p] < strength or abs(delays[p] - arrivals[k, 0]) > shift:
                continue
            moved = delays[p] - arrivals[k, 0]
            every = True
            for c in range(1, starts.size - 1):
                heard = False
                for q in range(starts[c], starts[c + 1]):
                    if strengths[q] >= strength and abs(delays[q] - arrivals[k, c] - moved) <= tolerance:
                        heard = True
                        break
                if not heard:
                    every = False
                    break
            if every:
                return True
    return False


def _first_order_confidence(
    normals: NDArray[np.float64], offsets: NDArray[np.float64], virtual: NDArray[np.float64], source: NDArray[np.float64],
    settings: FrontendSettings, strengths: NDArray[np.float64], found: FoundPeaks, covariances: NDArray[np.float64],
) -> NDArray[np.float64]:
    """`phantom_confidence` for a wall whose echo was reflected (halfway between the loudspeaker
    and its image) behind a nearer observed wall or on it (within `front_margin_m`: a
    right-angled corner's or edge's echo, whose bisector plane passes through the edge and
    which was reflected on the edge, both walls heard or not), or whose image source is the
    loudspeaker mirrored in two or three walls of the same scan heard at shorter paths, or in
    one such wall and one the scan did not hear but whose own echo the response holds
    (`found`: a peak in every channel where it arrives, `PARTNER_STRENGTH` times the echo's
    `strengths`; `covariances` of the image sources say how well known that arrival is);
    else 1."""
    # where each echo was reflected: halfway between the loudspeaker and its image
    reflected = 0.5 * (virtual + source[None, :])
    signed = reflected @ normals.T + offsets[None, :]  # [j, i]: echo j's reflection point against plane i
    # behind a nearer wall, or on it: the image of a right-angled corner or edge, its bisector
    # plane through the edge and its reflection point on it, the other wall perhaps unheard
    phantom = np.any((signed < settings.front_margin_m) & (offsets[None, :] < offsets[:, None]), axis=1)
    if settings.image_tolerance_m is not None:
        path = np.linalg.norm(virtual - source[None, :], axis=1)
        # the walls' own angle errors move a mirrored image in proportion to its path
        tolerance = np.maximum(settings.image_tolerance_m, IMAGE_TOLERANCE_PER_PATH * path)
        spreads = np.sqrt(np.trace(covariances, axis1=1, axis2=2))
        _images_in_scan(np.argsort(path), phantom, np.ascontiguousarray(virtual), np.ascontiguousarray(source, dtype=np.float64),
                        np.ascontiguousarray(np.column_stack([normals, offsets])), tolerance, path, np.ascontiguousarray(strengths, dtype=np.float64),
                        spreads, *found.flat, found.microphones, found.samples_per_metre)
    return np.where(phantom, settings.phantom_confidence, 1.0)


@njit(cache=True)
def _images_in_scan(order, phantom, virtual, source, planes, tolerance, path, strengths, spreads, delays, found_strengths,
                    starts, microphones, samples_per_metre):
    """`_first_order_confidence`'s image test, shortest path first, marking `phantom` in place:
    an echo explained as an image of two or three walls not explained so far (the nearest
    MAX_EXPLAINERS), or `_off_unheard_wall`, is a phantom; any other explains the later ones."""
    explainers = np.empty(order.size, dtype=np.int64)
    n_explainers = 0
    for g in order:
        if phantom[g]:
            continue
        nearest = planes[explainers[: min(n_explainers, MAX_EXPLAINERS)]]
        if n_explainers >= 2 and explained_kernel(virtual[g : g + 1], source.reshape(1, 3), nearest[:, :3].copy(),
                                                  nearest[:, 3].copy(), tolerance[g : g + 1], 3)[0]:
            phantom[g] = True
        elif _off_unheard_kernel(virtual[g], source, nearest, path[g], strengths[g], tolerance[g], spreads[g], delays,
                                 found_strengths, starts, microphones, samples_per_metre):
            phantom[g] = True
        else:
            explainers[n_explainers] = g
            n_explainers += 1


def _off_unheard_wall(
    virtual: NDArray[np.float64], source: NDArray[np.float64], walls: NDArray[np.float64], path: float, strength: float,
    tolerance_m: float, found: FoundPeaks, spread_m: float = 0.0,
) -> bool:
    """Whether the echo is the loudspeaker mirrored in one of `walls` and in a wall whose own,
    shorter, echo the response holds though the scan did not hear it; `spread_m` is the
    standard deviation of the echo's image source (the root of its covariance's trace)."""
    return bool(_off_unheard_kernel(
        np.asarray(virtual, dtype=np.float64), np.asarray(source, dtype=np.float64), np.ascontiguousarray(walls, dtype=np.float64).reshape(-1, 4),
        float(path), float(strength), float(tolerance_m), float(spread_m), *found.flat, found.microphones, found.samples_per_metre))


@njit(cache=True)
def _off_unheard_kernel(virtual, source, walls, path, strength, tolerance, spread, delays, strengths, starts, microphones,
                        samples_per_metre):
    """`_off_unheard_wall` on `FoundPeaks.flat`."""
    if walls.shape[0] == 0:
        return False
    shift = PARTNER_TOLERANCE_SAMPLES + max(PARTNER_SHIFT_PER_PATH * path, PARTNER_SPREAD_SIGMAS * spread) * samples_per_metre
    partners = partner_kernel(virtual, source, walls).reshape(-1, 3)  # wall by wall, two each
    arrivals = np.empty((partners.shape[0], microphones.shape[0]))
    n_shorter = 0
    for k in range(partners.shape[0]):
        if np.sqrt(np.sum((partners[k] - source) ** 2)) < path - tolerance:
            for mic in range(microphones.shape[0]):
                arrivals[n_shorter, mic] = np.sqrt(np.sum((partners[k] - microphones[mic]) ** 2)) * samples_per_metre
            n_shorter += 1
    return n_shorter > 0 and _echo_in_every_channel(delays, strengths, starts, arrivals[:n_shorter], PARTNER_STRENGTH * strength,
                                                    shift, PARTNER_TOLERANCE_SAMPLES)
