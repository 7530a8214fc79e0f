"""SOFA datasets: record writes what sofar verifies, evaluate replays it as explore ran it,
reads files it never wrote, and refuses bad ones with one line each."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from evaluation.cli import main
from evaluation.replay import synthesized_odometry
from frontend.array import ArrayGeometry, tetrahedron_microphones
from sim import Pose, ShoeboxRoom, room_response, transducers

SMALL = ["--room", "6,5,3", "--start", "1.5,1.5,1.2", "--steps", "30", "--odometry-noise", "0.02,2", "--seed", "3"]
SCORES = ("map_rms_m", "reflector_points", "ate_rmse_m", "wall_offset_rmse_m", "wall_angle_rmse_deg", "walls_found",
          "false_walls", "walls")


def leaves(value) -> list[float]:
    """Every number in a nested report entry, in order (None as NaN)."""
    if isinstance(value, dict):
        return [x for key in sorted(value) for x in leaves(value[key])]
    if isinstance(value, list):
        return [x for item in value for x in leaves(item)]
    return [float("nan") if value is None else float(value)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One small run, recorded and explored with the same flags."""
    place = tmp_path_factory.mktemp("datasets")
    assert main(["record", *SMALL, "--out", str(place / "run.sofa")]) == 0
    assert main(["explore", *SMALL, "--out", str(place / "explored")]) == 0
    return place


def test_record_writes_what_sofar_verifies(recorded):
    import sofar

    sofa = sofar.read_sofa(str(recorded / "run.sofa"), verify=True, verbose=False)
    assert sofa.GLOBAL_SOFAConventions == "SingleRoomMIMOSRIR"
    assert sofa.Data_IR.shape == (31, 4, 8192, 1)
    assert float(np.squeeze(sofa.Data_SamplingRate)) == 44100.0
    np.testing.assert_allclose(np.squeeze(sofa.ReceiverPosition), tetrahedron_microphones(0.15))
    np.testing.assert_allclose(np.squeeze(sofa.RoomCornerB), [6.0, 5.0, 3.0])
    truth = np.loadtxt(recorded / "explored" / "trajectory_truth.tum")
    np.testing.assert_allclose(sofa.ListenerPosition, truth[:, 1:4], atol=1e-9)
    heading = 2 * np.arctan2(truth[:, 6], truth[:, 7])
    np.testing.assert_allclose(sofa.ListenerView[:, :2], np.column_stack([np.cos(heading), np.sin(heading)]), atol=1e-8)
    assert sofa.AcousticSlamOdometry.shape == (31, 3)
    settings = json.loads(sofa.GLOBAL_AcousticSlamSettings)
    assert settings["scenario"]["steps"] == 30 and settings["scenario"]["odometry_noise"] == [0.02, 2.0]


def test_evaluate_replays_the_recording_as_explore_ran_it(recorded):
    out = recorded / "evaluated"
    assert main(["evaluate", str(recorded / "run.sofa"), "--out", str(out)]) == 0
    replayed = json.loads((out / "report.json").read_text())
    explored = json.loads((recorded / "explored" / "report.json").read_text())
    assert set(replayed["backends"]) == {"factor_graph", "ekf", "dead_reckoning"}
    # equal figure for figure; the start heading comes back from ListenerView through atan2,
    # so the floating-point sums may differ in their last digits (the EKF's wall angle RMS once
    # aligned, 0.005 deg, by 2e-11 deg: it is the small difference of two turned frames)
    for name, scores in explored["backends"].items():
        again = replayed["backends"][name]
        assert [again[key] for key in SCORES[5:7]] == [scores[key] for key in SCORES[5:7]], name
        assert [w["true_index"] for w in again["walls"]] == [w["true_index"] for w in scores["walls"]]
        assert leaves(again) == pytest.approx(leaves(scores), rel=1e-9, abs=1e-10, nan_ok=True), name
        np.testing.assert_allclose(np.loadtxt(out / f"trajectory_{name}.tum"),
                                   np.loadtxt(recorded / "explored" / f"trajectory_{name}.tum"), atol=1e-8)
    assert replayed["planner"]["collisions"] is None
    assert replayed["planner"]["perimeter_coverage"] == explored["planner"]["perimeter_coverage"]
    assert replayed["dataset"]["odometry"] == "recorded" and replayed["dataset"]["written_by_acoustic_slam"]
    for figure in ("map.png", "map_steps.png", "rir.png", "map.ply"):
        assert (out / figure).stat().st_size > 0


