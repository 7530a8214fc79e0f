"""Rooms that are not boxes, end to end through pyroomacoustics: a pentagon and a trapezoid
mapped whole, and bad floor plans refused with one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from evaluation.cli import main

PENTAGON = "0,0;6,0;7.5,3.5;3,6.5;-1.5,3.5"
TRAPEZOID = "0,0;8,0;6,5;2,5"
# image sources only (no ray tracing), to keep the suite quick; the hybrid engine is the benchmark's
FAST = ["--engine", "pyroomacoustics", "--height", "3", "--start", "1.5,1.2,1.2", "--backend", "factor-graph"]


@pytest.fixture(scope="module")
def image_sources_only(tmp_path_factory):
    config = tmp_path_factory.mktemp("config") / "fast.toml"
    config.write_text("[scenario]\nrays = 0\n")
    return ["--config", str(config)]


@pytest.mark.parametrize("polygon, steps", [(PENTAGON, 120), (TRAPEZOID, 110)])
def test_a_convex_polygon_room_is_mapped_whole(tmp_path, image_sources_only, polygon, steps):
    out = tmp_path / "run"
    assert main(["explore", *image_sources_only, *FAST, "--room-polygon", polygon, "--steps", str(steps),
                 "--odometry-noise", "0.02,2", "--snr-db", "30", "--seed", "2", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    graph = report["backends"]["factor_graph"]
    walls = polygon.count(";") + 1
    assert graph["walls_found"] == walls + 2 and graph["false_walls"] == 0  # and the floor and ceiling
    assert graph["wall_offset_rmse_m"] < 0.005
    assert report["planner"]["collisions"] == 0 and report["planner"]["perimeter_coverage"] >= 0.9
    assert report["planner"]["min_clearance_m"] >= 0.5
    assert report["settings"]["scenario"]["room_polygon"] == [[float(v) for v in c.split(",")] for c in polygon.split(";")]


@pytest.mark.parametrize("arguments, words", [
    (["--room-polygon", "0,0;4,0"], "at least three"),
    (["--room-polygon", "0,0;0,4;4,4;4,0"], "clockwise"),
    (["--room-polygon", "0,0;6,0;6,4;2,-2"], "not simple"),
    (["--room-polygon", "0,0;4,0;4,4;0,4", "--start", "5,1,1"], "outside the room polygon"),
    (["--room-polygon", "0,0;4,0;4,4;0,4", "--engine", "builtin"], "needs --engine pyroomacoustics"),
    (["--room-polygon", "0,0;4,0;x,4"], "--room-polygon"),
])
def test_a_bad_floor_plan_is_one_line_and_exit_status_2(tmp_path, arguments, words):
    given = ["--engine", "pyroomacoustics", "--height", "3", "--start", "1,1,1", *arguments]
    result = subprocess.run([sys.executable, "-m", "evaluation.cli", "explore", *given, "--steps", "2", "--out",
                             str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_polygon_without_height_is_refused(tmp_path, capsys):
    assert main(["explore", "--engine", "pyroomacoustics", "--room-polygon", "0,0;4,0;4,4", "--out", str(tmp_path / "r")]) == 2
    assert "--height" in capsys.readouterr().err


L_SHAPE = "0,0;8,0;8,4;4,4;4,7;0,7"


def test_the_l_shaped_room_is_mapped_round_its_reflex_corner(tmp_path, image_sources_only):
    """One reflex corner at (4, 4): the walls behind it are heard only from where they are
    visible. The robot follows the walls round the corner into the other leg (a wall is a
    segment where it was heard, so the plane y = 4 is not in the way across the opening) and
    maps all six walls, the floor and the ceiling."""
    out = tmp_path / "l"
    assert main(["explore", *image_sources_only, *FAST, "--room-polygon", L_SHAPE, "--steps", "330",
                 "--odometry-noise", "0.02,2", "--snr-db", "30", "--seed", "1", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    graph = report["backends"]["factor_graph"]
    assert graph["walls_found"] == 8 and graph["false_walls"] == 0
    assert graph["wall_offset_rmse_m"] < 0.005
    planner = report["planner"]
    assert planner["collisions"] == 0 and planner["min_clearance_m"] >= 0.5 and planner["perimeter_coverage"] >= 0.9
    truth = np.loadtxt(out / "trajectory_truth.tum")[:, 1:3]
    assert np.max(truth[:, 1]) > 4.5  # it went into the upper leg
    # the wall y = 4 is drawn where it was heard, from x = 4 on, not across the opening
    header, _, body = (out / "map.ply").read_text().partition("end_header\n")
    count = int(header.split("element plane ")[1].split()[0])
    vertices = int(header.split("element vertex ")[1].split()[0])
    rows = [[float(v) for v in line.split()] for line in body.splitlines()[:vertices]]
    planes = np.array([[float(v) for v in line.split()] for line in body.splitlines()[-count:]])
    wall = int(np.argmin(np.abs(planes[:, 1] + 1.0) + np.abs(planes[:, 3] - 4.0)))
    corners = np.array([r[:3] for r in rows if r[3] == 1 and int(r[4]) == wall])
    assert corners[:, 0].min() > 3.5


def test_a_recording_in_a_polygon_room_is_scored_against_its_floor_plan(tmp_path, image_sources_only):
    """SOFA's RoomCornerA/B describe a box: a polygon room travels in the dataset's settings,
    and `evaluate` scores the walls against it."""
    dataset = tmp_path / "pentagon.sofa"
    assert main(["record", *image_sources_only, *FAST, "--room-polygon", PENTAGON, "--steps", "40",
                 "--out", str(dataset)]) == 0
    out = tmp_path / "replay"
    assert main(["evaluate", str(dataset), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    graph = report["backends"]["factor_graph"]
    assert graph["walls_found"] >= 5 and graph["false_walls"] == 0
    assert report["planner"]["min_clearance_m"] is not None
