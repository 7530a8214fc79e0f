"""How the ears hear rooms that sound like rooms: random shoeboxes and poses, each heard by
the built-in engine and by pyroomacoustics' hybrid engine (image sources to order 3 plus ray
tracing, energy absorption 0.2, scattering 0.1, air absorption), broadband and through
transducer chains (300-8000 Hz; 100-8000 and 20-16000 Hz, whose low edges ring longer), one
MLS-15 period at 30 dB.

Per world: the share of walls within 4 m heard as usable observations (first-order confidence
at least the association's 0.5, within 5 degrees and 0.1 m of the wall), their offset and angle
RMS, usable observations matching no wall per pose, and the frontend's time per pose (median
and p95, deconvolution included) as a long run sees it: every recording heard once, then
timed again, the least of TIMED_HEARINGS passes, in the process's CPU time (the machines
these run on are shared, and their speed drifts by up to a factor of two for minutes at a
time: a neighbour's load is not the frontend's cost; the first hearings load the compiled kernels from
numba's cache, a few to some 20 ms each the first time one is needed, and their p95 is printed
beside it).

The machine's own speed is measured beside it, before and after the worlds, and before every
timed hearing: one numpy rfft + irfft round trip of four MLS-15 channels (`bench_frontend.py`'s
peer). Each hearing is also printed in round trips, the least of its passes over the least of
the round trips timed just before them: a figure that a machine's drift, and a faster or
slower machine, leave alone.

Then the transducers and the air: a system latency (looked for in the direct sound, and not),
microphones off their nominal places, air faster than the robot assumes (c assumed, and c
measured from the direct sound); an exponential sine sweep beside the MLS, through a loudspeaker
that distorts.

    .venv/bin/python benchmarks/bench_real_rooms.py [POSES] [SEEDS] [WORLD NAME CONTAINS]

SEEDS is one seed (3), a range (1-13) or a list (1,4,7): POSES poses are drawn from each, and
each world's figures pooled over all of them (30 poses of one seed tell a recall to some
+-2.5 points).

Targets (issue 11): >= 90 % heard, offset RMS <= 3 mm, angle RMS <= 0.5 deg, at most one
false usable observation per two poses, frontend p95 <= 10 ms.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from scipy.signal import fftconvolve

from frontend import WallObservation, observe_recording, observe_walls
from frontend.array import DEFAULT_ARRAY
from frontend.errors import AcousticSlamError
from frontend.mls import mls
from frontend.observe import RESPONSE_SAMPLES
from frontend.settings import FrontendSettings
from frontend.sweep import deconvolve_sweep, exponential_sweep
from sim import Pose, Pulse, ShoeboxRoom, add_noise, record, transducers
from sim.engines import BuiltinEngine, HybridEngine, transducer_band
from sim.loudspeaker import distorted
from sim.recording import fold_to_period
from slam.association import AssociationSettings
from slam.phantoms import explained_as_image

from bench_frontend import median_ms  # the same peer, timed the same way

@dataclass(frozen=True)
class World:
    """How a pose is heard: the engine, the transducer chain, and what the robot assumes."""

    engine: Callable[[np.ndarray], object]
    band: tuple[float, float] | None = None
    latency_samples: int = 0
    microphone_error_m: float = 0.0
    speed_of_sound: float = DEFAULT_ARRAY.c  # the air's; the robot assumes 343
    frontend: FrontendSettings = FrontendSettings()
    sweep: bool = False  # an exponential sine sweep instead of the MLS
    distortion: float | None = None  # the loudspeaker's (sim.loudspeaker; 0: its low-pass alone); None: ideal


#: The sweep lasts as long as an MLS-15 period.
SWEEP = exponential_sweep(50.0, 20000.0, 32767 / DEFAULT_ARRAY.fs, DEFAULT_ARRAY.fs)
BUILTIN = lambda room: BuiltinEngine(ShoeboxRoom(room, 0.2))  # noqa: E731
#: where a filter shapes the arrivals, the built-in engine draws them as physical ones
#: (`Scenario.arrival_pulse`): Peterson's truncated pulse changes shape between samples
BUILTIN_SINC = lambda room: BuiltinEngine(ShoeboxRoom(room, 0.2), pulse=Pulse.SINC)  # noqa: E731
HYBRID = lambda room: HybridEngine(tuple(room), 0.2, 0.1)  # noqa: E731
WORLDS = {
    "built-in, order 2": World(BUILTIN),
    "built-in, order 6, reflection 0.9": World(lambda room: BuiltinEngine(ShoeboxRoom(room, 0.9), 6)),
    "built-in, reflection 0.9, diffuse tail": World(lambda room: BuiltinEngine(ShoeboxRoom(room, 0.9), 2, diffuse=True)),
    "hybrid, broadband": World(HYBRID),
    "hybrid, 300-8000 Hz": World(HYBRID, (300.0, 8000.0)),
    "hybrid, 300-8000 Hz, 5 ms latency": World(HYBRID, (300.0, 8000.0), latency_samples=220),
    # chains whose low edge rings longer, or lies below what the direct sound's window can tell
    "hybrid, 100-8000 Hz": World(HYBRID, (100.0, 8000.0)),
    "hybrid, 20-16000 Hz": World(HYBRID, (20.0, 16000.0)),
    "built-in, 5 ms latency": World(BUILTIN, latency_samples=220),
    "built-in, 5 ms latency, not looked for": World(BUILTIN, latency_samples=220, frontend=FrontendSettings(max_latency_ms=0.0)),
    "built-in, microphones off by 1 mm": World(BUILTIN, microphone_error_m=1e-3),
    "built-in, off by 1 mm, 0.13-sample floor": World(BUILTIN, microphone_error_m=1e-3,
                                                      frontend=FrontendSettings(timing_floor_samples=0.13)),
    "built-in, off by 1 mm, floor, no latency": World(BUILTIN, microphone_error_m=1e-3, frontend=FrontendSettings(
        timing_floor_samples=0.13, max_latency_ms=0.0)),
    "built-in, air at 349 m/s (30 C)": World(BUILTIN, speed_of_sound=349.0),
    "built-in, sweep": World(BUILTIN, sweep=True),
    "built-in, MLS, loudspeaker low-pass, no distortion": World(BUILTIN_SINC, distortion=0.0),
    "built-in, sweep, loudspeaker low-pass, no distortion": World(BUILTIN_SINC, sweep=True, distortion=0.0),
    "built-in, MLS, loudspeaker 2 % distortion": World(BUILTIN_SINC, distortion=0.02),
    "built-in, sweep, loudspeaker 2 % distortion": World(BUILTIN_SINC, sweep=True, distortion=0.02),
    "built-in, MLS, loudspeaker 10 % distortion": World(BUILTIN_SINC, distortion=0.1),
    "built-in, sweep, loudspeaker 10 % distortion": World(BUILTIN_SINC, sweep=True, distortion=0.1),
    "built-in, 349 m/s, c assumed": World(BUILTIN, speed_of_sound=349.0, frontend=FrontendSettings(estimate_speed_of_sound=False)),
    "built-in, 349 m/s, c measured": World(BUILTIN, speed_of_sound=349.0, frontend=FrontendSettings(estimate_speed_of_sound=True)),
    "built-in, 349 m/s, microphones off by 0.3 mm": World(BUILTIN, speed_of_sound=349.0, microphone_error_m=3e-4),
    "built-in, microphones off by 0.3 mm": World(BUILTIN, microphone_error_m=3e-4),
}
NEAR_M = 4.0


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, Pose]:
    room = rng.uniform(3.0, 10.0, 3)
    room[2] = rng.uniform(2.5, 4.0)
    start = rng.uniform(1.0, room - 1.0)
    start[2] = rng.uniform(0.8, min(1.8, room[2] - 0.8))
    return room, Pose(*start, rng.uniform(-np.pi, np.pi))


def _hear(world: World, recording: np.ndarray, sequence: np.ndarray) -> list[WallObservation]:
    """What the ears make of one recording of the world's excitation."""
    if world.sweep:
        return observe_walls(deconvolve_sweep(recording, SWEEP, RESPONSE_SAMPLES), DEFAULT_ARRAY.fs, settings=world.frontend)
    return observe_recording(recording, sequence, settings=world.frontend)


