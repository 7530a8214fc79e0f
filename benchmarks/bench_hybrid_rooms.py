"""Explorations of random rooms through pyroomacoustics' hybrid engine (issue 11's targets).

Rooms, KIND:
- `polygon`: random convex floor plans (5 to 8 walls): corners at random angles round an
  ellipse of 5 to 10 m by 4 to 9 m with their radii jittered, kept if their convex hull has 5
  to 8 corners, every wall at least 1.5 m and every interior angle under 160 degrees; 2.5 to 4
  m high;
- `shoebox`: boxes of 4 to 10 m by 3 to 8 m, 2.5 to 4 m high.

Every room: energy absorption 0.2, scattering 0.1, a random start at least 1.2 m from every
wall and heading, 250 steps with 2 % / 2 deg/m odometry at 30 dB; CHAIN `broadband` or
`LO-HI` (the loudspeaker and microphones as a band-pass, Hz). One line per room (walls found
of the room's, false, offset error, ATE, collisions, clearance, perimeter coverage), then a
summary against the targets: every plane, none false, offset <= 3 mm, ATE <= 2 cm, no
collision, clearance >= 0.5 m.

    .venv/bin/python benchmarks/bench_hybrid_rooms.py [ROOMS] [SEED] [polygon|shoebox] [broadband|LO-HI]
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import ConvexHull

from evaluation.explore import run_exploration
from evaluation.settings import Scenario, Settings
from sim import PolygonRoom
from sim.engines import Engine

STEPS = 250


def random_polygon(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A convex floor plan (counter-clockwise corners) and a height."""
    while True:
        sides = int(rng.integers(5, 9))
        angles = np.sort(rng.uniform(0, 2 * np.pi, sides))
        radius = np.array([rng.uniform(2.5, 5.0), rng.uniform(2.0, 4.5)])
        corners = np.column_stack([np.cos(angles), np.sin(angles)]) * radius * rng.uniform(0.85, 1.15, (sides, 1))
        hull = corners[ConvexHull(corners).vertices]  # counter-clockwise
        edges = np.roll(hull, -1, axis=0) - hull
        turn = np.degrees(np.arccos(np.clip(np.sum(edges * np.roll(edges, 1, axis=0), axis=1)
                                            / np.linalg.norm(edges, axis=1) / np.linalg.norm(np.roll(edges, 1, axis=0), axis=1), -1, 1)))
        if 5 <= len(hull) <= 8 and np.min(np.linalg.norm(edges, axis=1)) >= 1.5 and np.min(turn) >= 20.0:
            return hull - hull.min(axis=0) + 0.5, float(rng.uniform(2.5, 4.0))


def random_room(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, float]:
    """A floor plan of `kind` (counter-clockwise corners) and a height."""
    if kind == "polygon":
        return random_polygon(rng)
    (length, width), height = rng.uniform((4.0, 3.0), (10.0, 8.0)), float(rng.uniform(2.5, 4.0))
    return np.array([(0.0, 0.0), (length, 0.0), (length, width), (0.0, width)]), height


def random_start(rng: np.random.Generator, corners: np.ndarray, height: float) -> tuple[tuple[float, float, float], float] | None:
    """A start at least 1.2 m from every wall, and a heading (degrees); None if 10 000 tries
    find no such place (a room too narrow)."""
    room = PolygonRoom(corners, height)
    for _ in range(10_000):
        xy = rng.uniform(corners.min(axis=0), corners.max(axis=0))
        if room.fits(xy, 1.2):
            start = (float(xy[0]), float(xy[1]), float(rng.uniform(0.6, min(2.0, height - 0.6))))
            return start, float(rng.uniform(-180, 180))
    return None


def random_room_and_start(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, float, tuple[float, float, float], float]:
    """A room of `kind` with a start in it: corners, height, start, heading (degrees)."""
    while True:
        corners, height = random_room(rng, kind)
        drawn = random_start(rng, corners, height)
        if drawn is not None:
            return corners, height, *drawn


