"""The built-in engine's diffuse tail against pyroomacoustics: Sabine's formula against its
inverse_sabine, the tail's level against its high-order image sources."""

import numpy as np
import pytest

from sim import ShoeboxRoom
from sim.diffuse import eyring_rt60, sabine_rt60
from sim.engines import BuiltinEngine, HybridEngine


@pytest.mark.parametrize("rt60, room", [(0.3, (6.0, 5.0, 3.0)), (0.8, (10.0, 8.0, 4.0)), (1.5, (4.0, 3.0, 2.5))])
def test_sabine_inverts_pyroomacoustics_inverse_sabine(rt60, room):
    import pyroomacoustics as pra

    absorption, _ = pra.inverse_sabine(rt60, list(room), c=343.0)
    assert sabine_rt60(np.array(room), absorption) == pytest.approx(rt60, rel=1e-6)


def test_eyring_by_hand_and_below_sabine():
    # 6 x 5 x 3 m: S = 126 m^2, V = 90 m^3; a = 0.19: T = 24 ln 10 x 90 / (343 x 126 x -ln 0.81)
    expected = 24 * np.log(10) * 90 / (343 * 126 * -np.log(0.81))
    assert eyring_rt60(np.array([6.0, 5.0, 3.0]), 0.19) == pytest.approx(expected)
    assert eyring_rt60(np.array([6.0, 5.0, 3.0]), 0.19) < sabine_rt60(np.array([6.0, 5.0, 3.0]), 0.19)


def test_the_tail_has_the_level_of_many_orders_of_image_sources():
    """Against pyroomacoustics' image sources to order 20 (no ray tracing, no air absorption
    difference that matters here): the mean squared response 50-150 ms after the sound left,
    per unit of pulse energy (Peterson's 1.56, pyroomacoustics' fractional delay about 1),
    agrees within a factor 2."""
    room, reflection = (6.0, 5.0, 3.0), 0.9
    source = np.array([1.6, 1.5, 1.2])
    microphones = np.array([[1.5, 1.5, 1.2], [1.45, 1.55, 1.2], [1.5, 1.45, 1.3]])
    ours = BuiltinEngine(ShoeboxRoom(room, reflection), 2, diffuse=True).rirs(
        source, microphones, 44100.0, 343.0, 8000, np.random.default_rng(0))
    theirs = HybridEngine(room, 1 - reflection**2, 0.0, None, 20, 0).rirs(
        source, microphones, 44100.0, 343.0, 8000, np.random.default_rng(0))
    window = slice(int(0.05 * 44100), int(0.15 * 44100))
    ratio = (np.mean(ours[:, window] ** 2) / 1.56) / np.mean(theirs[:, window] ** 2)
    assert 0.5 < ratio < 2.0
    # and before the tail's onset the built-in response is its image sources alone
    plain = BuiltinEngine(ShoeboxRoom(room, reflection), 2).rirs(source, microphones, 44100.0, 343.0, 8000, np.random.default_rng(0))
    onset = int(3 * 3.0 / 343.0 * 44100)
    np.testing.assert_array_equal(ours[:, :onset], plain[:, :onset])
