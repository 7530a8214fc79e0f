"""Maximum length sequences and their deconvolution (thesis section 2.2, appendix A.4).

The sequence is generated exactly as the thesis's `mls_new`: a Fibonacci shift register
started all ones, the tap row's XOR fed in at the front, the last stage read out, and bits
mapped 1 -> +1, 0 -> -1. Deconvolution of one steady-state period is offered twice: circular
cross-correlation by FFT, and the Cohn-Lempel fast M-sequence transform (a permuted fast
Walsh-Hadamard transform). Both remove the MLS's -1/N autocorrelation floor exactly.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft
from numba import njit
from numpy.typing import ArrayLike, NDArray

from frontend.errors import AcousticSlamError

MIN_ORDER = 3
MAX_ORDER = 18

#: Tap rows of the thesis's `mls_new` (1-based register stages that are XORed), by order.
#: The seed's rows for orders 16, 17 and 18 have one entry more than the register has stages
#: (a transcription fault: MATLAB would refuse `taps.*m`). Those three use known primitive
#: polynomials instead: x^16 + x^15 + x^13 + x^4 + 1, x^17 + x^14 + 1, x^18 + x^11 + 1
#: (each checked maximal by the tests: period 2^m - 1 and two-valued autocorrelation).
THESIS_TAPS: dict[int, tuple[int, ...]] = {
    3: (2, 3),
    4: (3, 4),
    5: (3, 5),
    6: (5, 6),
    7: (4, 7),
    8: (4, 5, 6, 8),
    9: (5, 9),
    10: (7, 10),
    11: (9, 11),
    12: (6, 8, 11, 12),
    13: (9, 10, 12, 13),
    14: (4, 8, 13, 14),
    15: (14, 15),
    16: (4, 13, 15, 16),
    17: (14, 17),
    18: (11, 18),
}


@functools.lru_cache(maxsize=None)
def _mls_bits(order: int) -> NDArray[np.int8]:
    taps = THESIS_TAPS[order]
    length = 2**order - 1
    # stream[t + order - 1] is the bit fed in at step t (t = 1..length); the register starts
    # all ones, i.e. stream[0 : order] = 1. mls_new reads out the last stage after each shift.
    stream = [1] * order + [0] * length
    for t in range(order, order + length):
        bit = 0
        for tap in taps:
            bit ^= stream[t - tap]
        stream[t] = bit
    bits = np.array(stream[1 : 1 + length], dtype=np.int8)
    bits.setflags(write=False)
    return bits


def mls(order: int) -> NDArray[np.float64]:
    """The thesis's maximum length sequence of `order` (3..18): 2^order - 1 values of +-1.

    Examples
    --------
    >>> mls(3).tolist()
    [1.0, 1.0, -1.0, -1.0, 1.0, -1.0, 1.0]
    """
    if int(order) != order or not MIN_ORDER <= order <= MAX_ORDER:
        raise AcousticSlamError(f"the MLS order must be a whole number from {MIN_ORDER} to {MAX_ORDER}, got {order}")
    return 2.0 * _mls_bits(int(order)).astype(np.float64) - 1.0


def _check_period(
    recording: ArrayLike, sequence: ArrayLike, rir_samples: int | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    y = np.atleast_2d(np.asarray(recording, dtype=np.float64))
    s = np.asarray(sequence, dtype=np.float64)
    if s.ndim != 1 or s.size < 3:
        raise AcousticSlamError("the MLS must be one period: a 1-D sequence of at least 3 values")
    if rir_samples is not None and not 1 <= rir_samples <= s.size:
        if rir_samples < 1:
            raise AcousticSlamError(f"rir_samples must be at least 1, got {rir_samples}")
        raise AcousticSlamError(
            f"an MLS period of {s.size} samples cannot hold an RIR of {rir_samples} samples: "
            "the tail would time-alias onto the start (thesis eq. 2.6); use a higher MLS order"
        )
    if y.shape[-1] != s.size:
        raise AcousticSlamError(
            f"each recording must hold exactly one steady-state period ({s.size} samples), got {y.shape[-1]}"
        )
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(s))):
        raise AcousticSlamError("the recording contains NaN or inf")
    return y, s


def deconvolve(recording: ArrayLike, sequence: ArrayLike, *, rir_samples: int | None = None) -> NDArray[np.float64]:
    """RIRs from one steady-state period by circular cross-correlation with the MLS (FFT).

    Parameters
    ----------
    recording : (N,) or (M, N) array
        One period of the recording per channel.
    sequence : (N,) array
        One period of the +-1 MLS that was played.
    rir_samples : int, optional
        Return only the response's first `rir_samples` samples (refused if more than N). They
        are computed as a linear correlation at a fast FFT length (N = 2^m - 1 factors badly:
        32767 = 7 * 31 * 151), which for rir_samples <= N / 4 costs about half the full one,
        and in single precision (to 1e-7 of the peak), which halves that again.

    Returns
    -------
    (M, N) or (M, rir_samples) array
        The periodic impulse response (thesis eq. 2.6): h[k] summed over k + iN.
    """
    y, s = _check_period(recording, sequence, rir_samples)
    if rir_samples is None or rir_samples == s.size:
        return np.fft.irfft(np.fft.rfft(y, axis=-1) * _inverse_filter(s.tobytes()), n=s.size, axis=-1)
    # z[k] = sum_n y[n] s[(n - k) mod N] for k < K is sum_n y[n] e[n + K - 1 - k] with e the
    # sequence extended K - 1 samples back periodically; no wrap-around at FFT length >= N + K - 1.
    # In single precision: its rounding, some 1e-7 of the peak, lies 70 dB under the noise of a
    # 30 dB recording after the MLS's 45 dB of gain, and it takes half the time.
    length, extended_spectrum = _extended_filter(s.tobytes(), rir_samples)
    spectrum = scipy.fft.rfft(y.astype(np.float32), n=length, axis=-1)
    correlation = scipy.fft.irfft(np.conj(spectrum) * extended_spectrum, n=length, axis=-1)
    z = correlation[:, rir_samples - 1 :: -1].astype(np.float64)
    total = y.sum(axis=-1, keepdims=True) * s.sum()  # sum of z over all N lags
    return (z + total) / (s.size + 1)


@functools.lru_cache(maxsize=8)
def _extended_filter(sequence_bytes: bytes, rir_samples: int) -> tuple[int, NDArray[np.complex64]]:
    """FFT length and spectrum (single precision) of the sequence extended `rir_samples - 1`
    samples back."""
    s = np.frombuffer(sequence_bytes, dtype=np.float64)
    extended = np.concatenate([s[s.size - (rir_samples - 1) :], s]) if rir_samples > 1 else s
    length = scipy.fft.next_fast_len(s.size + rir_samples - 1, real=True)
    spectrum = np.fft.rfft(extended, n=length).astype(np.complex64)
    spectrum.setflags(write=False)
    return length, spectrum


@functools.lru_cache(maxsize=8)
def _inverse_filter(sequence_bytes: bytes) -> NDArray[np.complex128]:
    """Spectrum that turns one recorded period into the RIR: the correlation with the MLS,
    conj(S) / (N + 1), with the floor removal of `_hadamard_correlation` folded into the DC bin (adding
    sum(z) / (N + 1) to every sample adds N Z[0] / (N + 1) there, which leaves H[0] = Z[0])."""
    s = np.frombuffer(sequence_bytes, dtype=np.float64)
    spectrum = np.conj(np.fft.rfft(s)).astype(np.complex128) / (s.size + 1)
    spectrum[0] *= s.size + 1
    spectrum.setflags(write=False)
    return spectrum


def _hadamard_permutations(sequence_bytes: bytes) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """Cohn & Lempel's two permutations for the +-1 sequence given (as float64 bytes), or None
    where it is not an m-sequence of length 2^m - 1 (the transform would not hold). Kept, per
    sequence, by `_permutations_of`.

    Its register's bits a (1 -> +1), an m-sequence, give s = -(-1)^a (the complement of an
    m-sequence is not one). With w_j the integer whose bit k is a[j + k] (the m-bit window at
    j, every nonzero value once), a[i + j] = <u_i, w_j> over GF(2), where bit k of u_i is
    a[j_k + i] and j_k is the position whose window is 2^k. So (-1)^a[i + j] = H[u_i, w_j]
    with H the Sylvester Hadamard matrix, and a correlation with the MLS is a fast
    Walsh-Hadamard transform between them.
    """
    s = np.frombuffer(sequence_bytes, dtype=np.float64)
    length = s.size
    if length < 3 or (length + 1) & length or not np.all(np.abs(s) == 1):
        return None
    bits = (s > 0).astype(np.int64)
    order = length.bit_length()
    window = np.zeros(length, dtype=np.int64)
    for k in range(order):
        window |= np.roll(bits, -k) << k
    if not np.array_equal(np.sort(window), np.arange(1, length + 1)):
        return None  # some window repeats: not an m-sequence
    position_of = np.empty(length + 1, dtype=np.int64)
    position_of[window] = np.arange(length)
    u = np.zeros(length, dtype=np.int64)
    for k in range(order):
        u |= np.roll(bits, -int(position_of[1 << k])) << k
    # the correlation at lag k reads the transform at u[-k mod N]
    gather = np.ascontiguousarray(u[(-np.arange(length)) % length])
    window.setflags(write=False)
    gather.setflags(write=False)
    return window, gather


#: The sequences the fast transform last looked at, with their permutations: found again by
#: comparing their samples, some 10 us for MLS-15 (hashing the sequence's bytes for
#: `_hadamard_permutations`' cache costs some 80 us, a tenth of a four-channel transform).
_KNOWN_SEQUENCES: list[tuple[NDArray[np.float64], tuple[NDArray[np.int64], NDArray[np.int64]] | None]] = []


def _permutations_of(sequence: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """`_hadamard_permutations` of a float64 `sequence`, from `_KNOWN_SEQUENCES` where it is there."""
    for known, permutations in _KNOWN_SEQUENCES:
        if known.shape == sequence.shape and np.array_equal(known, sequence):
            return permutations
    permutations = _hadamard_permutations(sequence.tobytes())
    _KNOWN_SEQUENCES.insert(0, (sequence.copy(), permutations))
    del _KNOWN_SEQUENCES[8:]
    return permutations


def has_fast_transform(sequence: ArrayLike) -> bool:
    """Whether `sequence` is a +-1 m-sequence, which `deconvolve_hadamard` deconvolves."""
    return _permutations_of(np.asarray(sequence, dtype=np.float64)) is not None


#: Channels transformed side by side: each butterfly works on all of them at once (a fixed
#: count, which the compiler turns into vector instructions).
LANES = 4


@njit(cache=True)
def _hadamard_correlation(y, window, gather, rir_samples):
    """The first `rir_samples` lags of each row's circular correlation z with the MLS,
    scattered by `window`, Walsh-Hadamard transformed in place and read out through `gather`,
    floor removed: the MLS autocorrelation is N at lag 0 and -1 elsewhere, so z = (N + 1) h -
    sum(h), and sum(z) = sum(h) gives h = (z + sum(z)) / (N + 1) exactly. The rows go
    through LANES at a time, the last block's spare lanes zero."""
    rows, n = y.shape
    size = n + 1
    out = np.empty((rows, rir_samples))
    values = np.zeros((size, LANES))
    for block in range(0, rows, LANES):
        lanes = min(LANES, rows - block)
        if lanes < LANES:
            values[:, :] = 0.0
        values[0, :] = 0.0
        for j in range(n):
            w = window[j]
            for r in range(lanes):
                values[w, r] = y[block + r, j]
        for i in range(0, size, 4):  # the first two butterfly stages at once
            for r in range(LANES):
                a, b, c, d = values[i, r], values[i + 1, r], values[i + 2, r], values[i + 3, r]
                values[i, r], values[i + 1, r] = a + b + c + d, a - b + c - d
                values[i + 2, r], values[i + 3, r] = a + b - c - d, a - b - c + d
        half = 4
        while 4 * half <= size:  # two stages a pass, halves h and 2 h: half the passes over memory
            for start in range(0, size, 4 * half):
                for i in range(start, start + half):
                    for r in range(LANES):
                        a, b, c, d = values[i, r], values[i + half, r], values[i + 2 * half, r], values[i + 3 * half, r]
                        plus, minus = a + b, a - b
                        values[i, r], values[i + 2 * half, r] = plus + (c + d), plus - (c + d)
                        values[i + half, r], values[i + 3 * half, r] = minus + (c - d), minus - (c - d)
            half *= 4
        while half < size:  # an odd stage left
            for start in range(0, size, 2 * half):
                for i in range(start, start + half):
                    for r in range(LANES):
                        a, b = values[i, r], values[i + half, r]
                        values[i, r], values[i + half, r] = a + b, a - b
            half *= 2
        # the correlation is minus the transform, each nonzero index some lag's: the sum of
        # all N lags is minus the sum of those
        for r in range(lanes):
            total = 0.0
            for i in range(1, size):
                total -= values[i, r]
            for k in range(rir_samples):
                out[block + r, k] = (total - values[gather[k], r]) / size
    return out


