"""The issue's acceptance runs: the thesis scenario, 1000 steps each (about half a minute).

Accuracy only; speed is for the benchmarks."""

import pytest

from evaluation.explore import run_exploration
from evaluation.settings import Scenario, Settings


@pytest.fixture(scope="module")
def default_run():
    return run_exploration(Settings()).report()


@pytest.fixture(scope="module")
def noisy_run():
    return run_exploration(Settings(Scenario(odometry_noise=(0.02, 2.0), snr_db=20.0, seed=1))).report()


def test_default_exploration_maps_the_thesis_room(default_run):
    graph = default_run["backends"]["factor_graph"]
    assert graph["map_rms_m"] <= 0.005
    assert graph["wall_offset_rmse_m"] <= 0.002
    assert graph["wall_angle_rmse_deg"] <= 0.1
    assert graph["false_walls"] == 0
    found = {w["true_index"] for w in graph["walls"] if w["true_index"] is not None}
    assert {0, 1, 2, 3} <= found  # the four walls (4 and 5, the floor and ceiling, may join them)
    planner = default_run["planner"]
    assert planner["collisions"] == 0
    assert planner["perimeter_coverage"] >= 0.95


def test_noisy_odometry_and_20_db(noisy_run):
    graph = noisy_run["backends"]["factor_graph"]
    dead_reckoning = noisy_run["backends"]["dead_reckoning"]
    assert graph["ate_rmse_m"] <= 0.015  # 0.011 measured; 0.017 before the start listens
    assert graph["map_rms_m"] <= 0.005  # 0.0036 measured; 0.0074 before
    assert dead_reckoning["ate_rmse_m"] >= 5.0 * graph["ate_rmse_m"]
    assert noisy_run["planner"]["collisions"] == 0