def test_the_thesis_method_runs_on_the_same_data(recorded):
    out = recorded / "thesis"
    assert main(["evaluate", str(recorded / "run.sofa"), "--frontend", "thesis", "--backend", "dead-reckoning",
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report["backends"]) == {"dead_reckoning"} and report["settings"]["frontend"]["method"] == "thesis"
    assert report["backends"]["dead_reckoning"]["reflector_points"] > 0


def test_record_replaces_its_own_file_and_refuses_anyone_elses(recorded, tmp_path, capsys):
    theirs = tmp_path / "theirs.sofa"
    theirs.write_text("somebody's data")
    assert main(["record", *SMALL[:6], "--steps", "2", "--out", str(theirs)]) == 2
    assert "not a SOFA dataset written by acoustic-slam" in capsys.readouterr().err
    assert theirs.read_text() == "somebody's data"
    ours = tmp_path / "ours.sofa"
    shutil.copy(recorded / "run.sofa", ours)
    assert main(["record", *SMALL[:6], "--steps", "2", "--out", str(ours)]) == 0
    import sofar

    assert sofar.read_sofa(str(ours), verify=True, verbose=False).Data_IR.shape[0] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours.sofa", "theirs.sofa"]


def _loop_poses(room: np.ndarray, inset: float, step: float, height: float) -> np.ndarray:
    """Poses every `step` metres round a rectangle `inset` inside the room, heading along it."""
    corners = [(inset, inset), (room[0] - inset, inset), (room[0] - inset, room[1] - inset), (inset, room[1] - inset)]
    poses = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1]):
        length = np.hypot(x1 - x0, y1 - y0)
        heading = np.arctan2(y1 - y0, x1 - x0)
        for t in np.arange(0.0, length, step):
            poses.append((x0 + t * np.cos(heading), y0 + t * np.sin(heading), height, heading))
    return np.array(poses)


def foreign_file(path, *, receivers_spherical=True, measurements=None, fs=48000.0, mutate=None):
    """A SingleRoomMIMOSRIR file made with sofar alone, as another tool would: 48 kHz, a
    tetrahedron of 0.25 m edges and its loudspeaker 0.2 m ahead and 5 cm up, no odometry and
    no custom entries; the IRs from the image-source simulator."""
    import sofar

    room = ShoeboxRoom([7.0, 5.0, 3.0])
    array = ArrayGeometry(microphones=tetrahedron_microphones(0.25), source=np.array([0.2, 0.0, 0.05]), fs=fs)
    poses = _loop_poses(room.dimensions, 1.3, 0.15, 1.4)[:measurements]
    irs = np.empty((len(poses), 4, 8192, 1))
    for m, (x, y, z, heading) in enumerate(poses):
        body = transducers(Pose(x, y, z, heading), array)
        irs[m, :, :, 0] = room_response(room, body.source, body.microphones, fs=fs, c=343.0, n=2, length=8192).rirs
    sofa = sofar.Sofa("SingleRoomMIMOSRIR")
    for optional in ("ReceiverDescriptions", "EmitterDescriptions", "ReceiverView", "ReceiverUp", "ReceiverView_Type",
                     "ReceiverView_Units", "EmitterView", "EmitterUp", "EmitterView_Type", "EmitterView_Units",
                     "MeasurementDate", "RoomCorners", "RoomCorners_Type", "RoomCorners_Units", "RoomVolume",
                     "RoomVolume_Units", "RoomTemperature", "RoomTemperature_Units"):
        sofa.delete(optional)
    sofa.ListenerPosition = poses[:, :3]
    sofa.ListenerView = np.column_stack([np.cos(poses[:, 3]), np.sin(poses[:, 3]), np.zeros(len(poses))])
    mics = array.microphones
    if receivers_spherical:
        radius = np.linalg.norm(mics, axis=1)
        sofa.ReceiverPosition = np.column_stack([np.rad2deg(np.arctan2(mics[:, 1], mics[:, 0])),
                                                 np.rad2deg(np.arcsin(mics[:, 2] / radius)), radius])[:, :, None]
    else:
        sofa.ReceiverPosition = mics[:, :, None]
        sofa.ReceiverPosition_Type, sofa.ReceiverPosition_Units = "cartesian", "metre"
    c, s = np.cos(poses[:, 3]), np.sin(poses[:, 3])
    sofa.SourcePosition = poses[:, :3] + np.column_stack([0.2 * c, 0.2 * s, np.full(len(poses), 0.05)])
    sofa.SourceView = sofa.ListenerView
    sofa.EmitterPosition = np.zeros((1, 3, 1))
    sofa.EmitterPosition_Type, sofa.EmitterPosition_Units = "cartesian", "metre"
    sofa.Data_IR = irs
    sofa.Data_Delay = np.zeros((1, 4, 1))
    sofa.Data_SamplingRate = fs
    sofa.RoomCornerA, sofa.RoomCornerB = [0.0, 0.0, 0.0], room.dimensions.tolist()
    sofar.write_sofa(str(path), sofa)
    if mutate is not None:
        from netCDF4 import Dataset

        with Dataset(path, "a") as f:
            mutate(f)
    return poses


