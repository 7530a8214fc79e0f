"""Conversions into GTSAM: motions, planes and their covariances, checked by hand."""

import numpy as np
import pytest

from slam.geometry import plane_covariance, plane_from_wall_point, planar_pose, relative_motion


def test_relative_motion_turns_then_drives():
    start = planar_pose(1.5, 1.5, 5.0, 0.0)
    end = start.compose(relative_motion(0.3, np.pi / 2))
    np.testing.assert_allclose(end.translation(), [1.5, 1.8, 5.0], atol=1e-12)
    assert end.rotation().yaw() == pytest.approx(np.pi / 2)


def test_plane_from_wall_point_follows_the_design_convention():
    """A wall 1.5 m to the robot's right (y = -1.5 in the robot frame): normal +y, d = 1.5."""
    plane = plane_from_wall_point(np.array([0.0, -1.5, 0.0]))
    np.testing.assert_allclose(plane.planeCoefficients(), [0.0, 1.0, 0.0, 1.5], atol=1e-12)
    # the same wall seen from the world frame: robot at (1.5, 1.5) heading +x -> y = 0 wall
    world = plane.transform(planar_pose(1.5, 1.5, 5.0, 0.0).inverse())
    np.testing.assert_allclose(world.planeCoefficients(), [0.0, 1.0, 0.0, 0.0], atol=1e-12)


FLIP = np.diag([-1.0, -1.0, 1.0])  # between the factor's error and OrientedPlane3's local coordinates


def test_plane_covariance_is_the_factors_error_covariance_by_monte_carlo():
    """The plane factor's error, measured.errorVector(predicted), over noisy wall points:
    its covariance, cross terms included, is what plane_covariance says."""
    rng = np.random.default_rng(1)
    point = np.array([2.0, -1.0, 0.5])
    covariance = np.array([[1e-4, 1.5e-4, 0.0], [1.5e-4, 4e-4, 5e-5], [0.0, 5e-5, 2.5e-5]])
    true = plane_from_wall_point(point)
    samples = rng.multivariate_normal(point, covariance, 20000)
    errors = np.array([plane_from_wall_point(p).errorVector(true) for p in samples])
    predicted = plane_covariance(point, covariance)
    np.testing.assert_allclose(np.cov(errors.T), predicted, atol=0.03 * np.abs(predicted).max())
    assert abs(predicted[0, 2]) > 0.1 * np.sqrt(predicted[0, 0] * predicted[2, 2])  # the cross terms matter here


def test_in_local_coordinates_the_cross_terms_are_the_other_way():
    """OrientedPlane3.localCoordinates counts the normal measured minus predicted, as the
    offset: the same covariance with the normal-offset cross terms reversed."""
    rng = np.random.default_rng(1)
    point = np.array([2.0, -1.0, 0.5])
    covariance = np.array([[1e-4, 1.5e-4, 0.0], [1.5e-4, 4e-4, 5e-5], [0.0, 5e-5, 2.5e-5]])
    base = plane_from_wall_point(point)
    samples = rng.multivariate_normal(point, covariance, 20000)
    local = np.array([base.localCoordinates(plane_from_wall_point(p)) for p in samples])
    predicted = FLIP @ plane_covariance(point, covariance) @ FLIP
    np.testing.assert_allclose(np.cov(local.T), predicted, atol=0.03 * np.abs(predicted).max())


@pytest.mark.parametrize("point", [[2.0, -1.0, 0.5], [0.0, 0.0, -5.0], [-8.5, 0.1, 0.0]])
def test_plane_covariance_matches_a_central_difference_jacobian(point):
    """The closed-form Jacobian against numerical derivatives of localCoordinates (whose
    normal part is the factor error's with the other sign)."""
    point = np.array(point)
    base = plane_from_wall_point(point)
    step = 1e-6
    jacobian = np.empty((3, 3))
    for axis in range(3):
        delta = np.zeros(3)
        delta[axis] = step
        plus = base.localCoordinates(plane_from_wall_point(point + delta))
        minus = base.localCoordinates(plane_from_wall_point(point - delta))
        jacobian[:, axis] = (plus - minus) / (2 * step)
    covariance = np.array([[1e-4, 2e-5, 0.0], [2e-5, 4e-4, 1e-5], [0.0, 1e-5, 2.5e-5]])
    np.testing.assert_allclose(FLIP @ plane_covariance(point, covariance) @ FLIP, jacobian @ covariance @ jacobian.T,
                               rtol=1e-6, atol=1e-14)
