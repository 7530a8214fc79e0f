"""MLS generation (thesis A.4) and the two deconvolutions of one steady-state period."""

import numpy as np
import pytest

from frontend.errors import AcousticSlamError
from frontend.mls import deconvolve, deconvolve_hadamard, has_fast_transform, mls
from frontend.observe import impulse_responses
from sim import periodic_recording


def mls_new(order: int, taps: list[int]) -> list[int]:
    """A literal transcription of the thesis's MATLAB mls_new (appendix A.4)."""
    m = [1] * order
    out = []
    for _ in range(2**order - 1):
        buf = sum(t * x for t, x in zip(taps, m)) % 2
        m = [buf] + m[:-1]
        out.append(m[-1])
    return [2 * bit - 1 for bit in out]


@pytest.mark.parametrize("order", range(3, 19))
def test_length_balance_and_two_valued_autocorrelation(order):
    sequence = mls(order)
    n = 2**order - 1
    assert sequence.size == n
    assert sequence.sum() == 1  # one more +1 than -1
    autocorrelation = np.fft.irfft(np.abs(np.fft.rfft(sequence)) ** 2, n=n) / n
    assert autocorrelation[0] == pytest.approx(1.0)
    np.testing.assert_allclose(autocorrelation[1:], -1.0 / n, atol=1e-9)


@pytest.mark.parametrize(
    "order, taps",
    [(3, [0, 1, 1]), (5, [0, 0, 1, 0, 1]), (8, [0, 0, 0, 1, 1, 1, 0, 1]), (12, [0, 0, 0, 0, 0, 1, 0, 1, 0, 0, 1, 1]),
     (15, [0] * 13 + [1, 1])],
)
def test_sequence_is_the_thesis_register_bit_for_bit(order, taps):
    assert mls(order).astype(int).tolist() == mls_new(order, taps)


@pytest.mark.parametrize("order", [3, 4, 5, 10, 15])  # the transform's stages: two a pass, and one left or none
def test_fft_and_hadamard_deconvolutions_agree_and_recover_the_rir(order):
    rng = np.random.default_rng(order)
    sequence = mls(order)
    rirs = np.zeros((4, sequence.size))
    rirs[:, : min(300, sequence.size)] = rng.standard_normal((4, min(300, sequence.size)))
    recording = periodic_recording(sequence, rirs) + 1e-3 * rng.standard_normal(rirs.shape)
    by_fft = deconvolve(recording, sequence)
    by_hadamard = deconvolve_hadamard(recording, sequence)
    np.testing.assert_allclose(by_fft, by_hadamard, rtol=0, atol=1e-9)
    clean = deconvolve(periodic_recording(sequence, rirs), sequence)
    np.testing.assert_allclose(clean, rirs, rtol=0, atol=1e-10)



@pytest.mark.parametrize("rir_samples", [1, 300, 8192, 32766])
def test_the_first_samples_alone_equal_the_full_deconvolution(rir_samples):
    """(computed in single precision: to 1e-6 of the largest sample, here of a response as
    loud as its noise, where a room's would be 75 dB above it)"""
    rng = np.random.default_rng(rir_samples)
    sequence = mls(15)
    recording = rng.standard_normal((4, sequence.size))
    full = deconvolve_hadamard(recording, sequence)
    first = deconvolve(recording, sequence, rir_samples=rir_samples)
    assert first.dtype == np.float64
    np.testing.assert_allclose(first, full[:, :rir_samples], rtol=0, atol=1e-6 * np.abs(full).max())
    assert deconvolve_hadamard(recording, sequence, rir_samples=rir_samples).shape == (4, rir_samples)


def test_bad_inputs_are_refused():
    sequence = mls(6)
    with pytest.raises(AcousticSlamError, match="order"):
        mls(2)
    with pytest.raises(AcousticSlamError, match="order"):
        mls(19)
    with pytest.raises(AcousticSlamError, match="one steady-state period"):
        deconvolve(np.ones(10), sequence)
    with pytest.raises(AcousticSlamError, match="NaN"):
        deconvolve(np.full(sequence.size, np.nan), sequence)
    with pytest.raises(AcousticSlamError, match="time-alias"):
        deconvolve_hadamard(np.ones(sequence.size), sequence, rir_samples=sequence.size + 1)
    with pytest.raises(AcousticSlamError, match="at least 1"):
        deconvolve(np.ones(sequence.size), sequence, rir_samples=0)
    with pytest.raises(AcousticSlamError, match="2\\^m - 1"):
        deconvolve_hadamard(np.ones(10), np.ones(10))


def test_only_an_m_sequence_takes_the_fast_transform():
    """A +-1 sequence of length 2^m - 1 that is not an m-sequence (the MLS negated, or shuffled)
    is refused by the fast transform, and the frontend deconvolves it by FFT instead."""
    sequence = mls(10)
    assert has_fast_transform(sequence)
    rng = np.random.default_rng(3)
    recording = rng.standard_normal((4, sequence.size))
    for other in (-sequence, rng.permutation(sequence)):
        assert not has_fast_transform(other)
        with pytest.raises(AcousticSlamError, match="m-sequence"):
            deconvolve_hadamard(recording, other)
        np.testing.assert_array_equal(impulse_responses(recording, other), deconvolve(recording, other))
    np.testing.assert_allclose(impulse_responses(recording, sequence), deconvolve(recording, sequence), rtol=0, atol=1e-12)
