"""Accuracy beyond the thesis room: explorations of random shoebox rooms.

Rooms of 3 to 15 m (2.4 to 6 m high), a random start at least 1 m from the walls (0.6 m to
2 m above the floor) and heading, 300 steps each; odometry alternately perfect and
`0.02,2`, the recording noiseless, at 30 dB or at 20 dB. One line per room, then a summary
of the factor graph and the EKF side by side.

    .venv/bin/python benchmarks/bench_random_rooms.py [ROOMS] [SEED]
"""

from __future__ import annotations

import sys

import numpy as np

from evaluation.explore import run_exploration
from evaluation.settings import Scenario, Settings

STEPS = 300
ODOMETRY = ((0.0, 0.0), (0.02, 2.0))
SNR_DB = (None, 30.0, 20.0)


def random_scenario(rng: np.random.Generator, index: int) -> Scenario:
    dimensions = rng.uniform(3.0, 15.0, 3)
    dimensions[2] = rng.uniform(2.4, 6.0)
    start = rng.uniform(1.0, dimensions - 1.0)
    start[2] = rng.uniform(0.6, min(2.0, dimensions[2] - 0.6))
    return Scenario(
        room=tuple(float(v) for v in dimensions.round(2)), start=tuple(float(v) for v in start.round(2)),
        heading_deg=float(rng.uniform(-180.0, 180.0)), steps=STEPS, odometry_noise=ODOMETRY[index % 2],
        snr_db=SNR_DB[index % 3], seed=index,
    )


def main(rooms: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = []
    for index in range(rooms):
        scenario = random_scenario(rng, index)
        report = run_exploration(Settings(scenario)).report()
        graph, ekf, planner = report["backends"]["factor_graph"], report["backends"]["ekf"], report["planner"]
        rows.append((graph, ekf, planner))
        print(f"{index:3d} room {scenario.room} start {scenario.start} heading {scenario.heading_deg:6.1f} "
              f"odometry {scenario.odometry_noise} SNR {scenario.snr_db}: factor graph map {graph['map_rms_m']:.4f} m, "
              f"ATE {graph['ate_rmse_m']:.4f} m, planes {graph['walls_found']}, false {graph['false_walls']}; "
              f"EKF walls {ekf['walls_found']}, false {ekf['false_walls']}; collisions {planner['collisions']}, "
              f"coverage {planner['perimeter_coverage']:.2f}", flush=True)
    graphs = [r[0] for r in rows]
    ekfs = [r[1] for r in rows]
    print(f"factor graph: all six planes in {sum(g['walls_found'] == 6 for g in graphs)} of {rooms}, "
          f"false planes {sum(g['false_walls'] for g in graphs)} in all, "
          f"map RMS median {np.median([g['map_rms_m'] for g in graphs]):.4f} m, max {max(g['map_rms_m'] for g in graphs):.4f} m")
    print(f"EKF: all four walls in {sum(e['walls_found'] == 4 for e in ekfs)} of {rooms}, "
          f"false walls {sum(e['false_walls'] for e in ekfs)} in all")
    print(f"planner: collisions {sum(r[2]['collisions'] for r in rows)}, "
          f"coverage below 0.95 in {sum(r[2]['perimeter_coverage'] < 0.95 for r in rows)} rooms")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20, int(sys.argv[2]) if len(sys.argv) > 2 else 0)