#: Each recording is timed as the least of this many hearings after its first, in as many
#: passes over its seed's recordings (spread over seconds, not back to back).
TIMED_HEARINGS = 3


def _least_ms(calls: list[Callable[[], object]]) -> tuple[list[float], list[float]]:
    """The least CPU time (ms) of each call over TIMED_HEARINGS passes through them all, and
    the least of the machine's round trip (`_round_trip`) timed just before it each time."""
    least, machine = [np.inf] * len(calls), [np.inf] * len(calls)
    for _ in range(TIMED_HEARINGS):
        for i, call in enumerate(calls):
            began = time.process_time()
            _round_trip()
            machine[i] = min(machine[i], 1e3 * (time.process_time() - began))
            began = time.process_time()
            call()
            least[i] = min(least[i], 1e3 * (time.process_time() - began))
    return least, machine


def _seeds(text: str) -> list[int]:
    """'3' -> [3], '1-13' -> 1..13, '1,4,7' -> those."""
    seeds: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        seeds.extend(range(int(first), int(last or first) + 1))
    return seeds


#: The machine's yardstick: four channels of noise as long as an MLS-15 period.
_YARDSTICK = np.random.default_rng(0).normal(size=(4, 32767))


def _round_trip() -> None:
    """One numpy rfft + irfft round trip of four MLS-15 channels."""
    np.fft.irfft(np.fft.rfft(_YARDSTICK, axis=1), n=_YARDSTICK.shape[1], axis=1)


def _round_trip_ms() -> float:
    """The machine's speed: the median round trip."""
    return median_ms(_round_trip)


