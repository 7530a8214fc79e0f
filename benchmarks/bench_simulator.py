"""Simulator speed: the four RIRs of one step in the thesis room, against pyroomacoustics.

Both are timed in this process on the same room, image order and four microphones; the
ratio ours / pyroomacoustics is printed with the time of one MLS-15 recording beside it.

    .venv/bin/python benchmarks/bench_simulator.py
"""

from __future__ import annotations

import timeit

import pyroomacoustics as pra

from frontend.array import DEFAULT_ARRAY
from frontend.mls import mls
from sim import Pose, Pulse, ShoeboxRoom, periodic_recording, room_response, transducers

REPEATS = 7


def best_ms(statement, number: int) -> float:
    return 1e3 * min(timeit.repeat(statement, number=number, repeat=REPEATS)) / number


def main() -> None:
    room = ShoeboxRoom([10.0, 10.0, 10.0])
    body = transducers(Pose(1.5, 1.5, 5.0, 0.0))
    fs, c, n = DEFAULT_ARRAY.fs, DEFAULT_ARRAY.c, 2

    def ours():
        return room_response(room, body.source, body.microphones, fs=fs, c=c, n=n, pulse=Pulse.PETERSON)

    def theirs():
        pra_room = pra.ShoeBox([10.0, 10.0, 10.0], fs=int(fs), max_order=n, materials=pra.Material(1 - 0.2**2))
        pra_room.add_source(body.source)
        pra_room.add_microphone_array(body.microphones.T)
        pra_room.compute_rir()
        return pra_room.rir

    ours_ms = best_ms(ours, 50)
    theirs_ms = best_ms(theirs, 10)
    excitation = mls(15)
    rirs = ours().rirs
    recording_ms = best_ms(lambda: periodic_recording(excitation, rirs), 20)

    print(f"four RIRs, thesis room, n = {n}: ours {ours_ms:.3f} ms "
          f"({(2 * n + 1) ** 3} image sources, Peterson pulse)")
    print(f"pyroomacoustics compute_rir, max_order = {n}: {theirs_ms:.3f} ms")
    print(f"ratio ours / pyroomacoustics: {ours_ms / theirs_ms:.3f}  (target <= 0.5)")
    print(f"one MLS-15 recording, four channels (circular convolution by FFT): {recording_ms:.3f} ms")


if __name__ == "__main__":
    main()
