"""`acoustic-slam explore` end to end on a small room: the report, the files, bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from evaluation.cli import main
from sim import ShoeboxRoom
from evaluation.explore import explore, run_exploration
from evaluation.scoring import score_backend
from evaluation.settings import Scenario, Settings

BACKEND_KEYS = {"map_rms_m", "reflector_points", "ate_rmse_m", "wall_offset_rmse_m", "wall_angle_rmse_deg",
                "walls_found", "false_walls", "walls"}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "small"
    scenario = Scenario(room=(6.0, 5.0, 3.0), start=(1.5, 1.5, 1.2), steps=40, odometry_noise=(0.02, 2.0), seed=3)
    return out, explore(Settings(scenario), out).report()


def test_report_has_every_key_of_the_schema(small_run):
    out, report = small_run
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    assert {"scenario", "steps", "backends", "planner", "timing_ms"} <= set(on_disk)
    assert set(on_disk["backends"]) == {"factor_graph", "ekf", "dead_reckoning"}
    for scores in on_disk["backends"].values():
        assert BACKEND_KEYS <= set(scores)
    assert {"min_clearance_m", "collisions", "perimeter_coverage"} <= set(on_disk["planner"])
    for stage in ("simulate", "frontend", "backend", "planner", "step"):
        assert {"median", "p95"} <= set(on_disk["timing_ms"][stage])
    assert on_disk["scenario"]["odometry_noise"] == [0.02, 2.0]


def test_factor_graph_maps_the_small_room(small_run):
    _, report = small_run
    graph = report["backends"]["factor_graph"]
    assert graph["walls_found"] == 6 and graph["false_walls"] == 0
    assert graph["map_rms_m"] < 0.01
    assert report["planner"]["collisions"] == 0


def test_files_are_written_and_trajectories_are_tum(small_run):
    out, _ = small_run
    for name in ("map.png", "map_steps.png", "rir.png", "map.ply", "trajectory_truth.tum", "trajectory_factor_graph.tum"):
        assert (out / name).stat().st_size > 0
    report = json.loads((out / "report.json").read_text())
    points, mesh = read_map_ply(out / "map.ply")
    assert points.shape == (report["backends"]["factor_graph"]["reflector_points"], 3) and np.all(np.isfinite(points))
    # the planes: a patch (two triangles) per mapped plane, lying on the plane and spanning its points
    planes = report["backends"]["factor_graph"]["walls"]
    assert len(mesh.triangles) == 2 * len(planes) == 12
    corners = np.asarray(mesh.vertices)[points.shape[0]:]
    for patch in corners.reshape(-1, 4, 3):
        normal = np.cross(patch[1] - patch[0], patch[3] - patch[0])
        assert np.linalg.norm(normal) > 0.1  # a patch of real extent, not a sliver
    rows = np.loadtxt(out / "trajectory_truth.tum")
    assert rows.shape == (41, 8)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0)


def read_map_ply(path):
    """open3d reads the PLY: the map points (vertices of kind 0) and the wall patches (mesh)."""
    import open3d  # an independent reader of the PLY

    cloud = open3d.t.io.read_point_cloud(str(path))
    kind = cloud.point["kind"].numpy().reshape(-1) if "kind" in cloud.point else np.zeros(0)
    points = cloud.point.positions.numpy()[kind == 0] if kind.size else np.zeros((0, 3))
    return points, open3d.io.read_triangle_mesh(str(path))


def test_dead_reckoning_map_gets_its_planes_from_its_points(tmp_path):
    """A map of points only: its PLY carries planes made from the points and the directions
    they were heard in; in the thesis room they are the six true planes, within 1 degree and
    1 cm, beside at most a few from echoes off two walls."""
    out = tmp_path / "dr"
    assert main(["explore", "--steps", "60", "--backend", "dead-reckoning", "--excitation", "ideal", "--out", str(out)]) == 0
    header, _, body = (out / "map.ply").read_text().partition("end_header\n")
    count = int(header.split("element plane ")[1].split()[0])
    planes = np.array([[float(v) for v in line.split()] for line in body.splitlines()[-count:]])
    assert np.allclose(np.linalg.norm(planes[:, :3], axis=1), 1.0)
    assert np.all(np.isnan(planes[:, 4:]))  # no estimator, no uncertainty
    true_planes = ShoeboxRoom((10.0, 10.0, 10.0)).planes
    found = set()
    for plane in planes:
        angle = np.degrees(np.arccos(np.clip(true_planes[:, :3] @ plane[:3], -1, 1)))
        best = int(np.argmin(angle))
        if angle[best] < 1.0 and abs(plane[3] - true_planes[best, 3]) < 0.01:
            found.add(best)
    assert found == set(range(6))
    assert count - 6 <= 3


@pytest.mark.parametrize("backend", ["factor_graph", "ekf", "dead_reckoning"])
def test_ate_agrees_with_evo_on_the_written_tum_files(small_run, backend):
    """evo (an independent implementation) reads the TUM files and computes the translation
    APE without alignment, the first poses coinciding: it must equal the report's ATE."""
    from evo.core import metrics
    from evo.tools import file_interface

    out, report = small_run
    truth = file_interface.read_tum_trajectory_file(str(out / "trajectory_truth.tum"))
    estimate = file_interface.read_tum_trajectory_file(str(out / f"trajectory_{backend}.tum"))
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((truth, estimate))
    assert report["backends"][backend]["ate_rmse_m"] > 0.0
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(report["backends"][backend]["ate_rmse_m"], rel=1e-6)


