"""Playback and recording: periodic excitation, circular convolution, noise at a given SNR."""

import numpy as np
import pytest
from scipy.signal import max_len_seq

from sim import SimulationError, add_noise, periodic_recording, record


def test_one_steady_state_period_equals_the_middle_of_a_linear_convolution():
    rng = np.random.default_rng(0)
    excitation = 2.0 * max_len_seq(10)[0] - 1.0
    rirs = rng.standard_normal((4, 700))
    period = excitation.size
    for channel, rir in zip(periodic_recording(excitation, rirs), rirs):
        linear = np.convolve(np.tile(excitation, 3), rir)  # the thesis's three periods
        np.testing.assert_allclose(channel, linear[period : 2 * period], atol=1e-9)


def test_ideal_excitation_returns_the_true_rirs():
    rirs = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(record(rirs, None), rirs)


@pytest.mark.parametrize("snr_db", [0.0, 20.0, 45.0])
def test_noise_has_the_requested_snr(snr_db):
    rng = np.random.default_rng(1)
    clean = np.sin(np.linspace(0, 400, 32767))[None, :] * np.array([[1.0], [0.1], [3.0], [0.5]])
    noisy = add_noise(clean, snr_db, rng)
    measured = 10 * np.log10(np.mean(clean**2, axis=1) / np.mean((noisy - clean) ** 2, axis=1))
    np.testing.assert_allclose(measured, snr_db, atol=0.2)


def test_noise_is_reproducible_from_the_generator():
    clean = np.ones((4, 100))
    a = record(clean, None, snr_db=10.0, rng=np.random.default_rng(7))
    b = record(clean, None, snr_db=10.0, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_a_period_shorter_than_the_rir_is_refused():
    with pytest.raises(SimulationError, match="time-alias"):
        periodic_recording(np.ones(100), np.ones((4, 101)))


def test_nan_in_a_recording_is_refused():
    with pytest.raises(SimulationError, match="NaN"):
        record(np.array([[0.0, np.nan]]), None)
    with pytest.raises(SimulationError, match="Generator"):
        record(np.ones((1, 4)), None, snr_db=3.0)
