"""Virtual (image) source localization from the four ranges of one peak group (thesis 3.2.2).

`locate_thesis` is the thesis's closed form (eqs. 3.6-3.8, z from appendix A.3), which holds
for the regular tetrahedron of thesis section 3.2.2 only. Its y carries the thesis's sign slip:
eq. 3.6 has + d31^2 - d41^2 where the algebra (eq. 3.4 minus eq. 3.5) gives - d31^2 + d41^2,
an error of (d31^2 - d41^2) / a, kept here because thesis mode reproduces the thesis. `locate` is exact for any array: a
linear solve of the differenced range equations, then Gauss-Newton on all ranges, with the
position covariance propagated from the range variances.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

GAUSS_NEWTON_ITERATIONS = 4


def locate_thesis(ranges_m: ArrayLike, edge_m: float) -> NDArray[np.float64]:
    """The thesis's closed form: virtual source (x, y, z) in the robot frame from r1..r4.

    Parameters
    ----------
    ranges_m : (..., 4) array
        Path lengths r_i to microphones M1..M4 (m).
    edge_m : float
        Tetrahedron edge a (m).
    """
    r = np.asarray(ranges_m, dtype=np.float64)
    a = edge_m
    r1 = r[..., 0]
    d21, d31, d41 = r[..., 1] - r1, r[..., 2] - r1, r[..., 3] - r1
    y = (-2 * r1 * (d31 - d41) + d31**2 - d41**2) / (2 * a)  # eq. 3.6 as printed (sign slip)
    x = (2 * r1 * (d41 + d31 - 2 * d21) + d41**2 + d31**2 - 2 * d21**2) / (-2 * np.sqrt(3) * a)  # eq. 3.8
    z = (2 * d21 * r1 + d21**2 - 2 * np.sqrt(3) / 3 * a * x + a**2 / 3) / (2 * np.sqrt(6) / 3 * a)  # A.3
    return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True, eq=False)
class Located:
    """Virtual sources of G peak groups.

    Attributes
    ----------
    positions : (G, 3) array
        Robot frame (m).
    covariances : (G, 3, 3) array
        Position covariance (m^2) from the range standard deviations.
    chi2 : (G,) array
        Weighted sum of squared range residuals (M - 3 degrees of freedom).
    """

    positions: NDArray[np.float64]
    covariances: NDArray[np.float64]
    chi2: NDArray[np.float64]


def locate(ranges_m: ArrayLike, microphones: ArrayLike, range_sigma_m: ArrayLike) -> Located:
    """Least-squares virtual sources of G groups of M >= 4 ranges each.

    Parameters
    ----------
    ranges_m : (G, M) array
        Path length from the virtual source to each microphone (m).
    microphones : (M, 3) array
        Microphone positions, robot frame (m).
    range_sigma_m : (G, M) array or float
        Standard deviation of each range (m).
    """
    r = np.atleast_2d(np.asarray(ranges_m, dtype=np.float64))
    mics = np.asarray(microphones, dtype=np.float64)
    sigma = np.broadcast_to(np.asarray(range_sigma_m, dtype=np.float64), r.shape)
    weights = 1.0 / sigma**2
    # Linear start: |v - m_i|^2 - |v - m_0|^2 = r_i^2 - r_0^2 is linear in v.
    rhs = (np.sum(mics[1:] ** 2, axis=1) - np.sum(mics[0] ** 2))[None, :] - (r[:, 1:] ** 2 - r[:, :1] ** 2)
    position = rhs @ _linear_solution(mics.tobytes(), mics.shape[0]).T  # (G, 3): every group's least squares at once
    position, covariances, chi2 = _gauss_newton(np.ascontiguousarray(position), mics, r, np.ascontiguousarray(weights))
    return Located(positions=position, covariances=covariances, chi2=chi2)


@functools.lru_cache(maxsize=8)
def _linear_solution(microphone_bytes: bytes, n_microphones: int) -> NDArray[np.float64]:
    """The pseudo-inverse of the differenced range equations' design, 2 (m_i - m_0), i >= 1
    (the same for every group and scan of one array)."""
    mics = np.frombuffer(microphone_bytes, dtype=np.float64).reshape(n_microphones, 3)
    solution = np.linalg.pinv(2.0 * (mics[1:] - mics[0]))
    solution.setflags(write=False)
    return solution


def linear_chi2(ranges_m: ArrayLike, microphones: ArrayLike, range_sigma_m: ArrayLike) -> NDArray[np.float64]:
    """The chi-square of four ranges' one inconsistency, to first order, without iterating.

    The differenced range equations fix the source v exactly from four ranges; what is left is
    e = |v - m_0| - r_0 (`linear_inconsistency`), and e^2 / var(e), with var(e) propagated
    from the range variances, is `locate`'s chi-square to first order. A cheap gate before the
    full fit.

    Parameters as for `locate`, with M = 4 microphones.
    """
    r = np.atleast_2d(np.asarray(ranges_m, dtype=np.float64))
    inconsistency, gradient = linear_inconsistency(r, microphones)
    sigma = np.broadcast_to(np.asarray(range_sigma_m, dtype=np.float64), r.shape)
    return inconsistency**2 / np.maximum(np.sum((gradient * sigma) ** 2, axis=1), 1e-300)


def linear_inconsistency(ranges_m: ArrayLike, microphones: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The one inconsistency e of each group of four ranges (see `linear_chi2`) and its
    gradient de/dr_i (G, 4). To first order, e / (de/dr_k) is how far range k lies from
    where the other three put its source: the range it would have, were it alone in error."""
    r = np.atleast_2d(np.asarray(ranges_m, dtype=np.float64))
    mics = np.ascontiguousarray(microphones, dtype=np.float64)
    if mics.shape[0] != 4 or r.shape[1] != 4:
        raise ValueError("the linear inconsistency takes four microphones")
    solve = np.linalg.inv(2.0 * (mics[1:] - mics[0]))
    return _linear_inconsistency(np.ascontiguousarray(r), mics, np.ascontiguousarray(solve))


