"""How the ears hear rooms that sound like rooms: random shoeboxes and poses, each heard by
the built-in engine and by pyroomacoustics' hybrid engine (image sources to order 3 plus ray
tracing, energy absorption 0.2, scattering 0.1, air absorption), broadband and through a
300-8000 Hz transducer chain, one MLS-15 period at 30 dB.

Per world: the share of walls within 4 m heard as usable observations (first-order confidence
at least the association's 0.5, within 5 degrees and 0.1 m of the wall), their offset and angle
RMS, usable observations matching no wall per pose, and the frontend's time per pose.

    .venv/bin/python benchmarks/bench_real_rooms.py [POSES] [SEED]

Targets (issue 11): >= 90 % heard, offset RMS <= 3 mm, angle RMS <= 0.5 deg, at most one
false usable observation per two poses, frontend p95 <= 10 ms.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from frontend import observe_recording
from frontend.array import DEFAULT_ARRAY
from frontend.mls import mls
from sim import Pose, ShoeboxRoom, record, transducers
from sim.engines import BuiltinEngine, HybridEngine, transducer_band
from sim.recording import fold_to_period
from slam.association import AssociationSettings
from slam.phantoms import explained_as_image

WORLDS = {
    "built-in, order 2": lambda room: (BuiltinEngine(ShoeboxRoom(room, 0.2)), None),
    "hybrid, broadband": lambda room: (HybridEngine(tuple(room), 0.2, 0.1), None),
    "hybrid, 300-8000 Hz": lambda room: (HybridEngine(tuple(room), 0.2, 0.1), (300.0, 8000.0)),
}
NEAR_M = 4.0


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, Pose]:
    room = rng.uniform(3.0, 10.0, 3)
    room[2] = rng.uniform(2.5, 4.0)
    start = rng.uniform(1.0, room - 1.0)
    start[2] = rng.uniform(0.8, min(1.8, room[2] - 0.8))
    return room, Pose(*start, rng.uniform(-np.pi, np.pi))


def main(poses: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    cases = [random_pose(rng) for _ in range(poses)]
    sequence = mls(15)
    usable = AssociationSettings().min_confidence
    for name, make in WORLDS.items():
        heard, near, offsets, angles, false, images, times = 0, 0, [], [], 0, 0, []
        for index, (room, pose) in enumerate(cases):
            engine, band = make(room)
            body = transducers(pose, DEFAULT_ARRAY)
            draw = np.random.default_rng([seed, index])
            length = sequence.size if isinstance(engine, BuiltinEngine) else None
            rirs = engine.rirs(body.source, body.microphones, DEFAULT_ARRAY.fs, DEFAULT_ARRAY.c, length, draw)
            if band is not None:
                rirs = transducer_band(rirs, DEFAULT_ARRAY.fs, band)
            recording = record(fold_to_period(rirs, sequence.size), sequence, snr_db=30.0, rng=draw)
            began = time.perf_counter()
            observations = [o for o in observe_recording(recording, sequence) if o.first_order_confidence >= usable]
            times.append(1e3 * (time.perf_counter() - began))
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
            heard += len(within & matched)
        rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")  # noqa: E731
        print(f"{name:22s}: walls within 4 m heard usable {100 * heard / max(near, 1):5.1f} % ({heard} of {near}), "
              f"offset RMS {1e3 * rms(offsets):6.2f} mm, angle RMS {rms(angles):5.2f} deg, false usable per pose "
              f"{false / poses:4.2f} ({images / poses:4.2f} of them higher-order images), frontend median {np.median(times):5.1f} ms, p95 {np.percentile(times, 95):5.1f} ms",
              flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 12, int(sys.argv[2]) if len(sys.argv) > 2 else 0)
