"""The exponential sweep against the MLS under a distorting loudspeaker, and the chain's
equalization by its own direct sound."""

import numpy as np
import pytest
from scipy.signal import fftconvolve

from frontend import impulse_responses, observe_walls
from frontend.array import DEFAULT_ARRAY
from frontend.direct_sound import measure_direct_sound
from frontend.equalizer import aligned_delays, equalize
from frontend.mls import mls
from frontend.sweep import deconvolve_sweep, exponential_sweep
from sim import Pose, Pulse, ShoeboxRoom, record, render_rirs, transducers
from sim.engines import BuiltinEngine, transducer_band
from sim.loudspeaker import distorted

FS = 44100.0


def test_the_sweep_deconvolves_a_sparse_response():
    sweep = exponential_sweep(50.0, 20000.0, 0.5, FS)
    h = np.zeros(3000)
    h[[120, 700, 2100]] = [1.0, -0.4, 0.2]
    responses = deconvolve_sweep(fftconvolve(h, sweep.signal)[None, :], sweep, 3000)[0]
    np.testing.assert_allclose(responses[[120, 700, 2100]], [1.0, -0.4, 0.2], atol=2e-3)
    far = np.ones(3000, bool)
    for k in (120, 700, 2100):  # the band-limited pulse's own sidelobes aside
        far[k - 10 : k + 11] = False
    assert np.max(np.abs(responses[far])) < 0.03


def test_the_sweeps_deconvolution_is_the_recording_through_its_inverse_filter():
    """The response is the recording's full linear convolution with the inverse filter from
    sample N - 1 on, whatever the recording's length beyond the sweep and the response asked."""
    sweep = exponential_sweep(50.0, 20000.0, 0.2, FS)
    n = sweep.signal.size
    rng = np.random.default_rng(2)
    for extra, samples in ((0, 500), (3000, 1000), (200, 4000)):
        recording = rng.normal(size=(2, n + extra))
        full = np.stack([np.convolve(row, sweep.inverse) for row in recording])
        expected = np.zeros((2, samples))
        kept = min(samples, recording.shape[1])
        expected[:, :kept] = full[:, n - 1 : n - 1 + kept]
        np.testing.assert_allclose(deconvolve_sweep(recording, sweep, samples), expected, atol=1e-9 * np.abs(full).max())


def test_distortion_stays_out_of_the_sweeps_response_and_spikes_the_mls():
    """One arrival at sample 600 through a distorting loudspeaker: the sweep's harmonics come
    out before its linear response, so the kept response is clean up to the arrival; the MLS
    spreads the distortion over the whole response."""
    h = np.zeros(4000)
    h[600] = 1.0
    sweep = exponential_sweep(50.0, 20000.0, 32767 / FS, FS)
    assert sweep.harmonic_lead_samples(2) > 3000  # the second harmonic lands well before sample 0
    clean = deconvolve_sweep(fftconvolve(h, distorted(sweep.signal, FS, 0.0, periodic=False))[None, :], sweep, 4000)[0]
    dirty = deconvolve_sweep(fftconvolve(h, distorted(sweep.signal, FS, 0.1, periodic=False))[None, :], sweep, 4000)[0]
    before = slice(0, 590)
    assert np.max(np.abs(dirty[before])) < 0.02 * np.max(np.abs(dirty))
    assert np.max(np.abs(dirty[before] - clean[before])) < 0.01 * np.max(np.abs(clean))
    sequence = mls(15)
    spiky = impulse_responses(record(h[None, :], distorted(sequence, FS, 0.1, periodic=True)), sequence)[0]
    linear = impulse_responses(record(h[None, :], distorted(sequence, FS, 0.0, periodic=True)), sequence)[0]
    assert np.max(np.abs(spiky[:590] - linear[:590])) > 10 * np.max(np.abs(dirty[before] - clean[before]))


