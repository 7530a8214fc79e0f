"""The pulse beyond the model's support: the sinc's sidelobes, and an equalized chain's own."""

import numpy as np

from frontend.array import DEFAULT_ARRAY
from frontend.direct_sound import measure_direct_sound
from frontend.equalizer import equalize
from frontend.peaks import PeakMethod, find_peaks_per_channel
from frontend.sidelobes import SINC_REACH, TABULATED_REACH, Sidelobes
from sim import Pulse, render_rirs
from sim.engines import transducer_band

FS = 44100.0
N = 8192


def test_a_flat_band_tabulates_as_the_sinc():
    """A spectrum flat over bins 0 .. B n / 2 is the sinc of bandwidth B, to the table's
    resolution (its spectrum taken every eighth bin: the band's edge known to 1 / 1024 cycle a
    sample)."""
    bandwidth = 0.5
    flat = np.ones(int(bandwidth * N / 2))
    offsets = np.linspace(-TABULATED_REACH, TABULATED_REACH, 1001)
    tabulated = Sidelobes.of_spectrum(flat, N, bandwidth)
    assert tabulated.reach == TABULATED_REACH and Sidelobes(bandwidth).reach == SINC_REACH
    np.testing.assert_allclose(tabulated.at(offsets), np.sinc(bandwidth * offsets), atol=2.5e-3)