@njit(cache=True)
def _linear_inconsistency(r, mics, solve):
    """`linear_inconsistency` of each row of `r`, `solve` the inverse of the differenced
    equations' design: v = solve (|m_i|^2 - |m_0|^2 - r_i^2 + r_0^2)_i."""
    n = r.shape[0]
    inconsistency, gradient = np.empty(n), np.empty((n, 4))
    base, rhs, towards = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        base[i] = (mics[i + 1, 0] ** 2 + mics[i + 1, 1] ** 2 + mics[i + 1, 2] ** 2) - (mics[0, 0] ** 2 + mics[0, 1] ** 2 + mics[0, 2] ** 2)
    for g in range(n):
        for i in range(3):
            rhs[i] = base[i] - (r[g, i + 1] ** 2 - r[g, 0] ** 2)
        distance = 0.0
        for a in range(3):
            towards[a] = (rhs[0] * solve[a, 0] + rhs[1] * solve[a, 1] + rhs[2] * solve[a, 2]) - mics[0, a]
            distance += towards[a] * towards[a]
        distance = np.sqrt(distance)
        scale = max(distance, 1e-12)
        total = 0.0
        for i in range(3):
            along = (towards[0] / scale) * solve[0, i] + (towards[1] / scale) * solve[1, i] + (towards[2] / scale) * solve[2, i]
            gradient[g, i + 1] = -2.0 * r[g, i + 1] * along
            total += along
        gradient[g, 0] = 2.0 * r[g, 0] * total - 1.0
        inconsistency[g] = distance - r[g, 0]
    return inconsistency, gradient


@njit(cache=True)
def _gauss_newton(start, mics, ranges, weights):
    """GAUSS_NEWTON_ITERATIONS weighted Gauss-Newton steps on each group's ranges from its
    start, then the position covariance (the inverse information) and the chi-square."""
    n_groups, n_mics = ranges.shape
    positions, covariances, chi2 = start.copy(), np.empty((n_groups, 3, 3)), np.empty(n_groups)
    information, gradient, covariance, row = np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty(3)
    for g in range(n_groups):
        for iteration in range(GAUSS_NEWTON_ITERATIONS + 1):
            information[:] = 0.0
            gradient[:] = 0.0
            chi2[g] = 0.0
            for i in range(n_mics):
                for r in range(3):
                    row[r] = positions[g, r] - mics[i, r]
                predicted = np.sqrt(row[0] * row[0] + row[1] * row[1] + row[2] * row[2])
                for r in range(3):
                    row[r] /= max(predicted, 1e-12)  # d(range)/d(position)
                residual = ranges[g, i] - predicted
                w = weights[g, i]
                chi2[g] += w * residual * residual
                for r in range(3):
                    gradient[r] += w * row[r] * residual
                    for c in range(3):
                        information[r, c] += w * row[r] * row[c]
            _invert3(information, covariance)
            if iteration == GAUSS_NEWTON_ITERATIONS:
                break
            for r in range(3):
                positions[g, r] += covariance[r, 0] * gradient[0] + covariance[r, 1] * gradient[1] + covariance[r, 2] * gradient[2]
        for r in range(3):  # element by element: a slice assignment here takes seconds to compile
            for c in range(3):
                covariances[g, r, c] = covariance[r, c]
    return positions, covariances, chi2


@njit(cache=True)
def _invert3(m, inverse):
    """`inverse` := the inverse of the 3 x 3 matrix `m`, by its adjugate (no LAPACK call and
    no allocation for so small a matrix)."""
    inverse[0, 0] = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    inverse[0, 1] = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    inverse[0, 2] = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    inverse[1, 0] = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    inverse[1, 1] = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    inverse[1, 2] = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    inverse[2, 0] = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    inverse[2, 1] = m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]
    inverse[2, 2] = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    determinant = m[0, 0] * inverse[0, 0] + m[0, 1] * inverse[1, 0] + m[0, 2] * inverse[2, 0]
    inverse /= determinant