def test_a_foreign_file_is_evaluated_with_everything_taken_from_it(tmp_path):
    path = tmp_path / "office.sofa"
    poses = foreign_file(path)
    out = tmp_path / "out"
    assert main(["evaluate", str(path), "--odometry-noise", "0.01,1", "--seed", "2", "--backend", "factor-graph",
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    graph = report["backends"]["factor_graph"]
    assert graph["walls_found"] == 6 and graph["false_walls"] == 0
    assert graph["wall_offset_rmse_m"] < 0.01 and graph["ate_rmse_m"] < 0.05
    assert report["dataset"] == {"path": str(path), "measurements": len(poses), "samples": 8192, "sample_rate_hz": 48000.0,
                                 "receivers": 4, "room_m": [7.0, 5.0, 3.0], "odometry": "synthesized",
                                 "written_by_acoustic_slam": False}


def test_delays_are_taken_per_measurement_and_receiver_and_of_the_first_emitter(tmp_path):
    """Data.Delay (M, R, E) that differs by measurement and receiver, beside a second
    emitter's junk IRs: each measurement's IRs are put back where its own delays say."""
    import sofar

    from evaluation.sofa_dataset import open_dataset

    plain, delayed = tmp_path / "plain.sofa", tmp_path / "delayed.sofa"
    foreign_file(plain, measurements=6)
    sofa = sofar.read_sofa(str(plain), verify=False, verbose=False)
    ir = np.asarray(sofa.Data_IR)[..., 0]
    delay = np.arange(6)[:, None] + np.arange(4)[None, :]  # m + r samples, before any direct sound
    shifted = np.zeros_like(ir)
    for m in range(6):
        for r in range(4):
            shifted[m, r, : ir.shape[2] - delay[m, r]] = ir[m, r, delay[m, r]:]
    sofa.Data_IR = np.stack([shifted, np.ones_like(shifted)], axis=3)
    sofa.EmitterPosition = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]])[:, :, None]
    sofa.Data_Delay = np.stack([delay, np.zeros_like(delay)], axis=2).astype(np.float64)
    sofar.write_sofa(str(delayed), sofa)
    with open_dataset(plain) as (_, read_plain), open_dataset(delayed) as (info, read_delayed):
        assert info.measurements == 6
        for m in range(6):
            np.testing.assert_array_equal(read_delayed(m)[:, : ir.shape[2] - 8], read_plain(m)[:, : ir.shape[2] - 8])
            assert np.all(read_plain(m)[:, :9] == 0.0)  # what the delays stand for


@pytest.mark.parametrize("up", [[0.0, 90.0, 1.0], [0.0, 0.0, 1.0]])
def test_spherical_listener_positions_and_views_are_read(tmp_path, up):
    """ListenerPosition and ListenerView in spherical coordinates (azimuth, elevation in
    degrees, radius in metres), ListenerUp written in that type (0, 90, 1) or, as some files
    do, in cartesian: the same poses as the cartesian file."""
    from evaluation.sofa_dataset import open_dataset

    def spherical(f):
        for name in ("ListenerPosition", "ListenerView"):
            v = np.asarray(f[name][:])
            radius = np.linalg.norm(v, axis=1)
            f[name][:] = np.column_stack([np.degrees(np.arctan2(v[:, 1], v[:, 0])), np.degrees(np.arcsin(v[:, 2] / radius)),
                                          radius])
            f[name].Type, f[name].Units = "spherical", "degree, degree, metre"
        f["ListenerUp"][:] = [up]

    foreign_file(tmp_path / "plain.sofa", measurements=5)
    foreign_file(tmp_path / "spherical.sofa", measurements=5, mutate=spherical)
    with open_dataset(tmp_path / "plain.sofa", scan=False) as (plain, _), \
            open_dataset(tmp_path / "spherical.sofa", scan=False) as (turned, _):
        np.testing.assert_allclose(turned.poses, plain.poses, atol=1e-9)
        np.testing.assert_allclose(turned.array.source, plain.array.source, atol=1e-9)


