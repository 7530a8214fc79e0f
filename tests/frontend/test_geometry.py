"""Virtual-source localization and walls from virtual sources, against closed-form cases."""

import numpy as np
import pytest

from frontend.array import DEFAULT_ARRAY, tetrahedron_microphones
from frontend.localization import linear_chi2, linear_inconsistency, locate, locate_thesis
from frontend.walls import wall_bisector, wall_point_jacobian, wall_points, wall_thesis

MICS = DEFAULT_ARRAY.microphones


def ranges_from(point):
    return np.linalg.norm(MICS - point, axis=1)


@pytest.mark.parametrize("point", [[3.0, 0.2, 0.1], [-1.2, 4.0, -2.5], [0.3, -0.4, 9.0]])
def test_thesis_closed_form_and_its_sign_slip_in_y(point):
    """Eqs. 3.7-3.8 (x) and A.3 (z) are exact. Eq. 3.6 (and A.3) has the quadratic terms of y
    with the wrong sign: subtracting eq. 3.5 from 3.4 gives 2 a y = r4^2 - r3^2, i.e.
    + d41^2 - d31^2, so the thesis's y is off by (d31^2 - d41^2) / a (9 cm for a source 4 m
    to the side). Thesis mode keeps the slip, as the thesis computed it."""
    point = np.array(point)
    r = ranges_from(point)
    d31, d41 = r[2] - r[0], r[3] - r[0]
    thesis = locate_thesis(r, 0.15)
    assert thesis[0] == pytest.approx(point[0], abs=1e-9)
    assert thesis[2] == pytest.approx(point[2], abs=1e-9)
    assert thesis[1] == pytest.approx(point[1] + (d31**2 - d41**2) / 0.15, abs=1e-9)


def test_least_squares_source_is_exact_and_its_covariance_matches_monte_carlo():
    point = np.array([2.5, -1.0, 0.7])
    exact = locate(ranges_from(point)[None, :], MICS, 1e-4)
    np.testing.assert_allclose(exact.positions[0], point, atol=1e-9)
    assert exact.chi2[0] < 1e-12
    rng = np.random.default_rng(0)
    sigma = 2e-4
    noisy = ranges_from(point)[None, :] + sigma * rng.standard_normal((4000, 4))
    located = locate(noisy, MICS, sigma)
    empirical = np.cov(located.positions.T)
    assert np.linalg.norm(empirical - located.covariances[0]) < 0.1 * np.linalg.norm(located.covariances[0])
    assert np.mean(located.chi2) == pytest.approx(1.0, rel=0.1)  # 4 ranges, 3 unknowns


def test_linear_chi2_is_the_located_chi2_to_first_order():
    # random sources 0.5-9 m away, range noise from a tenth of a sample to a few samples
    rng = np.random.default_rng(3)
    directions = rng.standard_normal((3000, 3))
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(0.5, 9.0, (3000, 1))
    sigma = rng.uniform(1e-3, 2e-2, (3000, 1)) * np.ones((1, 4))
    ranges = np.linalg.norm(points[:, None, :] - MICS[None, :, :], axis=2) + sigma * rng.standard_normal((3000, 4))
    located = locate(ranges, MICS, sigma).chi2
    linear = linear_chi2(ranges, MICS, sigma)
    assert np.median(linear / located) == pytest.approx(1.0, abs=0.02)
    # a gate of 4 x 16 on it keeps every group the located chi-square passes at 16
    assert np.all(linear[located <= 16.0] <= 64.0)
    assert np.mean(linear) == pytest.approx(1.0, rel=0.1)  # one degree of freedom
    with pytest.raises(ValueError):
        linear_chi2(ranges[:, :3], MICS[:3], sigma[:, :3])


def test_the_linear_inconsistency_tells_how_far_one_range_lies_from_where_the_other_three_put_it():
    # one range of four exact ones moved by up to a sample (7.8 mm), sources 0.5-9 m away:
    # e / (de/dr_k) gives back the move, against the exact leave-one-out range
    rng = np.random.default_rng(5)
    directions = rng.standard_normal((2000, 3))
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(0.5, 9.0, (2000, 1))
    exact = np.linalg.norm(points[:, None, :] - MICS[None, :, :], axis=2)
    channel = rng.integers(0, 4, 2000)
    move = rng.uniform(-7.8e-3, 7.8e-3, 2000)
    ranges = exact.copy()
    ranges[np.arange(2000), channel] += move
    inconsistency, gradient = linear_inconsistency(ranges, MICS)
    estimate = inconsistency / gradient[np.arange(2000), channel]
    # to first order only: half the moves within 2 per cent of the largest, 95 % within a quarter
    # (the grouping reads it as a first sieve, then locates from the other three)
    assert np.median(np.abs(estimate - move)) < 0.02 * 7.8e-3
    assert np.percentile(np.abs(estimate - move), 95) < 0.25 * 7.8e-3
    assert np.allclose(inconsistency[np.abs(move) < 1e-9], 0.0, atol=1e-9)


