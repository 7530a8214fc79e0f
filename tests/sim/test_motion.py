"""The robot's wheels: exact without noise, noisy as --odometry-noise says, stopped by walls."""

import numpy as np
import pytest

from frontend.array import DEFAULT_ARRAY
from sim import MoveCommand, OdometryNoise, Pose, ShoeboxRoom, SimulationError, execute_move

ROOM = ShoeboxRoom([10.0, 10.0, 10.0])


def test_noiseless_move_turns_then_drives():
    start = Pose(1.5, 1.5, 5.0, 0.0)
    outcome = execute_move(ROOM, start, MoveCommand(0.3, np.pi / 2), OdometryNoise(), np.random.default_rng(0))
    assert not outcome.collided
    assert outcome.pose.x == pytest.approx(1.5, abs=1e-12)
    assert outcome.pose.y == pytest.approx(1.8)
    assert outcome.pose.heading == pytest.approx(np.pi / 2)
    assert outcome.odometry == MoveCommand(0.3, np.pi / 2)


def test_odometry_errors_have_the_stated_spread():
    noise = OdometryNoise(translation_fraction=0.02, heading_deg_per_m=2.0)
    rng = np.random.default_rng(3)
    start = Pose(5.0, 5.0, 5.0, 0.0)
    outcomes = [execute_move(ROOM, start, MoveCommand(0.5, 0.0), noise, rng) for _ in range(4000)]
    driven = np.array([np.hypot(o.pose.x - 5.0, o.pose.y - 5.0) for o in outcomes])
    heading_deg = np.rad2deg([o.pose.heading for o in outcomes])
    assert np.std(driven / 0.5 - 1.0) == pytest.approx(0.02, rel=0.05)
    assert np.std(heading_deg) == pytest.approx(2.0 * 0.5, rel=0.05)
    assert all(o.odometry == MoveCommand(0.5, 0.0) for o in outcomes)


def test_a_move_into_a_wall_stops_short_and_counts_a_collision():
    start = Pose(9.5, 5.0, 5.0, 0.0)
    outcome = execute_move(ROOM, start, MoveCommand(1.0, 0.0), OdometryNoise(), np.random.default_rng(0))
    assert outcome.collided
    gap = 10.0 - outcome.pose.x - DEFAULT_ARRAY.body_radius_m
    assert 0 < gap < 0.01
    assert outcome.odometry.forward_m == pytest.approx(outcome.pose.x - 9.5)


def test_a_robot_outside_the_room_is_refused():
    with pytest.raises(SimulationError, match="does not fit"):
        execute_move(ROOM, Pose(10.05, 5.0, 5.0, 0.0), MoveCommand(0.1, 0.0), OdometryNoise(), np.random.default_rng(0))
    with pytest.raises(SimulationError, match=">= 0"):
        OdometryNoise(-0.1, 0.0)
