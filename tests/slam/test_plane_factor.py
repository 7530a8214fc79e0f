"""The robust plane factor: the built-in factor's error, Jacobians checked numerically."""

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from slam.plane_factor import plane_factor

RNG = np.random.default_rng(4)


def random_case():
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*RNG.uniform(-np.pi, np.pi, 3)), RNG.uniform(-5, 5, 3))
    normal = RNG.standard_normal(3)
    plane = gtsam.OrientedPlane3(gtsam.Unit3(normal / np.linalg.norm(normal)), RNG.uniform(-6, 6))
    noisy = gtsam.OrientedPlane3(gtsam.Unit3(normal + 0.1 * RNG.standard_normal(3)), RNG.uniform(-6, 6))
    return pose, plane, noisy.transform(pose).planeCoefficients()


@pytest.mark.parametrize("case", range(20))
def test_error_equals_the_built_in_factor_and_jacobians_match_numerical_derivatives(case):
    pose, plane, measured = random_case()
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, plane)
    ours = plane_factor(measured, noise, 0, 1)
    builtin = gtsam.OrientedPlane3Factor(measured, noise, 0, 1)
    np.testing.assert_allclose(ours.unwhitenedError(values), builtin.unwhitenedError(values), atol=1e-12)

    measured_plane = gtsam.OrientedPlane3(measured)

    def error(x: gtsam.Pose3, p: gtsam.OrientedPlane3) -> np.ndarray:
        return p.transform(x).errorVector(measured_plane)

    linear = ours.linearize(values)
    jacobian, _ = linear.jacobian()
    sigma = 0.01  # the whitened Jacobian is the plain one over sigma
    np.testing.assert_allclose(jacobian[:, :6] * sigma, numericalDerivative21(error, pose, plane), atol=1e-5)
    np.testing.assert_allclose(jacobian[:, 6:] * sigma, numericalDerivative22(error, pose, plane), atol=1e-5)


def test_takes_a_robust_noise_model_that_the_built_in_factor_refuses():
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Isotropic.Sigma(3, 0.01))
    pose, plane, measured = random_case()
    with pytest.raises(TypeError):
        gtsam.OrientedPlane3Factor(measured, robust, 0, 1)
    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, plane)
    factor = plane_factor(measured, robust, 0, 1)
    gaussian = plane_factor(measured, gtsam.noiseModel.Isotropic.Sigma(3, 0.01), 0, 1)
    assert factor.error(values) < gaussian.error(values)  # a large residual is down-weighted
