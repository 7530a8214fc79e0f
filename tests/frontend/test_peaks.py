"""Peak timing: the three estimators, the noise-derived threshold, and the Cramer-Rao bound."""

import numpy as np
import pytest

from frontend.errors import AcousticSlamError
from frontend.peaks import PeakMethod, find_peaks
from frontend.pulse import OFFSETS, PETERSON_BANDWIDTH, fit_merged_pulses, sinc_and_slope
from sim import Pulse, render_rirs

RNG_TAUS = np.random.default_rng(11).uniform(0.0, 1.0, 300)


def isolated_pulse_errors(method: PeakMethod, bandwidth=None) -> np.ndarray:
    errors = []
    for frac in RNG_TAUS:
        tau = 60.0 + frac
        rir = render_rirs([[20.3, tau]], [[5.0, 1.0]], 200, Pulse.PETERSON)[0]
        peaks = find_peaks(rir, method, start=40, bandwidth=bandwidth)
        assert len(peaks) == 1
        errors.append(peaks.delays_samples[0] - tau)
    return np.array(errors)


def test_baseline_error_is_the_quantisation_floor():
    """Integer picking of a uniform fractional delay: RMS 1/sqrt(12) = 0.289 samples."""
    rms = np.sqrt(np.mean(isolated_pulse_errors(PeakMethod.BASELINE) ** 2))
    assert rms == pytest.approx(1 / np.sqrt(12), rel=0.08)


def test_quadratic_is_biased_and_the_pulse_fit_is_not():
    quadratic = np.sqrt(np.mean(isolated_pulse_errors(PeakMethod.QUADRATIC) ** 2))
    default = np.sqrt(np.mean(isolated_pulse_errors(PeakMethod.DEFAULT) ** 2))
    assert 0.01 < quadratic < 0.1  # the thesis's ~0.03 sample bias floor
    assert default < 1e-6


def test_bandwidth_is_measured_on_the_strongest_peak():
    peterson = render_rirs([[20.3]], [[5.0]], 60, Pulse.PETERSON)[0]
    assert find_peaks(peterson, start=10).bandwidth == pytest.approx(PETERSON_BANDWIDTH, abs=1e-6)
    k = np.arange(80.0)
    full_band = np.sinc(k - 40.37) * np.hanning(80)  # a windowed full-band fractional delay
    assert find_peaks(full_band).bandwidth == pytest.approx(1.0, abs=0.02)


def test_overlapping_and_hidden_arrivals_are_fitted_jointly():
    taus = [[20.0, 70.2, 73.4, 100.6, 102.9]]  # 3.2 apart (two maxima); 2.3 apart, 5x weaker
    rir = render_rirs(taus, [[5.0, 1.0, 0.8, 1.0, 0.2]], 200, Pulse.PETERSON)[0]
    peaks = find_peaks(rir, start=40, bandwidth=PETERSON_BANDWIDTH)
    np.testing.assert_allclose(peaks.delays_samples, taus[0][1:], atol=1e-6)
    np.testing.assert_allclose(peaks.amplitudes, [1.0, 0.8, 1.0, 0.2], atol=1e-6)


