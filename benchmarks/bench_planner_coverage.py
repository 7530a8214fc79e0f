"""The planner with ideal ears: is every wall ever in front of the robot? (`evaluation.ideal_hearing`)

A first-order echo comes back only from where the perpendicular from the robot meets the
wall, so a wall the path is never in front of cannot be mapped. The rooms and starts are
`bench_hybrid_rooms.py`'s (KIND `polygon` or `shoebox`); each is driven 250 steps with 2 % / 2
deg/m odometry by this project's planner and by the thesis's (which turns at every corner 1.5
m from both walls), both listening 20 times at the start. A wall counts as faced when it was in front of the robot, within 4 m, at
three poses or more (what confirms it on the map). Prints, per planner, the rooms with a wall
never faced, the walls faced against all the rooms' walls (the bound: every one), the least
clearance and the collisions; then each room where the two differ.

    .venv/bin/python benchmarks/bench_planner_coverage.py [ROOMS] [SEED] [polygon|shoebox]
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from bench_hybrid_rooms import STEPS, random_room_and_start
from evaluation.ideal_hearing import drive_with_ideal_ears
from sim import PolygonRoom, Pose
from slam.planner import THESIS_TEXT, PlannerSettings

CONFIRMATIONS = 3
PLANNERS = {"this project": PlannerSettings(), "thesis": dataclasses.replace(THESIS_TEXT, start_listens=PlannerSettings().start_listens)}


def main(rooms: int, seed: int, kind: str) -> None:
    rng = np.random.default_rng(seed)
    faced = {name: [] for name in PLANNERS}
    clearance = {name: np.inf for name in PLANNERS}
    collisions = {name: 0 for name in PLANNERS}
    differ = []
    for index in range(rooms):
        corners, height, start, heading_deg = random_room_and_start(rng, kind)
        room = PolygonRoom(corners, height)
        unfaced = {}
        for name, settings in PLANNERS.items():
            run = drive_with_ideal_ears(room, Pose(*start, np.deg2rad(heading_deg)), STEPS, np.random.default_rng([seed, index]),
                                        settings=settings, confirmations=CONFIRMATIONS)
            faced[name].append(run.sightings >= CONFIRMATIONS)
            clearance[name] = min(clearance[name], run.clearance_m(room))
            collisions[name] += run.collisions
            unfaced[name] = np.flatnonzero(run.sightings < CONFIRMATIONS).tolist()
        if len({tuple(v) for v in unfaced.values()}) > 1:
            differ.append((index, len(corners), unfaced))
    for name in PLANNERS:
        walls = np.concatenate(faced[name])
        print(f"{name:>12}: a wall never faced in {sum(not f.all() for f in faced[name])} of {rooms} rooms; walls faced "
              f"{walls.sum()} of {walls.size} ({100 * walls.mean():.1f} %, the bound 100 %); clearance min {clearance[name]:.2f} m; "
              f"collisions {collisions[name]}")
    for index, walls, unfaced in differ:
        print(f"  room {index} ({walls} walls): never faced " + ", ".join(f"{name} {v}" for name, v in unfaced.items()))


if __name__ == "__main__":
    kind = sys.argv[3] if len(sys.argv) > 3 else "polygon"
    if kind not in ("polygon", "shoebox"):
        print(f"usage: bench_planner_coverage.py [ROOMS] [SEED] [polygon|shoebox], not {kind!r}", file=sys.stderr)
        sys.exit(2)
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100, int(sys.argv[2]) if len(sys.argv) > 2 else 0, kind)