def deconvolve_hadamard(
    recording: ArrayLike, sequence: ArrayLike, *, rir_samples: int | None = None
) -> NDArray[np.float64]:
    """The same RIRs as `deconvolve`, by the Cohn-Lempel fast M-sequence transform: in double
    precision, in about half the time of `deconvolve`'s single-precision FFT (MLS-15, four
    channels, 8192 samples: `benchmarks/bench_frontend.py`).

    Parameters and result as for `deconvolve`; `sequence` must be a +-1 m-sequence
    (`has_fast_transform`).
    """
    y, s = _check_period(recording, sequence, rir_samples)
    permutations = _permutations_of(s)
    if permutations is None:
        raise AcousticSlamError("the fast Hadamard transform needs a +-1 MLS of length 2^m - 1 (an m-sequence)")
    return _by_transform(y, s, permutations, rir_samples)


def deconvolve_fastest(recording: ArrayLike, sequence: ArrayLike, *, rir_samples: int | None = None) -> NDArray[np.float64]:
    """`deconvolve_hadamard` where `sequence` is an m-sequence, else `deconvolve` (the sequence
    looked at once)."""
    y, s = _check_period(recording, sequence, rir_samples)
    permutations = _permutations_of(s)
    if permutations is None:
        return deconvolve(y, s, rir_samples=rir_samples)
    return _by_transform(y, s, permutations, rir_samples)


def _by_transform(y: NDArray[np.float64], s: NDArray[np.float64], permutations: tuple[NDArray[np.int64], NDArray[np.int64]],
                  rir_samples: int | None) -> NDArray[np.float64]:
    window, gather = permutations
    return _hadamard_correlation(np.ascontiguousarray(y), window, gather, s.size if rir_samples is None else int(rir_samples))