def main(poses: int, seeds: list[int], only: str = "") -> None:
    reference = _round_trip_ms()
    print(f"machine: numpy rfft + irfft round trip of four MLS-15 channels {reference:.2f} ms", flush=True)
    cases = []  # (seed, index, room, pose): POSES drawn from each seed
    for seed in seeds:
        rng = np.random.default_rng(seed)
        cases.extend((seed, index, *random_pose(rng)) for index in range(poses))
    sequence = mls(15)
    usable = AssociationSettings().min_confidence
    for name, world in WORLDS.items():
        if only and only not in name:
            continue
        found, near, offsets, angles, false, images, first_times, times, yardsticks = 0, 0, [], [], 0, 0, [], [], []
        recordings: list[np.ndarray] = []  # one seed's, timed again once its poses are heard
        refused: list[str] = []
        for seed, index, room, pose in cases:
            engine = world.engine(room)
            body = transducers(pose, DEFAULT_ARRAY)
            draw = np.random.default_rng([seed, index])
            microphones = body.microphones + draw.normal(0.0, world.microphone_error_m, (4, 3)) @ pose.rotation.T
            length = sequence.size if isinstance(engine, BuiltinEngine) else None
            rirs = engine.rirs(body.source, microphones, DEFAULT_ARRAY.fs, world.speed_of_sound, length, draw)
            if world.band is not None:
                rirs = transducer_band(rirs, DEFAULT_ARRAY.fs, world.band)
            rirs = np.concatenate([np.zeros((4, world.latency_samples)), rirs], axis=1)
            if world.sweep:  # played once; the recording holds it and the room's tail
                played = SWEEP.signal if world.distortion is None else distorted(SWEEP.signal, DEFAULT_ARRAY.fs, world.distortion, periodic=False)
                recording = add_noise(fftconvolve(rirs, played[None, :], axes=1), 30.0, draw)
            else:
                played = sequence if world.distortion is None else distorted(sequence, DEFAULT_ARRAY.fs, world.distortion, periodic=True)
                recording = record(fold_to_period(rirs, sequence.size), played, snr_db=30.0, rng=draw)
            try:
                began = time.process_time()
                heard = _hear(world, recording, sequence)
                first_times.append(1e3 * (time.process_time() - began))
                recordings.append(recording)
                observations = [o for o in heard if o.first_order_confidence >= usable]
            except AcousticSlamError as exc:  # the frontend refuses a recording it cannot read
                refused.append(str(exc))
                observations = []
            truth = ShoeboxRoom(room).planes
            normals = truth[:, :3] @ pose.rotation  # the true walls in the robot frame
            distances = truth[:, :3] @ pose.position + truth[:, 3]
            matched = set()
            for o in observations:
                angle = np.degrees(np.arccos(np.clip(normals @ o.normal, -1.0, 1.0)))
                wall = int(np.argmin(angle))
                if angle[wall] <= 5.0 and abs(o.offset_m - distances[wall]) <= 0.1:
                    matched.add(wall)
                    offsets.append(o.offset_m - distances[wall])
                    angles.append(angle[wall])
                else:
                    false += 1
                    # the echo of a path off two or three walls: a phantom the backend must reject
                    world_image = pose.position + pose.rotation @ o.virtual_source
                    images += bool(explained_as_image(world_image, body.source, truth, 0.1, max_order=3))
            within = {w for w in range(6) if distances[w] <= NEAR_M}
            near += len(within)
            found += len(within & matched)
            if index == poses - 1:  # the seed's last pose: its recordings timed again, the kernels loaded
                least, machine = _least_ms([lambda r=recording: _hear(world, r, sequence) for recording in recordings])
                times.extend(least)
                yardsticks.extend(machine)
                recordings.clear()
        rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")  # noqa: E731
        print(f"{name:52s}: walls within 4 m heard usable {100 * found / max(near, 1):5.1f} % ({found} of {near}), "
              f"offset RMS {1e3 * rms(offsets):6.2f} mm, angle RMS {rms(angles):5.2f} deg, false usable per pose "
              f"{false / len(cases):4.2f} ({images / len(cases):4.2f} of them higher-order images), frontend median {np.median(times):5.1f} ms, p95 {np.percentile(times, 95):5.1f} ms "
              f"(first hearings {np.percentile(first_times, 95):5.1f}); each beside the round trip timed just before it: median "
              f"{np.median(np.divide(times, yardsticks)):4.2f}, p95 {np.percentile(np.divide(times, yardsticks), 95):4.2f} round trips "
              f"(their median {np.median(yardsticks):4.2f} ms)",
              flush=True)
        if refused:
            print(f"{'':52s}  refused {len(refused)} of {len(cases)} poses: {refused[0]}")
    print(f"machine, after: the round trip {_round_trip_ms():.2f} ms (before: {reference:.2f})")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 12, _seeds(sys.argv[2]) if len(sys.argv) > 2 else [0],
         sys.argv[3] if len(sys.argv) > 3 else "")