@pytest.mark.parametrize("pulse", [Pulse.PETERSON, Pulse.SINC])
def test_a_band_passed_chain_is_equalized_to_the_pulse_model(pulse):
    """A 300-8000 Hz Butterworth chain: the sinc model misfits its direct sound by some 10 %;
    equalized by that direct sound it fits to within 1 %, and the walls heard come out within a
    millimetre and a half, at their own times (the equalizer adds no delay). Both ways of
    drawing an arrival between samples: the thesis's truncated pulse and a physical one (with
    which, its direct sound's ringing taken out, the sixth wall is heard too, 1.1 mm off)."""
    room = ShoeboxRoom((6.0, 5.0, 3.0), 0.5)
    pose = Pose(2.0, 1.6, 1.3, 0.4)
    body = transducers(pose, DEFAULT_ARRAY)
    rirs = BuiltinEngine(room, pulse=pulse).rirs(body.source, body.microphones, FS, 343.0, 8192, np.random.default_rng(0))
    passed = transducer_band(rirs, FS, (300.0, 8000.0))
    before = measure_direct_sound(passed, DEFAULT_ARRAY, FS, 343.0)
    assert before.model_misfit > 0.05
    result = equalize(passed, before.delays_samples)
    equalized, bandwidth = result.rirs, result.bandwidth
    after = measure_direct_sound(equalized, DEFAULT_ARRAY, FS, 343.0)
    assert after.model_misfit < 0.01 and 0.36 < bandwidth < 0.6  # the chain is 20 dB down at 8 to 13 kHz
    np.testing.assert_allclose(after.delays_samples, before.delays_samples, atol=0.5)
    truth = room.planes
    normals, offsets = truth[:, :3] @ pose.rotation, truth[:, :3] @ pose.position + truth[:, 3]
    errors = {}
    for o in observe_walls(passed, FS):
        if o.first_order_confidence < 0.5:
            continue
        wall = int(np.argmax(normals @ o.normal))
        # (echoes off two walls that one pose cannot tell from a wall are left to the backend's
        # phantom tests; bench_real_rooms counts them)
        if normals[wall] @ o.normal > np.cos(np.deg2rad(5.0)) and abs(o.offset_m - offsets[wall]) < 0.1:
            errors[wall] = abs(o.offset_m - offsets[wall])
    assert len(errors) >= 3 and max(errors.values()) < 1.5e-3