def random_scenario(rng: np.random.Generator, index: int, kind: str, band: tuple[float, float] | None) -> Scenario:
    corners, height, start, heading_deg = random_room_and_start(rng, kind)
    shape = (dict(room_polygon=tuple((float(x), float(y)) for x, y in corners.round(3)), height=round(height, 3)) if kind == "polygon"
             else dict(room=(round(float(corners[2, 0]), 3), round(float(corners[2, 1]), 3), round(height, 3))))
    return Scenario(engine=Engine.PYROOMACOUSTICS, **shape, start=tuple(round(v, 3) for v in start),
                    heading_deg=heading_deg, steps=STEPS, odometry_noise=(0.02, 2.0), snr_db=30.0,
                    absorption=0.2, scattering=0.1, transducer_band=band, backend="factor-graph", seed=index)


def main(rooms: int, seed: int, kind: str, band: tuple[float, float] | None) -> None:
    rng = np.random.default_rng(seed)
    rows = []
    for index in range(rooms):
        scenario = random_scenario(rng, index, kind, band)
        report = run_exploration(Settings(scenario)).report()
        graph, planner = report["backends"]["factor_graph"], report["planner"]
        planes = (len(scenario.room_polygon) if scenario.room_polygon else 4) + 2
        rows.append((planes, graph, planner))
        offset, aligned = graph["wall_offset_rmse_m"], graph["aligned"]
        shape = "-" if aligned is None or aligned["wall_offset_rmse_m"] is None else \
            f"{aligned['wall_offset_rmse_m']:.4f} m once aligned, turned {aligned['rotation_deg']:+.3f} deg"
        print(f"{index:3d} {planes - 2} walls, height {room_height(scenario):.2f} m: planes found {graph['walls_found']} of {planes}, "
              f"false {graph['false_walls']}, offset RMS {'-' if offset is None else f'{offset:.4f}'} m "
              f"({shape}), "
              f"ATE {graph['ate_rmse_m']:.4f} m, collisions {planner['collisions']}, clearance "
              f"{planner['min_clearance_m']:.2f} m, coverage {planner['perimeter_coverage']:.2f}", flush=True)
    print(f"every plane found in {sum(g['walls_found'] == p for p, g, _ in rows)} of {rooms} rooms; "
          f"false planes {sum(g['false_walls'] for _, g, _ in rows)} in all; offset RMS median "
          f"{np.median([g['wall_offset_rmse_m'] for _, g, _ in rows]):.4f} m; collisions {sum(p['collisions'] for _, _, p in rows)}; "
          f"clearance min {min(p['min_clearance_m'] for _, _, p in rows):.2f} m; coverage min "
          f"{min(p['perimeter_coverage'] for _, _, p in rows):.2f}")
    met = sum(g["walls_found"] == p and g["false_walls"] == 0 and (g["wall_offset_rmse_m"] or 1.0) <= 0.003 and g["ate_rmse_m"] <= 0.02
              and q["collisions"] == 0 and q["min_clearance_m"] >= 0.5 for p, g, q in rows)
    print(f"every target met (every plane, none false, offset <= 3 mm, ATE <= 2 cm, no collision, clearance >= 0.5 m) "
          f"in {met} of {rooms} rooms; offset RMS max {max(g['wall_offset_rmse_m'] or np.nan for _, g, _ in rows):.4f} m, "
          f"ATE max {max(g['ate_rmse_m'] for _, g, _ in rows):.4f} m")


def room_height(scenario: Scenario) -> float:
    return scenario.height if scenario.room_polygon else scenario.room[2]


if __name__ == "__main__":
    kind, chain = (sys.argv[3] if len(sys.argv) > 3 else "polygon"), (sys.argv[4] if len(sys.argv) > 4 else "broadband")
    try:
        band = None if chain == "broadband" else tuple(float(f) for f in chain.split("-"))
    except ValueError:
        band = ()
    if kind not in ("polygon", "shoebox") or (band is not None and len(band) != 2):
        print(f"usage: bench_hybrid_rooms.py [ROOMS] [SEED] [polygon|shoebox] [broadband|LO-HI], not {kind!r} {chain!r}", file=sys.stderr)
        sys.exit(2)
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10, int(sys.argv[2]) if len(sys.argv) > 2 else 0, kind, band)
