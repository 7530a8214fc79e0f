"""The robust plane factor: zero at the truth, the built-in factor's error to first order,
Jacobians checked numerically, and a robust noise model that the built-in factor refuses."""

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from slam.plane_factor import anchored_plane_factor

RNG = np.random.default_rng(4)
SIGMA = 0.01


def random_case(spread: float = 0.1):
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*RNG.uniform(-np.pi, np.pi, 3)), RNG.uniform(-5, 5, 3))
    normal = RNG.standard_normal(3)
    plane = gtsam.OrientedPlane3(gtsam.Unit3(normal / np.linalg.norm(normal)), RNG.uniform(-6, 6))
    seen = plane.transform(pose)
    noisy = gtsam.OrientedPlane3(gtsam.Unit3(seen.normal().point3() + spread * RNG.standard_normal(3)), seen.distance() + spread)
    return pose, plane, noisy


def values_of(pose: gtsam.Pose3, plane: gtsam.OrientedPlane3) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, gtsam.Pose3())  # the anchor: the world origin
    values.insert(2, plane)
    return values


def test_zero_at_the_truth_and_the_built_in_error_to_first_order():
    noise = gtsam.noiseModel.Isotropic.Sigma(3, SIGMA)
    pose, plane, _ = random_case()
    exact = anchored_plane_factor(plane.transform(pose), noise, 0, 1, 2)
    np.testing.assert_allclose(exact.unwhitenedError(values_of(pose, plane)), 0.0, atol=1e-9)
    pose, plane, measured = random_case(spread=1e-3)
    ours = anchored_plane_factor(measured, noise, 0, 1, 2).unwhitenedError(values_of(pose, plane))
    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, plane)
    builtin = gtsam.OrientedPlane3Factor(measured.planeCoefficients(), noise, 0, 1).unwhitenedError(values)
    # the same residual, measured from the other end (the measured plane's tangent basis)
    np.testing.assert_allclose(ours, -builtin, atol=1e-5)


def test_the_error_is_the_measured_planes_error_vector_to_the_prediction():
    """What slam.geometry.plane_covariance assumes: error = measured.errorVector(predicted)."""
    noise = gtsam.noiseModel.Isotropic.Sigma(3, SIGMA)
    pose, plane, measured = random_case(spread=0.05)
    error = anchored_plane_factor(measured, noise, 0, 1, 2).unwhitenedError(values_of(pose, plane))
    np.testing.assert_allclose(error, measured.errorVector(plane.transform(pose)), atol=1e-9)


@pytest.mark.parametrize("case", range(20))
def test_jacobians_match_numerical_derivatives(case):
    pose, plane, measured = random_case()
    factor = anchored_plane_factor(measured, gtsam.noiseModel.Isotropic.Sigma(3, SIGMA), 0, 1, 2)

    def error(x: gtsam.Pose3, p: gtsam.OrientedPlane3) -> np.ndarray:
        return factor.unwhitenedError(values_of(x, p))

    jacobian, _ = factor.linearize(values_of(pose, plane)).jacobian()
    # columns: pose (6), anchor (6), plane (3); the whitened Jacobian is the plain one over sigma
    np.testing.assert_allclose(jacobian[:, :6] * SIGMA, numericalDerivative21(error, pose, plane), atol=1e-5)
    np.testing.assert_allclose(jacobian[:, 12:] * SIGMA, numericalDerivative22(error, pose, plane), atol=1e-5)


def test_takes_a_robust_noise_model_that_the_built_in_factor_refuses():
    gaussian = gtsam.noiseModel.Isotropic.Sigma(3, SIGMA)
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), gaussian)
    pose, plane, measured = random_case()
    with pytest.raises(TypeError):
        gtsam.OrientedPlane3Factor(measured.planeCoefficients(), robust, 0, 1)
    values = values_of(pose, plane)
    huber = anchored_plane_factor(measured, robust, 0, 1, 2).error(values)
    assert huber < anchored_plane_factor(measured, gaussian, 0, 1, 2).error(values)  # a large residual is down-weighted