def test_the_sinc_turned_a_sample_at_a_time_is_the_sinc_to_rounding():
    from frontend.pulse import sinc_at, sinc_rows

    rng = np.random.default_rng(3)
    for bandwidth in (0.3, 0.6, 0.9, 1.0):
        for _ in range(50):
            centre = rng.uniform(-0.5, 0.5)  # the pulse's delay from the sample nearest it
            values, slopes = np.zeros((2, 12)), np.zeros((2, 12))
            sinc_rows(-6.0 - centre, 1, 11, 6, bandwidth, values, slopes, 1)
            expected = np.array([sinc_at(j - 6.0 - centre, bandwidth) for j in range(1, 11)])
            np.testing.assert_allclose(values[1, 1:11], expected[:, 0], rtol=0, atol=1e-14)
            np.testing.assert_allclose(slopes[1, 1:11], expected[:, 1], rtol=0, atol=1e-13)
            assert not np.any(values[[0], :]) and values[1, 0] == values[1, 11] == 0.0  # only the row and range asked
    values, slopes = np.zeros((1, 5)), np.zeros((1, 5))
    sinc_rows(-2.0, 0, 5, 2, 0.6, values, slopes, 0)  # a pulse exactly on a sample
    assert values[0, 2] == 1.0 and slopes[0, 2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(values[0], np.sinc(0.6 * np.arange(-2, 3)), atol=1e-14)


def test_the_joint_fit_small_solver_agrees_with_lapack():
    """The joint fit's in-kernel Gaussian elimination against numpy's LAPACK solve, on
    normal-equation matrices like its own (symmetric, positive, some badly conditioned)."""
    from frontend.pulse import _solve_in_place

    rng = np.random.default_rng(4)
    for size in (2, 4, 6, 10):
        for condition in (1.0, 1e6):
            jacobian = rng.normal(size=(size, size + 3)) * np.logspace(0, np.log10(condition), size)[:, None]
            normal, rhs = jacobian @ jacobian.T, rng.normal(size=size)
            expected = np.linalg.solve(normal, rhs)
            solved = rhs.copy()
            _solve_in_place(normal.copy(), solved)
            np.testing.assert_allclose(solved, expected, rtol=1e-8 * condition, atol=1e-12)


def test_threshold_follows_the_noise_floor_and_noise_makes_no_peaks():
    rng = np.random.default_rng(2)
    noise = 0.01 * rng.standard_normal(32767)
    peaks = find_peaks(noise, PeakMethod.BASELINE)
    assert peaks.noise_sigma == pytest.approx(0.01, rel=0.1)
    assert peaks.threshold == pytest.approx(0.06, rel=0.1)
    assert len(peaks) == 0


def crb_rms_samples(snr_db: float, bandwidth: float) -> tuple[float, float]:
    """The Cramer-Rao bound on tau for the 5-sample pulse A sinc(B (k - tau)) in white noise,
    amplitude unknown, at matched-filter SNR A^2 sum g^2 / sigma^2; RMS over the delay."""
    variances = []
    energies = []
    for frac in np.linspace(-0.5, 0.5, 201):
        g, slope = sinc_and_slope(OFFSETS - frac, bandwidth)
        perp = slope - (slope @ g) / (g @ g) * g
        variances.append(1.0 / (perp @ perp))  # per unit A^2 / sigma^2
        energies.append(g @ g)
    sigma2 = np.mean(energies) / 10 ** (snr_db / 10)  # noise variance for A = 1
    return float(np.sqrt(sigma2 * np.mean(variances))), float(np.sqrt(sigma2))


@pytest.mark.parametrize("snr_db", [20.0, 30.0])
def test_pulse_fit_timing_is_within_1_5x_of_the_cramer_rao_bound(snr_db):
    bound, sigma = crb_rms_samples(snr_db, PETERSON_BANDWIDTH)
    rng = np.random.default_rng(int(snr_db))
    errors = []
    for frac in rng.uniform(0.0, 1.0, 600):
        tau = 50.0 + frac
        rir = render_rirs([[tau]], [[1.0]], 128, Pulse.PETERSON)[0] + sigma * rng.standard_normal(128)
        peaks = find_peaks(rir, start=45, end=57, threshold=0.5, bandwidth=PETERSON_BANDWIDTH)
        assert len(peaks) == 1
        errors.append(peaks.delays_samples[0] - tau)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"echo SNR {snr_db:.0f} dB: RMS {rms:.4f} samples, CRB {bound:.4f}, ratio {rms / bound:.2f}")
    assert rms <= 1.5 * bound


def test_bad_rirs_are_refused():
    with pytest.raises(AcousticSlamError, match="NaN"):
        find_peaks(np.array([0.0, np.inf, 1.0]))
    with pytest.raises(AcousticSlamError, match="1-D"):
        find_peaks(np.zeros((2, 10)))


def test_a_band_limited_pulse_is_timed_with_its_neighbours_sidelobes_taken_out():
    # two full sinc pulses (a band-limited chain's, B = 0.5: sidelobes of 21 % at 3 samples,
    # 13 % at 5) 5.3 samples apart, no noise: each rings onto the other's support
    from frontend.peaks import find_peaks_per_channel

    k = np.arange(400, dtype=np.float64)
    arrivals, amplitudes = np.array([200.3, 205.6]), np.array([1.0, 0.6])
    rir = sum(a * np.sinc(0.5 * (k - t)) for t, a in zip(arrivals, amplitudes))

    def timing_error(refit: bool) -> float:
        found = find_peaks_per_channel(rir[None], start=150, end=260, threshold=0.05, bandwidth=0.5, sidelobes=0.21,
                                       sidelobe_refit=refit)[0]
        return np.max(np.abs(np.sort(found.delays_samples) - arrivals)) if len(found) == 2 else np.inf

    assert timing_error(True) < 0.01 and timing_error(False) > 0.05


