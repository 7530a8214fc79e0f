"""The engines a world sounds with: pyroomacoustics' hybrid engine in this project's time
convention, periodic measurements of long responses, and a transducer chain."""

import numpy as np
import pytest

from frontend.array import DEFAULT_ARRAY
from sim import Pose, ShoeboxRoom, transducers
from sim.engines import BuiltinEngine, HybridEngine, transducer_band
from sim.recording import fold_to_period, periodic_recording

FS, C = 44100.0, 343.0


@pytest.fixture(scope="module")
def both():
    room = ShoeboxRoom([6.0, 5.0, 3.0], 0.9)
    body = transducers(Pose(1.7, 1.4, 1.2, 0.4), DEFAULT_ARRAY)
    rng = np.random.default_rng(0)
    builtin = BuiltinEngine(room, 1).rirs(body.source, body.microphones, FS, C, 4000, rng)
    hybrid = HybridEngine((6.0, 5.0, 3.0), absorption=0.19, scattering=0.0, image_order=1, rays=500,
                          air_absorption=False).rirs(body.source, body.microphones, FS, C, 4000, rng)
    return body, builtin, hybrid


def test_the_hybrid_engine_speaks_in_this_projects_time(both):
    """pyroomacoustics' 40-sample delay is taken out: the direct sound peaks where the
    distance says, in both engines."""
    body, builtin, hybrid = both
    expected = np.linalg.norm(body.microphones - body.source, axis=1) * FS / C
    for rirs in (builtin, hybrid):
        peaks = np.argmax(np.abs(rirs[:, :200]), axis=1)
        assert np.all(np.abs(peaks - expected) <= 1.0)


def test_the_first_wall_echo_arrives_alike_in_both_engines(both):
    body, builtin, hybrid = both
    floor_image = body.source * np.array([1, 1, -1])  # mirrored in the floor z = 0
    arrival = np.linalg.norm(body.microphones - floor_image, axis=1) * FS / C
    for channel, t in enumerate(arrival):
        window = slice(int(t) - 3, int(t) + 4)
        assert abs(np.argmax(np.abs(builtin[channel, window])) - np.argmax(np.abs(hybrid[channel, window]))) <= 1


def test_a_response_longer_than_the_period_folds_onto_it():
    rng = np.random.default_rng(1)
    long = rng.normal(size=(2, 25))
    folded = fold_to_period(long, 10)
    np.testing.assert_allclose(folded, long[:, :10] + long[:, 10:20] + np.pad(long[:, 20:], ((0, 0), (0, 5))))
    # a periodic excitation through the long response records what it records through the folded one
    excitation = rng.normal(size=10)
    three = np.tile(excitation, 5)
    steady = np.stack([np.convolve(three, h)[30:40] for h in long])
    np.testing.assert_allclose(periodic_recording(excitation, folded), steady, atol=1e-12)


def test_a_transducer_band_passes_its_band_and_rings():
    impulse = np.zeros((1, 4096))
    impulse[0, 100] = 1.0
    heard = transducer_band(impulse, FS, (300.0, 8000.0))
    spectrum = np.abs(np.fft.rfft(heard[0]))
    frequency = np.fft.rfftfreq(4096, 1 / FS)
    assert spectrum[np.argmin(np.abs(frequency - 2000))] > 0.9
    assert spectrum[np.argmin(np.abs(frequency - 50))] < 0.01 and spectrum[np.argmin(np.abs(frequency - 18000))] < 0.05
    assert np.all(heard[0, :100] == 0.0) and np.argmax(np.abs(heard[0])) > 100  # causal, and late


def test_the_ears_hear_the_hybrid_worlds_near_walls_where_they_are():
    """An independent simulator's RIRs through the frontend: the floor and the two near walls
    come out within millimetres. (They come flagged as blended, confidence 0.3: the pulse
    model does not yet fit pyroomacoustics' windowed sinc; that is issue 11's work.)"""
    from evaluation.explore import simulated_world
    from evaluation.settings import Scenario, Settings
    from frontend import observe_recording

    world, excitation = simulated_world(Settings(Scenario(engine="pyroomacoustics", room=(5.0, 4.0, 3.0),
                                                          start=(1.5, 1.5, 1.2), snr_db=40.0)))
    observations = observe_recording(world.measure(), excitation)
    heard = {(tuple(np.round(o.normal).astype(int)), round(o.offset_m, 2)) for o in observations}
    assert {((0, 0, 1), 1.2), ((1, 0, 0), 1.5), ((0, 1, 0), 1.5)} <= heard


def test_an_exploration_runs_in_the_hybrid_engine(tmp_path):
    from evaluation.cli import main
    import json

    out = tmp_path / "hybrid"
    assert main(["explore", "--engine", "pyroomacoustics", "--absorption", "0.5", "--room", "5,4,3", "--start",
                 "1.5,1.5,1.2", "--steps", "24", "--snr-db", "40", "--transducer-band", "300,8000",
                 "--backend", "factor-graph", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["scenario"]["engine"] == "pyroomacoustics"
    assert report["settings"]["scenario"]["transducer_band"] == [300.0, 8000.0]
    assert report["steps"] == 24 and report["planner"]["collisions"] == 0