def test_any_array_not_only_the_tetrahedron():
    mics = np.vstack([tetrahedron_microphones(0.2), [[0.05, 0.05, 0.3]]])
    point = np.array([1.0, 2.0, 3.0])
    located = locate(np.linalg.norm(mics - point, axis=1)[None, :], mics, 1e-4)
    np.testing.assert_allclose(located.positions[0], point, atol=1e-9)


def mirror(point, normal, offset):
    return point - 2.0 * (normal @ point + offset) * normal


def test_bisector_returns_the_mirror_plane_exactly():
    rng = np.random.default_rng(3)
    source = DEFAULT_ARRAY.source
    for _ in range(20):
        normal = rng.standard_normal(3)
        normal /= np.linalg.norm(normal)
        offset = rng.uniform(0.5, 6.0)  # the robot's side of the wall
        normals, offsets = wall_bisector(mirror(source, normal, offset)[None, :], source)
        np.testing.assert_allclose(normals[0], normal, atol=1e-12)
        assert offsets[0] == pytest.approx(offset, abs=1e-12)


def test_thesis_wall_is_off_by_the_loudspeaker_offset():
    """Co-located approximation d_r = d_v / 2: for a wall straight ahead at d, the image of the
    loudspeaker (0.15 m ahead) is 2 d - 0.15 ahead, so the thesis puts the wall 0.075 m short."""
    source = DEFAULT_ARRAY.source
    ahead = mirror(source, np.array([-1.0, 0.0, 0.0]), 2.0)
    normals, offsets = wall_thesis(ahead[None, :])
    np.testing.assert_allclose(normals[0], [-1.0, 0.0, 0.0])
    assert offsets[0] == pytest.approx(2.0 - 0.075)


@pytest.mark.parametrize("virtual", [[4.0, 1.0, -0.5], [-0.3, 7.2, 2.0], [0.1, -0.2, -9.0]])
def test_wall_point_jacobian_against_finite_differences(virtual):
    virtual = np.array([virtual])
    source = DEFAULT_ARRAY.source
    jacobian = wall_point_jacobian(virtual, source)[0]
    for axis in range(3):
        delta = np.zeros(3)
        delta[axis] = 1e-4
        numeric = (wall_points(*wall_bisector(virtual + delta, source)) - wall_points(*wall_bisector(virtual - delta, source)))[0] / 2e-4
        np.testing.assert_allclose(jacobian[:, axis], numeric, atol=1e-6)


def test_partner_images_make_the_echo_the_second_order_image_of_both_walls():
    """For random walls A and B and loudspeaker, the echo mirrored in A then B (and in B then
    A) gives back B's own first-order image as one of A's two partners; several walls at once
    give each wall's pair."""
    from frontend.images import mirror, partner_images

    rng = np.random.default_rng(11)
    for _ in range(50):
        source = rng.normal(0.0, 0.1, 3)
        planes = []
        for _ in range(3):
            normal = rng.normal(size=3)
            normal /= np.linalg.norm(normal)
            planes.append(np.append(normal, rng.uniform(0.5, 4.0)))
        a, b = planes[0], planes[1]
        image_b = mirror(source, b)
        a_then_b = mirror(mirror(source, a), b)
        b_then_a = mirror(image_b, a)
        np.testing.assert_allclose(partner_images(a_then_b, source, a)[0], image_b, atol=1e-9)
        np.testing.assert_allclose(partner_images(b_then_a, source, a)[1], image_b, atol=1e-9)
        many = partner_images(a_then_b, source, np.array(planes))
        assert many.shape == (3, 2, 3)
        for k, plane in enumerate(planes):
            np.testing.assert_allclose(many[k], partner_images(a_then_b, source, plane), atol=1e-12)
