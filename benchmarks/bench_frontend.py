"""Frontend speed: observe_walls and the MLS-15 deconvolution, beside the measurement itself.

Prints the median time of `observe_walls` on the four RIRs of one step in the thesis room,
of the four-channel MLS-15 deconvolution (FFT and fast Hadamard transform, the whole period and
the first RESPONSE_SAMPLES the loop uses: `observe.impulse_responses`), and, as the peer
measured in the same run, one numpy rfft + irfft round trip of the same four 32767-sample
channels; all beside the acoustic measurement's own duration (32767 samples at 44.1 kHz).

    .venv/bin/python benchmarks/bench_frontend.py
"""

from __future__ import annotations

import time

import numpy as np

from frontend import deconvolve, deconvolve_hadamard, mls, observe_walls
from frontend.observe import RESPONSE_SAMPLES, impulse_responses
from frontend.array import DEFAULT_ARRAY
from sim import Pose, ShoeboxRoom, record, room_response, transducers

RUNS = 200


def median_ms(function, runs: int = RUNS) -> float:
    function()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    fs = DEFAULT_ARRAY.fs
    sequence = mls(15)
    body = transducers(Pose(1.5, 1.5, 5.0, 0.0))
    response = room_response(ShoeboxRoom([10.0, 10.0, 10.0]), body.source, body.microphones, fs=fs, c=DEFAULT_ARRAY.c)
    recording = record(response.rirs, sequence, snr_db=40.0, rng=np.random.default_rng(0))
    # the online loop deconvolves the first RESPONSE_SAMPLES only, as observe_walls needs
    rirs = impulse_responses(recording, sequence)

    measurement_ms = 1e3 * sequence.size / fs
    observe_ms = median_ms(lambda: observe_walls(rirs, fs))
    fft_ms = median_ms(lambda: deconvolve(recording, sequence))
    first_fft_ms = median_ms(lambda: deconvolve(recording, sequence, rir_samples=RESPONSE_SAMPLES))
    hadamard_ms = median_ms(lambda: deconvolve_hadamard(recording, sequence))
    first_ms = median_ms(lambda: impulse_responses(recording, sequence))  # the fast transform, for an MLS
    round_trip_ms = median_ms(lambda: np.fft.irfft(np.fft.rfft(recording, axis=1), n=sequence.size, axis=1))

    print(f"the acoustic measurement itself: {measurement_ms:.0f} ms (32767 samples at 44.1 kHz)")
    print(f"observe_walls, four RIRs: {observe_ms:.2f} ms median  (target <= 3 ms)")
    print(f"MLS-15 deconvolution, four channels, whole period: FFT {fft_ms:.2f} ms, fast Hadamard {hadamard_ms:.2f} ms")
    print(f"  first {RESPONSE_SAMPLES} samples only: fast Hadamard (what the loop uses) {first_ms:.2f} ms, FFT {first_fft_ms:.2f} ms")
    print(f"numpy rfft + irfft round trip, same four channels: {round_trip_ms:.2f} ms")
    print(f"ratio deconvolution (FFT, whole period) / round trip: {fft_ms / round_trip_ms:.2f}  (target <= 1.5)")
    print(f"ratio deconvolution (first {RESPONSE_SAMPLES}) / round trip: {first_ms / round_trip_ms:.2f}")
    print(f"deconvolution (first {RESPONSE_SAMPLES}) + observe_walls: {first_ms + observe_ms:.2f} ms  (target <= 8 ms)")


if __name__ == "__main__":
    main()
