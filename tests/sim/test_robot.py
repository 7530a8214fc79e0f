"""The robot's body: the array from frontend's one definition, carried by a pose."""

import itertools

import numpy as np
import pytest

from frontend.array import DEFAULT_ARRAY
from sim import Pose, SimulationError, transducers


def test_all_six_edges_are_0_15_m():
    mics = DEFAULT_ARRAY.microphones
    edges = [np.linalg.norm(mics[i] - mics[j]) for i, j in itertools.combinations(range(4), 2)]
    np.testing.assert_allclose(edges, 0.15, rtol=0, atol=1e-12)


def test_base_centre_is_the_origin_and_m1_is_the_apex():
    mics = DEFAULT_ARRAY.microphones
    np.testing.assert_allclose(mics[1:].mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(mics[1:, 2], 0.0)
    assert mics[0, 2] == pytest.approx(np.sqrt(6) / 3 * 0.15)
    np.testing.assert_allclose(DEFAULT_ARRAY.source, [0.15, 0.0, 0.0])


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 90.0, -120.0])
def test_transducers_turn_with_the_heading(heading_deg):
    """Thesis appendix A.2 places M2, M3, M4 at sqrt(3)/3 a from the origin at angles
    180, 60 and -60 degrees from the heading, M1 above, the source 0.15 m ahead."""
    pose = Pose(1.5, 1.5, 5.0, np.deg2rad(heading_deg))
    world = transducers(pose)
    r = np.sqrt(3) / 3 * 0.15
    for mic, offset in zip(world.microphones[1:], (180.0, 60.0, -60.0)):
        angle = np.deg2rad(heading_deg + offset)
        np.testing.assert_allclose(mic, [1.5 + r * np.cos(angle), 1.5 + r * np.sin(angle), 5.0], atol=1e-12)
    np.testing.assert_allclose(world.microphones[0], [1.5, 1.5, 5.0 + np.sqrt(6) / 3 * 0.15])
    heading = np.deg2rad(heading_deg)
    np.testing.assert_allclose(world.source, [1.5 + 0.15 * np.cos(heading), 1.5 + 0.15 * np.sin(heading), 5.0])


def test_nan_pose_is_refused():
    with pytest.raises(SimulationError, match="NaN"):
        Pose(1.0, np.nan, 1.0, 0.0)