def test_a_pulse_rings_where_its_sidelobes_are_the_sincs_and_not_where_noise_alone_lifts_them():
    # Peterson's pulse (truncated at 2 samples) at 20 dB rings no more than noiselessly; a
    # band-limited chain's full sinc does, as measured on the direct sound of four channels
    from frontend.peaks import rings

    rng = np.random.default_rng(4)
    delays = np.array([[40.3], [41.7], [39.2], [40.9]])
    k = np.arange(200, dtype=np.float64)
    peterson = render_rirs(delays, np.ones((4, 1)), 200, Pulse.PETERSON)
    sinc = np.stack([np.sinc(0.5 * (k - d[0])) for d in delays])
    strongest = lambda h: np.argmax(h, axis=1)  # noqa: E731
    for noise in (0.0, 0.05):
        noisy = lambda h: h + noise * rng.standard_normal(h.shape)  # noqa: E731
        assert not rings(noisy(peterson), strongest(peterson), PETERSON_BANDWIDTH)
        assert rings(noisy(sinc), strongest(sinc), 0.5)



@pytest.mark.parametrize("seed", range(8))
def test_looking_for_hidden_arrivals_only_beside_echoes_that_stand_out_hears_the_same_walls(seed, monkeypatch):
    """A reverberant response (built-in engine, image order 6, reflection 0.9, random room and
    pose): searching the fit's residual only beside pulses that stand `diffuse_sigmas` out of a
    diffuse floor fits fewer pulses than searching beside every bent one, and hears the same
    walls to a micrometre."""
    import frontend.observe
    from frontend import observe_walls
    from frontend.array import DEFAULT_ARRAY
    from sim import Pose, ShoeboxRoom, transducers
    from sim.engines import BuiltinEngine

    rng = np.random.default_rng(seed)
    room = rng.uniform([4.0, 4.0, 2.6], [9.0, 9.0, 3.5])
    body = transducers(Pose(*rng.uniform(1.0, room - 1.0), rng.uniform(-np.pi, np.pi)))
    rirs = BuiltinEngine(ShoeboxRoom(room, 0.9), 6).rirs(body.source, body.microphones, DEFAULT_ARRAY.fs, DEFAULT_ARRAY.c,
                                                         8192, rng)
    rirs = rirs + rng.normal(0.0, 1e-4 * np.abs(rirs).max(), rirs.shape)  # about what MLS-15 leaves at 30 dB
    fitted = {}

    def counting(search_everywhere):
        def find(*args, **kwargs):
            if search_everywhere:
                kwargs["diffuse_sigmas"] = None
            peaks = find_peaks_per_channel(*args, **kwargs)
            fitted[search_everywhere] = sum(len(p) for p in peaks)
            return peaks
        return find

    from frontend.peaks import find_peaks_per_channel
    from frontend.settings import FrontendSettings
    whole = FrontendSettings(max_peaks=None)  # the dense late echoes too, where most bent pulses are
    heard = {}
    for search_everywhere in (False, True):
        monkeypatch.setattr(frontend.observe, "find_peaks_per_channel", counting(search_everywhere))
        heard[search_everywhere] = [(o.offset_m, *o.normal) for o in observe_walls(rirs, DEFAULT_ARRAY.fs, settings=whole)
                                    if o.first_order_confidence >= 0.5]
    assert fitted[False] < fitted[True]
    assert len(heard[False]) >= 4
    np.testing.assert_allclose(heard[False], heard[True], atol=1e-6)


def test_a_search_ends_before_any_channels_next_peak_once_one_has_enough_but_never_inside_the_full_path():
    from frontend.peaks import search_end

    rows = [np.array([10, 20, 30, 40]), np.array([12, 25]), np.array([11, 19, 29, 35, 50])]
    assert search_end(rows, 3, 100) == 35  # the third row's fourth peak; the first row's is at 40
    assert search_end(rows, 3, 100, full_end=38) == 38  # ... but the search holds on to 38
    assert search_end(rows, 3, 30) == 30
    assert search_end(rows, 5, 100) == 100  # no row has more than five


def test_a_capped_search_fits_the_same_pulses_before_its_end():
    """Twenty pulses a channel: capped at eight past sample 60, the search keeps the pulses
    before the ninth (in either channel), timed as the whole search times them."""
    rng = np.random.default_rng(5)
    taus = np.sort(rng.uniform(40.0, 400.0, (2, 20)), axis=1)
    taus[:, 1:] += 12.0 * np.arange(1, 20)[None, :]  # well apart
    rirs = render_rirs(taus, rng.uniform(0.5, 1.0, (2, 20)), 800, Pulse.PETERSON)
    from frontend.peaks import find_peaks_per_channel

    whole = find_peaks_per_channel(rirs, start=20, bandwidth=PETERSON_BANDWIDTH)
    capped = find_peaks_per_channel(rirs, start=20, bandwidth=PETERSON_BANDWIDTH, max_peaks=8, full_end=60)
    end = np.rint(taus[:, 8]).min()  # a pulse's peak is at its nearest sample
    for w, c, t in zip(whole, capped, taus):
        np.testing.assert_allclose(w.delays_samples, t, atol=1e-6)
        np.testing.assert_allclose(c.delays_samples, t[np.rint(t) < end], atol=1e-6)
    assert max(c.delays_samples.size for c in capped) == 8  # the channel that ended it


