"""Factor-graph backend: update time per step as a run grows (100, 1000, 5000 steps),
plain iSAM2 beside the fixed-lag smoother the backend uses by default.

The robot explores the thesis room with noisy odometry (--odometry-noise 0.02,2) on the ideal
excitation (the backend's cost does not depend on how the RIRs were measured); every backend
update is timed, and the medians over the last 100 steps before each mark are printed with
the map accuracy at the end.

    .venv/bin/python benchmarks/bench_backend.py [steps]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from evaluation.scoring import distance_to_nearest_plane, place_points
from evaluation.simulated_world import SimulatedWorld
from frontend import observe_walls
from frontend.array import DEFAULT_ARRAY
from sim import OdometryNoise, Pose, ShoeboxRoom
from slam.factor_graph import FactorGraphBackend, FactorGraphSettings
from slam.loop import expected_planes
from slam.planner import plan

MARKS = (100, 1000, 5000)


def main(steps: int, lag_steps: int | None) -> None:
    room = ShoeboxRoom([10.0, 10.0, 10.0])
    world = SimulatedWorld(room, Pose(1.5, 1.5, 5.0, 0.0), DEFAULT_ARRAY, excitation=None, snr_db=None,
                           odometry_noise=OdometryNoise(0.02, 2.0), rng=np.random.default_rng(1))
    backend = FactorGraphBackend((1.5, 1.5, 5.0, 0.0), (0.02, 2.0), settings=FactorGraphSettings(lag_steps=lag_steps))
    print("plain iSAM2" if lag_steps is None else f"fixed-lag smoother, lag {lag_steps} steps, planes kept")
    update_ms = []
    odometry = None
    for _ in range(steps):
        observations = observe_walls(world.measure(), DEFAULT_ARRAY.fs, expected_planes=expected_planes(backend))
        start = time.perf_counter()
        backend.update(odometry, observations)
        update_ms.append(1e3 * (time.perf_counter() - start))
        odometry = world.move(*plan(backend.current_pose(), backend.walls()))
    backend.update(odometry, [])
    for mark in MARKS:
        if mark <= steps:
            window = update_ms[mark - 100 : mark]
            print(f"steps {mark - 100}-{mark}: backend update median {np.median(window):.2f} ms, p95 {np.percentile(window, 95):.2f} ms")
    truth = world.truth_array()
    poses = backend.poses()
    points = place_points(*backend.accepted, poses)
    print(f"after {steps} steps: map RMS {np.sqrt(np.mean(distance_to_nearest_plane(points, room.planes) ** 2)):.4f} m, "
          f"ATE {np.sqrt(np.mean(np.sum((poses[:, :3] - truth[:, :3]) ** 2, axis=1))):.4f} m, walls {len(backend.walls())}")
    print("targets: median <= 2 ms over steps 900-1000, <= 3 ms over steps 4900-5000")


if __name__ == "__main__":
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
    main(steps, None)
    main(steps, 200)