def test_the_direct_sounds_are_aligned_without_a_pulse_model():
    """Four channels hear one chain that rolls off gently (a loudspeaker's first-order low-pass
    at 4 kHz), the direct sound at fractional delays: the sinc model's fit of a pulse not its
    own is off by a part that changes with the fraction, the cross-spectra's phase is not."""
    n = 4096
    delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 30.0  # a latency: room for the window
    frequency = np.fft.rfftfreq(n, 1.0 / FS)
    arrivals = render_rirs(delays[:, None], np.ones((4, 1)), n, Pulse.SINC)
    heard = np.fft.irfft(np.fft.rfft(arrivals, axis=1) / (1.0 + 1j * frequency / 4000.0), n, axis=1)
    fitted = measure_direct_sound(heard, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples
    spectra = np.fft.rfft(heard * (np.arange(n) < 120), axis=1)  # the direct sounds alone
    aligned = aligned_delays(spectra[:, : n // 2], fitted, n)
    true_differences, fit_differences = np.diff(delays), np.diff(fitted)
    assert np.max(np.abs(fit_differences - true_differences)) > 0.05  # 0.25 samples at this latency
    np.testing.assert_allclose(np.diff(aligned), true_differences, atol=5e-3)
    assert np.mean(aligned) == pytest.approx(np.mean(fitted))


def test_the_direct_sounds_ringing_is_taken_off_the_echoes():
    """The direct sound and one wall's echo, as physical arrivals through 300-8000 Hz, no noise.
    The equalized pulse spans a band with sharp edges and rings, its sidelobes falling as one
    over the distance: the direct sound's, some 30 times the echo, bent the echo's timing by
    up to 0.016 samples a channel (a 0.09 deg wall) before they were taken out."""
    pose = Pose(3.0, 2.5, 1.2, 0.7)
    body = transducers(pose, DEFAULT_ARRAY)
    wall = ShoeboxRoom((6.0, 5.0, 3.0)).planes[0]  # x = 0, 3 m away
    image = body.source - 2.0 * (wall[:3] @ body.source + wall[3]) * wall[:3]
    paths = np.column_stack([np.linalg.norm(body.microphones - body.source, axis=1),
                             np.linalg.norm(body.microphones - image, axis=1)])
    rirs = render_rirs(paths * FS / 343.0 + 40.0, 0.9 ** np.arange(2) / paths, 16384, Pulse.SINC)
    (heard,) = observe_walls(transducer_band(rirs, FS, (300.0, 8000.0)), FS)
    np.testing.assert_allclose(heard.delays, paths[:, 1] * FS / 343.0, atol=2e-3)
    assert heard.offset_m == pytest.approx(3.0, abs=1e-4)


def test_the_chains_slow_ringing_is_left_out_of_the_echoes_timing():
    """The direct sound and the echo of a wall 0.8 m away, a ninth as strong and 174 samples
    later, as physical arrivals through 300-8000 Hz, no noise. The chain's low edge rings for
    milliseconds, past the direct sound's 64-sample window, which cannot measure the chain
    below 689 Hz: with that band kept, the direct sound's slow ringing lay on the echo at a
    tenth of the echo's height and bent its timing by up to 0.08 samples in one channel (0.2 mm
    on the wall). The echoes are timed without that band."""
    pose = Pose(0.8, 2.5, 1.5, 2.0)
    body = transducers(pose, DEFAULT_ARRAY)
    wall = ShoeboxRoom((6.0, 5.0, 3.0)).planes[0]  # x = 0
    image = body.source - 2.0 * (wall[:3] @ body.source + wall[3]) * wall[:3]
    paths = np.column_stack([np.linalg.norm(body.microphones - body.source, axis=1),
                             np.linalg.norm(body.microphones - image, axis=1)])
    arrivals = [transducer_band(render_rirs(paths[:, :k] * FS / 343.0 + 40.0, 0.9 ** np.arange(k) / paths[:, :k], 16384,
                                            Pulse.SINC), FS, (300.0, 8000.0)) for k in (1, 2)]
    alone, rirs = arrivals
    # the direct sound alone, equalized and less the ringing its window shows: what is left
    # where the echo arrives
    result = equalize(alone, measure_direct_sound(alone, DEFAULT_ARRAY, FS, 343.0, 441).delays_samples)
    delays = measure_direct_sound(result.rirs, DEFAULT_ARRAY, FS, 343.0, 441).delays_samples
    near_echo = [slice(int(d) + 164, int(d) + 185) for d in delays]
    timed = result.without_direct_ringing(delays, 8)
    left = [np.abs(timed + result.low_band), np.abs(timed)]
    kept, timed = (max(part[ch, at].max() for ch, at in enumerate(near_echo)) / result.rirs.max() for part in left)
    assert kept > 0.008 and timed < 0.5 * kept
    (heard,) = observe_walls(rirs, FS)
    np.testing.assert_allclose(heard.delays, paths[:, 1] * FS / 343.0, atol=0.01)
    assert heard.offset_m == pytest.approx(0.8, abs=5e-5)


def test_a_chain_without_a_low_edge_keeps_its_low_band():
    """A loudspeaker's first-order low-pass (4 kHz) passes the lowest frequencies, which are
    then the echoes' own and do not ring past the direct sound's window: kept (taking them out
    cost an exponential sweep through such a loudspeaker 80 -> 76 % of the walls heard in
    `bench_real_rooms.py 30 1`). Through a band-pass they are taken out, whatever its low edge:
    kept, a 50 Hz edge's ringing cost the hybrid rooms 92 -> 80 % of the walls."""
    n = 4096
    delays = DEFAULT_ARRAY.direct_distances_m * FS / 343.0 + 30.0
    frequency = np.fft.rfftfreq(n, 1.0 / FS)
    arrivals = render_rirs(delays[:, None], np.ones((4, 1)), n, Pulse.SINC)
    low_passed = np.fft.irfft(np.fft.rfft(arrivals, axis=1) / (1.0 + 1j * frequency / 4000.0), n, axis=1)
    # a chain's edge below what the window can tell (689 Hz) passes the window's few samples
    # whole at 0 Hz; the whole response shows the edge
    band_passed = [transducer_band(arrivals, FS, band) for band in ((300.0, 8000.0), (50.0, 8000.0), (20.0, 16000.0))]
    for heard, kept in ((low_passed, True), *((b, False) for b in band_passed)):
        result = equalize(heard, measure_direct_sound(heard, DEFAULT_ARRAY, FS, 343.0, 300).delays_samples)
        assert (result.low_band is None) == kept
        spectrum = np.abs(np.fft.rfft(result.direct, axis=1)).mean(axis=0)
        low = spectrum[frequency < 150.0].mean() / spectrum.max()
        assert (low > 0.5) if kept else (low < 0.05)


@pytest.mark.parametrize("band", [(100.0, 8000.0), (300.0, 8000.0)])
def test_the_chains_slow_ringing_does_not_lift_the_floor_of_the_near_walls(band):
    """Poses 1 to 2 m from three walls of a reverberant box (reflection 0.9, image order 2),
    heard through a band-pass. The floors are measured with the band the echoes are timed
    without added back, but for what lies below one cycle over the floor's window: through
    100-8000 Hz that part is the chain's ringing after the direct sound and the near echoes,
    and with it 3 of 32 near walls were heard, with 28 usable observations matching no wall."""
    room = ShoeboxRoom((6.0, 5.0, 3.0), 0.9)
    rng = np.random.default_rng(0)
    near = heard = false = 0
    for _ in range(6):
        pose = Pose(*rng.uniform((1.0, 1.0, 1.0), (2.0, 2.0, 1.6)), rng.uniform(-np.pi, np.pi))
        body = transducers(pose, DEFAULT_ARRAY)
        rirs = BuiltinEngine(room, 2, pulse=Pulse.SINC).rirs(body.source, body.microphones, FS, 343.0, 16384, rng)
        h = transducer_band(rirs, FS, band)
        h += rng.normal(0.0, 1e-4 * np.abs(h).max(), h.shape)
        normals, distances = room.planes[:, :3] @ pose.rotation, room.planes[:, :3] @ pose.position + room.planes[:, 3]
        found = set()
        for o in observe_walls(h, FS):
            if o.first_order_confidence < 0.5:
                continue
            wall = int(np.argmax(normals @ o.normal))
            if normals[wall] @ o.normal > np.cos(np.radians(1.0)) and abs(o.offset_m - distances[wall]) < 0.01:
                found.add(wall)
            else:
                false += 1
        within = {w for w in range(6) if distances[w] <= 2.0}
        near, heard = near + len(within), heard + len(within & found)
    assert heard >= 0.9 * near and false <= 3, (heard, near, false)