@pytest.mark.parametrize("seed", range(4))
def test_two_merged_pulses_are_resolved_where_one_is_known_from_elsewhere(seed):
    """Two pulses 0.3 to 1.2 samples apart through a 300-8000 Hz chain (B = 0.36) look like one;
    given where one of them is (to 0.03 samples) and only roughly the other (to 0.6 samples,
    start half a sample off), the fit finds both within three of its own standard deviations,
    at 30 dB of echo SNR, and the other one's spread is well under its prior's."""
    rng = np.random.default_rng(seed)
    bandwidth, noise = 0.36, 1.0 / 30.0
    misses = 0
    for _ in range(50):
        tau = np.array([100.0 + rng.uniform(-0.5, 0.5), 0.0])
        tau[1] = tau[0] + rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.2)
        amplitude = rng.uniform(0.6, 1.0, 2)
        k = np.arange(90, 111)
        samples = np.sinc(bandwidth * (k[:, None] - tau[None, :])) @ amplitude + noise * rng.standard_normal(k.size)
        merged = tau @ amplitude / amplitude.sum()
        expected = np.array([tau[0] + 0.03 * rng.standard_normal(), tau[1] + rng.choice([-0.5, 0.5])])
        found, spread, _, _, _, fitted = fit_merged_pulses(samples[None, :], np.array([0]), (expected - 90)[None],
                                                        np.array([[0.03, 0.6]]), amplitude[None] * 1.1, 0.25 * amplitude[None],
                                                        np.array([noise]), bandwidth, np.array([merged - 90]))
        found, spread = found[0] + 90, spread[0]
        assert fitted[0] >= 5
        misses += np.any(np.abs(found - tau) > 3.0 * spread + 0.01)
        assert spread[1] < 0.6
    assert misses <= 3


@pytest.mark.parametrize("bandwidth", [1.0, 0.33])
def test_the_timing_spread_of_pulses_close_together_covers_the_truncated_models_error(bandwidth):
    """Two windowed sinc pulses (a full-band fractional delay, and a 0.33 band) 1.5 to 2.85 pulse
    widths apart, one 0.2 to 5 times the other, no noise: the 5-sample model leaves each
    one's tail on the other's support, and the delays are off by hundredths of a sample.
    `neighbour_timing_error` covers that error (normalized RMS at most 1), an error that is
    there (RMS above a hundredth of a pulse width). A pulse alone gets none."""
    from frontend.peaks import find_peaks_per_channel
    from frontend.pulse import NEIGHBOUR_WIDTHS, neighbour_timing_error

    rng = np.random.default_rng(5)
    k = np.arange(2000, dtype=np.float64)

    def pulse(tau):  # band-limited, a Hann window of 81 taps (pyroomacoustics' fractional delay)
        return bandwidth * np.sinc(bandwidth * (k - tau)) * np.where(np.abs(k - tau) < 40.5, np.cos(np.pi * (k - tau) / 81) ** 2, 0.0)

    errors, sigmas = [], []
    for _ in range(120):
        first = 300 + rng.uniform(0, 1)
        arrivals = np.array([first, first + rng.uniform(1.5, 0.95 * NEIGHBOUR_WIDTHS) / bandwidth])
        amplitudes = np.array([1.0, np.exp(rng.uniform(np.log(0.2), np.log(5.0)))])
        rir = 3 * pulse(100 + rng.uniform(0, 1)) + sum(a * pulse(t) for t, a in zip(arrivals, amplitudes))
        found = find_peaks_per_channel(rir[None] + 1e-5 * rng.standard_normal(k.size), start=200, end=1000, bandwidth=bandwidth)[0]
        nearest = np.argmin(np.abs(found.delays_samples[:, None] - arrivals[None, :]), axis=0)
        if nearest[0] == nearest[1] or np.any(np.abs(found.delays_samples[nearest] - arrivals) > 0.5):
            continue  # the pair seen as one pulse
        errors.append(found.delays_samples[nearest] - arrivals)
        sigmas.append(neighbour_timing_error(found.delays_samples, found.amplitudes, bandwidth)[nearest])
    errors, sigmas = np.concatenate(errors), np.concatenate(sigmas)
    assert errors.size >= 150
    assert np.sqrt(np.mean((errors / sigmas) ** 2)) <= 1.0
    assert np.sqrt(np.mean(errors**2)) > 0.01 / bandwidth
    assert neighbour_timing_error(np.array([300.2, 300.2 + 1.01 * NEIGHBOUR_WIDTHS / bandwidth]), np.ones(2), bandwidth).max() == 0.0