@pytest.mark.parametrize("backend", ["factor_graph", "ekf", "dead_reckoning"])
def test_aligned_ate_agrees_with_evos_aligned_ape(small_run, backend):
    """The report's aligned ATE is evo's translation APE after its Umeyama alignment (without
    scale) of the estimate onto the truth."""
    from evo.core import metrics
    from evo.tools import file_interface

    out, report = small_run
    truth = file_interface.read_tum_trajectory_file(str(out / "trajectory_truth.tum"))
    estimate = file_interface.read_tum_trajectory_file(str(out / f"trajectory_{backend}.tum"))
    estimate.align(truth, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((truth, estimate))
    aligned = report["backends"][backend]["aligned"]
    assert aligned["ate_rmse_m"] <= report["backends"][backend]["ate_rmse_m"]
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(aligned["ate_rmse_m"], rel=1e-6)


def test_aligned_scores_take_out_a_turn_of_the_whole_estimate_about_the_start():
    """A map and trajectory exact but for a turn of 0.1 deg about the start and a 5 mm shift
    (the start's heading and position fixed no better): its walls are millimetres out as
    estimated, and exact once aligned."""
    room = ShoeboxRoom([7.0, 5.0, 3.0])
    truth = np.column_stack([np.linspace(1.5, 5.5, 30), np.full(30, 1.2), np.full(30, 1.0), np.zeros(30)])
    angle, shift = np.radians(0.1), np.array([0.005, -0.003])
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    estimated = truth.copy()
    estimated[:, :2] = (truth[:, :2] - truth[0, :2]) @ turn.T + truth[0, :2] + shift
    estimated[:, 3] += angle
    planes = room.planes.copy()
    planes[:, :2] = planes[:, :2] @ turn.T
    centre = truth[0, :2] + shift  # where the start went: the planes turn about it too
    planes[:, 3] = room.planes[:, 3] + room.planes[:, :2] @ truth[0, :2] - planes[:, :2] @ centre
    scores = score_backend(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), estimated, planes, truth, room)
    assert scores.wall_offset_rmse_m > 0.004
    assert scores.aligned is not None
    assert scores.aligned.rotation_deg == pytest.approx(-0.1, abs=1e-9)
    assert scores.aligned.wall_offset_rmse_m < 1e-9 and scores.aligned.ate_rmse_m < 1e-9
    assert scores.aligned.wall_angle_rmse_deg < 1e-6


def test_a_seed_reproduces_a_run_bit_for_bit(tmp_path):
    scenario = Scenario(room=(6.0, 5.0, 3.0), start=(1.5, 1.5, 1.2), steps=8, odometry_noise=(0.02, 2.0), snr_db=30.0, seed=5)
    first = explore(Settings(scenario), tmp_path / "a").report()
    second = explore(Settings(scenario), tmp_path / "b").report()
    for report in (first, second):
        report.pop("timing_ms"), report.pop("wall_time_s")
    assert first == second
    assert (tmp_path / "a" / "trajectory_ekf.tum").read_text() == (tmp_path / "b" / "trajectory_ekf.tum").read_text()


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--room", "5,0,3"], "room dimensions must be positive"),
        (["--start", "11,1,1"], "outside the room"),
        (["--room", "5,5,3"], "--start defaults to"),
        (["--room", "a,b"], "comma-separated"),
        (["--steps", "-1"], "--steps"),
        (["--snr-db", "nan"], "--snr-db (scenario.snr_db) must be a finite number"),
    ],
)
def test_bad_input_is_one_line_and_exit_status_2(tmp_path, arguments, message):
    out = tmp_path / "never"
    result = subprocess.run(
        [sys.executable, "-m", "evaluation.cli", "explore", "--out", str(out), *arguments],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip() and "exploring" not in line]
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr
    assert not out.exists()
    assert not list(tmp_path.glob(".acoustic-slam-*"))