def _equalized_direct_sound():
    delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 40.3
    rirs = transducer_band(render_rirs(delays[:, None], np.ones((4, 1)), N, Pulse.SINC), FS, (300.0, 8000.0))
    result = equalize(rirs, measure_direct_sound(rirs, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples)
    return result, measure_direct_sound(result.rirs, DEFAULT_ARRAY, FS, 343.0, 300)


def test_the_equalized_pulse_is_tabulated_where_the_sinc_misfits_it():
    """Through 300-8000 Hz the equalized direct sound (its window's samples through the
    equalizer, by the full transform) is its tabulated pulse to within 0.2 % of its height out
    to 40 samples, where the sinc misfits it by some 5 %."""
    result, direct = _equalized_direct_sound()
    pulse = Sidelobes.of_spectrum(result.pulse_spectrum, N, direct.bandwidth)
    for channel, delay in enumerate(direct.delays_samples):
        k = np.arange(int(delay) - 40, int(delay) + 41)
        offsets = k - delay
        model = pulse.at(offsets)
        heard = result.direct[channel, k] * (model @ model) / (model @ result.direct[channel, k])
        beyond = np.abs(offsets) > 2.5
        assert np.max(np.abs(model - heard)[beyond]) < 5e-3
        assert np.max(np.abs(np.sinc(direct.bandwidth * offsets) - heard)[beyond]) > 2e-2


def test_an_equal_neighbour_beyond_the_sincs_reach_is_taken_out():
    """Two equally strong echoes 25 samples apart through the equalized 300-8000 Hz chain, no
    noise: each one's sidelobes on the other, beyond the sinc's 16 samples and unlike the
    sinc's within them, bent their timing by up to 0.017 samples; with the equalized pulse's
    own taken out to 64 samples, by 0.007 at most and mostly under 0.002 (what is left is the
    chain's slow ringing after the earlier echo, which the direct sound's window does not
    hold)."""
    direct_delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 40.3
    echoes = np.array([[600.2, 625.6], [611.7, 636.1], [604.45, 629.3], [607.9, 632.85]])
    arrivals = np.column_stack([direct_delays, echoes])
    gains = np.column_stack([np.ones(4), np.full((4, 2), 0.05)])
    rirs = transducer_band(render_rirs(arrivals, gains, N, Pulse.SINC), FS, (300.0, 8000.0))
    result = equalize(rirs, measure_direct_sound(rirs, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples)
    direct = measure_direct_sound(result.rirs, DEFAULT_ARRAY, FS, 343.0, 300)
    h = result.without_direct_ringing(direct.delays_samples, 8)
    errors = {}
    for name, pulse in (("sinc", Sidelobes(direct.bandwidth)),
                        ("tabulated", Sidelobes.of_spectrum(result.pulse_spectrum, N, direct.bandwidth))):
        peaks = find_peaks_per_channel(h, PeakMethod.DEFAULT, start=500, end=800, bandwidth=direct.bandwidth,
                                       threshold=0.2 * 0.05 * result.rirs.max(), pulse=pulse)
        found = [p.delays_samples[np.argmin(np.abs(p.delays_samples[:, None] - (e + direct.latency_samples - 40.3)[None, :]
                                                   - (direct.delays_samples[ch] - direct_delays[ch])), axis=0)]
                 for ch, (p, e) in enumerate(zip(peaks, echoes))]
        # against the truth, the chain's delay taken out as the direct sound shows it
        errors[name] = np.max(np.abs(np.array(found) - echoes - (direct.delays_samples - direct_delays)[:, None]))
    assert errors["sinc"] > 0.01 and errors["tabulated"] < 0.5 * errors["sinc"]


def test_two_echoes_three_samples_apart_are_not_held_at_a_supports_edge():
    """Two equally strong echoes 3.3 samples apart through the equalized 300-8000 Hz chain, no
    noise, at ten fractions: a fit held on the supports the pulses' separate fits chose left a
    delay at the half sample it was held within (0.1 to 0.2 samples off, as its residual was
    the least; RMS 0.057 samples, largest 0.21); such a fit is no least-squares fit there and is
    not taken (RMS 0.017; the largest, 0.085, another local minimum of the truncated model)."""
    direct_delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 40.3
    errors = []
    for fraction in np.linspace(0.0, 0.9, 10):
        echoes = np.array([[600.0 + fraction + 3 * ch, 603.3 + fraction + 3 * ch] for ch in range(4)])
        gains = np.column_stack([np.ones(4), np.full((4, 2), 0.05)])
        rirs = transducer_band(render_rirs(np.column_stack([direct_delays, echoes]), gains, N, Pulse.SINC), FS,
                               (300.0, 8000.0))
        result = equalize(rirs, measure_direct_sound(rirs, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples)
        direct = measure_direct_sound(result.rirs, DEFAULT_ARRAY, FS, 343.0, 300)
        h = result.without_direct_ringing(direct.delays_samples, 8)
        peaks = find_peaks_per_channel(h, PeakMethod.DEFAULT, start=500, end=800, bandwidth=direct.bandwidth,
                                       threshold=0.01 * result.rirs.max(),
                                       pulse=Sidelobes.of_spectrum(result.pulse_spectrum, N, direct.bandwidth))
        for ch, p in enumerate(peaks):
            for echo in echoes[ch] + direct.delays_samples[ch] - direct_delays[ch]:
                errors.append(np.min(np.abs(p.delays_samples - echo)))
    assert np.sqrt(np.mean(np.square(errors))) < 0.03 and max(errors) < 0.15


def test_an_isolated_echo_is_not_taken_at_its_other_supports_edge():
    """Random echoes through the equalized 300-8000 Hz chain, no noise (40 draws of eight a
    channel, each more than 6 samples from the others): an echo starting near a half sample is
    fitted on both supports it may have, and where the other's fit ended at its half-sample
    edge with the lesser residual it was taken (RMS 0.0129 samples, 99th percentile 0.050,
    largest 0.14). Such a fit is no least-squares fit there and is not taken (0.0108, 0.041,
    0.105)."""
    direct_delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 40.3
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(40):
        times = 300.0 + np.sort(rng.uniform(0.0, 400.0, (4, 8)), axis=1)
        gains = rng.uniform(0.05, 0.3, (4, 8))
        rirs = transducer_band(render_rirs(np.column_stack([direct_delays, times]), np.column_stack([np.ones(4), gains]), N,
                                           Pulse.SINC), FS, (300.0, 8000.0))
        result = equalize(rirs, measure_direct_sound(rirs, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples)
        direct = measure_direct_sound(result.rirs, DEFAULT_ARRAY, FS, 343.0, 300)
        h = result.without_direct_ringing(direct.delays_samples, 8)
        peaks = find_peaks_per_channel(h, PeakMethod.DEFAULT, start=250, end=800, bandwidth=direct.bandwidth, threshold=0.02,
                                       pulse=Sidelobes.of_spectrum(result.pulse_spectrum, N, direct.bandwidth))
        for ch, p in enumerate(peaks):
            echoes = times[ch] + direct.delays_samples[ch] - direct_delays[ch]
            for i, echo in enumerate(echoes):
                if np.min(np.abs(np.delete(echoes, i) - echo)) < 6.0:
                    continue  # on or beside another's support
                error = np.min(np.abs(p.delays_samples - echo))
                if error < 1.0:  # heard
                    errors.append(error)
    assert len(errors) > 900
    assert np.sqrt(np.mean(np.square(errors))) < 0.012 and np.percentile(errors, 99) < 0.045
