"""Floor plans and polygon rooms: checks, distances and the body's free distance, against
closed forms and brute force."""

import numpy as np
import pytest

from sim import PolygonRoom, ShoeboxRoom, SimulationError
from sim.floor_plan import free_distance, inside_polygon, segment_distances, wall_segments

L_SHAPE = [(0, 0), (8, 0), (8, 4), (4, 4), (4, 7), (0, 7)]


@pytest.mark.parametrize("corners, words", [
    ([(0, 0), (4, 0)], "at least three"),
    ([(0, 0), (4, 0), (4, 4), (0, 4)][::-1], "clockwise"),
    ([(0, 0), (6, 0), (6, 4), (2, -2)], "not simple"),
    ([(0, 0), (4, 0), (4, 0), (0, 4)], "repeats a vertex"),
    ([(0, 0), (1, 1), (2, 2)], "no area"),
])
def test_bad_polygons_are_refused_with_a_reason(corners, words):
    with pytest.raises(SimulationError, match=words):
        PolygonRoom(corners, 3.0)


def test_a_rectangle_polygon_has_the_shoeboxs_planes():
    box = ShoeboxRoom((6.0, 5.0, 3.0))
    polygon = PolygonRoom(box.floor_plan, 3.0)
    order = [2, 1, 3, 0, 4, 5]  # south, east, north, west, floor, ceiling in the box's order
    np.testing.assert_allclose(polygon.planes[np.argsort(order)] + 0.0, box.planes + 0.0, atol=1e-12)


def test_l_shape_inside_and_distances_by_hand():
    room = PolygonRoom(L_SHAPE, 3.0)
    assert room.contains((2.0, 6.0, 1.0)) and room.contains((6.0, 2.0, 1.0))
    assert not room.contains((6.0, 6.0, 1.0))  # the missing quarter
    # (5, 5) lies outside, 1 m from the reflex corner's walls: its nearest surface is a wall
    # at 1 m (the wall x = 4 from (4, 4) to (4, 7)), not the plane y = 4 extended
    assert room.surface_distances(np.array([[5.0, 5.0, 1.5]]))[0] == pytest.approx(1.0)
    # beside the reflex corner, in a tall room: the plane of the wall y = 4 runs through the
    # room 0.5 m away, but the wall ends at x = 4; the nearest surface is the wall x = 4 at 1 m
    tall = PolygonRoom(L_SHAPE, 10.0)
    assert tall.surface_distances(np.array([[3.0, 4.5, 5.0]]))[0] == pytest.approx(1.0)
    assert tall.surface_distances(np.array([[2.0, 4.0, 5.0]]))[0] == pytest.approx(2.0)


def test_free_distance_against_small_steps():
    rng = np.random.default_rng(3)
    room = PolygonRoom(L_SHAPE, 3.0)
    segments = wall_segments(room.floor_plan)
    for _ in range(200):
        start = rng.uniform((0.4, 0.4), (7.6, 6.6))
        if not room.fits(start, 0.3):
            continue
        angle = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(angle), np.sin(angle)])
        exact = free_distance(segments, start, direction, 0.3)
        t = np.arange(0.0, 12.0, 1e-3)
        clear = np.min(segment_distances(start + t[:, None] * direction, segments), axis=1) >= 0.3
        brute = t[np.argmin(clear)] if not clear.all() else np.inf
        assert exact == pytest.approx(brute, abs=2e-3)


def test_inside_polygon_agrees_with_the_box():
    box = ShoeboxRoom((6.0, 5.0, 3.0))
    points = np.random.default_rng(1).uniform(-1, 7, (500, 2))
    expected = (points[:, 0] > 0) & (points[:, 0] < 6) & (points[:, 1] > 0) & (points[:, 1] < 5)
    np.testing.assert_array_equal(inside_polygon(points, box.floor_plan), expected)