def test_a_wall_the_robot_starts_near_is_mapped_before_it_gets_there():
    """Found by random sweeps: 1 m from a wall, creeping at first, the wall's echoes came with
    one that tentative phantoms happened to explain, and that one sighting dropped the wall;
    the robot then drove into it. A wall is now dropped only if most of its echoes are
    explained."""
    scenario = Scenario(room=(3.5, 6.55, 5.22), start=(1.02, 2.35, 1.76), heading_deg=-140.27, steps=60,
                        odometry_noise=(0.05, 5.0), mls_order=13, backend="factor-graph", seed=8)
    report = run_exploration(Settings(scenario)).report()
    assert report["planner"]["collisions"] == 0
    assert report["planner"]["min_clearance_m"] >= 0.5 - 1e-9


def test_a_robot_that_hears_nothing_turns_away_from_what_it_bumps_into():
    """At 0 dB no echo is heard and no wall is mapped: the robot creeps, and a move the
    odometry says fell short makes it turn instead of pushing into the wall step after step."""
    scenario = Scenario(room=(5.0, 4.0, 3.0), start=(2.0, 2.0, 1.5), steps=150, snr_db=0.0, backend="factor-graph", seed=1)
    report = run_exploration(Settings(scenario)).report()
    assert report["backends"]["factor_graph"]["walls_found"] == 0
    assert report["planner"]["collisions"] <= 10  # 122 before


def test_the_rir_figures_true_arrivals_are_the_simulators_first_order_images():
    """first_order_delays against the image sources of sim (order 1: one per wall)."""
    from evaluation.explore import first_order_delays
    from frontend.array import DEFAULT_ARRAY
    from sim import Pose, ShoeboxRoom, image_sources, transducers

    room, pose = ShoeboxRoom([6.0, 5.0, 3.0]), Pose(1.7, 1.2, 1.1, 0.7)
    body = transducers(pose, DEFAULT_ARRAY)
    images = image_sources(room, body.source, 1)
    first = images.orders == 1
    expected = np.sort(images.distances_to(body.microphones)[:, first] * DEFAULT_ARRAY.fs / DEFAULT_ARRAY.c, axis=1)
    ours = first_order_delays(room.planes, np.array([pose.x, pose.y, pose.z, pose.heading]), DEFAULT_ARRAY)
    np.testing.assert_allclose(np.sort(ours.T, axis=1), expected, atol=1e-9)


def test_animate_writes_a_gif_with_a_frame_every_few_steps(tmp_path):
    from PIL import Image

    out = tmp_path / "animated"
    assert main(["explore", "--room", "5,4,3", "--start", "1.5,1.5,1.2", "--steps", "30", "--animate",
                 "--backend", "factor-graph", "--out", str(out)]) == 0
    with Image.open(out / "exploration.gif") as gif:
        assert gif.n_frames == 31  # 31 poses: a frame each (at most 100 frames, every few steps beyond)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("L"))
    assert last.std() > 0  # not blank


def test_a_sweep_hears_walls_through_a_distorting_loudspeaker_where_the_mls_hears_none(tmp_path):
    """`--excitation sweep` end to end, against the MLS, both through a loudspeaker with 5 %
    harmonic distortion: the MLS's response fills with distortion spikes and no wall is
    confirmed; the sweep's harmonics fall before the direct sound."""
    common = ["--room", "6,5,3", "--start", "1.5,1.5,1.2", "--steps", "50", "--snr-db", "30",
              "--loudspeaker-distortion", "0.05", "--backend", "factor-graph"]
    assert main(["explore", *common, "--excitation", "sweep", "--out", str(tmp_path / "sweep")]) == 0
    assert main(["explore", *common, "--excitation", "mls", "--out", str(tmp_path / "mls")]) == 0
    sweep = json.loads((tmp_path / "sweep" / "report.json").read_text())["backends"]["factor_graph"]
    mls = json.loads((tmp_path / "mls" / "report.json").read_text())["backends"]["factor_graph"]
    assert sweep["walls_found"] >= 3 and sweep["false_walls"] == 0 and sweep["wall_offset_rmse_m"] < 0.01
    assert mls["walls_found"] == 0


def test_a_floor_point_in_the_plane_of_a_wall_is_the_floors():
    # the robot crossed the line of the wall y = 4 beyond its end (an L-shaped room's
    # opening): its floor and ceiling points lie in that wall's plane, and are not the wall's
    from evaluation.map_export import heard_off

    planes = np.array([[0.0, -1.0, 0.0, 4.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, -1.0, 3.0]])
    points = np.array([[2.3, 4.0, 0.002], [2.3, 4.0, 3.0], [6.0, 4.0, 1.2], [6.0, 2.0, 1.2]])
    assert heard_off(points, planes).tolist() == [1, 2, 0, -1]