def test_synthesized_odometry_without_noise_is_the_relative_pose():
    poses = np.array([[1.0, 1.0, 1.0, 0.0], [1.3, 1.0, 1.0, 0.0], [1.3, 1.0, 1.0, np.pi / 2], [1.2, 1.4, 1.0, 2.0]])
    odometry = synthesized_odometry(poses, (0.0, 0.0), np.random.default_rng(0))
    np.testing.assert_allclose(odometry[:3], [[0, 0, 0], [0.3, 0, 0], [0, 0, np.pi / 2]], atol=1e-12)
    # the last move goes sideways and back in the turned frame (heading pi/2): x_body = 0.4, y_body = 0.1
    np.testing.assert_allclose(odometry[3], [0.4, 0.1, 2.0 - np.pi / 2], atol=1e-12)


def _netcdf_file(path, text):
    from netCDF4 import Dataset

    with Dataset(path, "w") as f:
        f.createDimension("x", 2)
        f.createVariable("v", "f8", ("x",))[:] = [1.0, 2.0]
        f.setncattr("Title", text)


def _other_convention(path):
    import sofar

    sofar.write_sofa(str(path), sofar.Sofa("SimpleFreeFieldHRIR"))


def _nan(f):
    f["Data.IR"][3, 1, 100, 0] = np.nan


def _rename(name):
    return lambda f: f.renameVariable(name, name + "Old")


def _listener_rows(f):
    f.renameVariable("ListenerPosition", "ListenerPositionOld")
    f.createDimension("X", 5)
    f.createVariable("ListenerPosition", "f8", ("X", "C"))[:] = np.ones((5, 3))


def _negative_rate(f):
    f["Data.SamplingRate"][:] = [-48000.0]


def _tilted(f):
    f["ListenerUp"][:] = [[0.0, 0.1, 1.0]]


def _make(case, path):
    if case == "empty":
        path.write_bytes(b"")
    elif case == "text":
        path.write_text("not a dataset\n")
    elif case == "hdf5-not-sofa":
        _netcdf_file(path, "a netCDF file")
    elif case == "other-convention":
        _other_convention(path)
    elif case == "truncated":
        foreign_file(path, measurements=6)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        mutate = {"nan": _nan, "no-listener": _rename("ListenerPosition"), "no-ir": _rename("Data.IR"),
                  "dimensions": _listener_rows, "rate": _negative_rate, "up": _tilted}.get(case)
        foreign_file(path, measurements=6, mutate=mutate)
        if case == "three-receivers":
            import sofar

            smaller = path.with_name("three.sofa")

            sofa = sofar.read_sofa(str(path), verify=False, verbose=False)
            sofa.ReceiverPosition = sofa.ReceiverPosition[:3]
            sofa.Data_IR = sofa.Data_IR[:, :3]
            sofa.Data_Delay = np.zeros((1, 3, 1))
            sofar.write_sofa(str(smaller), sofa)
            smaller.replace(path)


@pytest.mark.parametrize(
    "case, words",
    [
        ("missing", "no such file"),
        ("empty", "the file is empty"),
        ("text", "not an HDF5/netCDF-4 file"),
        ("hdf5-not-sofa", "not SOFA"),
        ("other-convention", "SOFA convention 'SimpleFreeFieldHRIR'"),
        ("no-listener", "the required variable ListenerPosition is missing"),
        ("no-ir", "the required variable Data.IR is missing"),
        ("truncated", "truncated or corrupt"),
        ("nan", "Data.IR of measurement 3 holds NaN"),
        ("dimensions", "dimensions disagree: ListenerPosition has shape (5, 3)"),
        ("three-receivers", "3 receivers; the array needs at least four"),
        ("rate", "Data.SamplingRate must be one positive rate"),
        ("up", "ListenerUp must be +z"),
    ],
)
def test_a_bad_file_is_one_line_naming_it_and_the_problem(tmp_path, capsys, case, words):
    path = tmp_path / f"{case}.sofa"
    if case != "missing":
        _make(case, path)
    out = tmp_path / "never"
    assert main(["evaluate", str(path), "--odometry-noise", "0.01,1", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip() and "evaluating" not in line]
    assert len(err) == 1 and str(path) in err[0] and words in err[0] and "Traceback" not in err[0], err
    assert not out.exists() and not list(tmp_path.glob(".acoustic-slam-*"))
