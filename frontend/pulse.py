"""The band-limited pulse an arrival leaves in a sampled RIR, and fitting it.

An arrival of amplitude A at fractional sample tau is modelled, as in thesis eq. 2.3, by
A sinc(B (k - tau)) on the samples k within +-2 of round(tau); Peterson's pulse has B = 3/5,
a full-band fractional-delay filter B = 1. Fitting that model by least squares removes the
bias a parabola has on such a peak. Arrivals closer than a pulse width are fitted jointly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

HALF_WIDTH = 2
OFFSETS = np.arange(-HALF_WIDTH, HALF_WIDTH + 1)
PETERSON_BANDWIDTH = 0.6
BANDWIDTH_GRID = np.linspace(0.3, 1.0, 15)
BANDWIDTH_ITERATIONS = 8
GAUSS_NEWTON_ITERATIONS = 4
CLUSTER_ITERATIONS = 6
MAX_STEP_SAMPLES = 0.3
#: Starts this far from an integer may belong to the neighbouring support.
AMBIGUOUS_FRACTION = 0.3


def sinc_and_slope(x: NDArray[np.float64], bandwidth: float | NDArray[np.float64]):
    """sinc(B x) and its derivative with respect to x."""
    pu = np.pi * (bandwidth * x)
    tiny = np.abs(pu) < 1e-8
    safe = np.where(tiny, 1.0, pu)
    value = np.where(tiny, 1.0, np.sin(safe) / safe)
    slope = np.where(tiny, 0.0, (np.cos(safe) - value) / safe)  # d sinc(u)/du / pi
    return value, (np.pi * bandwidth) * slope


def _fit_on_centres(rir, tau, centres, bandwidth):
    """Gauss-Newton for (A, tau) of every pulse on the 5 samples around its centre, tau kept
    within half a sample of the centre, A profiled out. Returns tau, A, residual sum."""
    k = centres[:, None] + OFFSETS[None, :]
    samples = rir[k]
    k = k.astype(np.float64)
    bandwidth = np.asarray(bandwidth, dtype=np.float64).reshape(-1, 1) if np.ndim(bandwidth) else bandwidth
    tau = np.clip(tau, centres - 0.5, centres + 0.5)
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        g, slope = sinc_and_slope(k - tau[:, None], bandwidth)
        gg = np.einsum("pk,pk->p", g, g)
        amplitude = np.einsum("pk,pk->p", samples, g) / gg
        residual = samples - amplitude[:, None] * g
        d_tau = -amplitude[:, None] * slope  # d(model)/d(tau)
        d_tau -= (np.einsum("pk,pk->p", d_tau, g) / gg)[:, None] * g
        denominator = np.einsum("pk,pk->p", d_tau, d_tau)
        step = np.einsum("pk,pk->p", d_tau, residual) / np.where(denominator > 0, denominator, 1.0)
        tau = np.clip(tau + np.clip(step, -MAX_STEP_SAMPLES, MAX_STEP_SAMPLES), centres - 0.5, centres + 0.5)
    g, _ = sinc_and_slope(k - tau[:, None], bandwidth)
    amplitude = np.einsum("pk,pk->p", samples, g) / np.einsum("pk,pk->p", g, g)
    cost = np.einsum("pk,pk->p", samples - amplitude[:, None] * g, samples - amplitude[:, None] * g)
    return tau, amplitude, cost


def fit_isolated(rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth):
    """Least-squares (tau, A, cost) of pulses near `initial_tau` (samples), each on its own.

    A pulse is fitted on the 5 samples around round(tau). Where the start lies near a
    half-integer, the other support it could have is fitted too and the better kept: a
    truncated pulse leaves the sample just outside its support at zero, which tells them
    apart. Every centre must lie at least HALF_WIDTH + 1 samples inside the RIR.
    """
    centre = np.rint(initial_tau).astype(np.int64)
    tau, amplitude, cost = _fit_on_centres(rir, initial_tau, centre, bandwidth)
    doubtful = np.flatnonzero(np.abs(initial_tau - centre) > AMBIGUOUS_FRACTION)
    if doubtful.size:
        other = centre[doubtful] + np.where(initial_tau[doubtful] > centre[doubtful], 1, -1)
        width = bandwidth[doubtful] if np.ndim(bandwidth) else bandwidth
        tau2, amplitude2, cost2 = _fit_on_centres(rir, initial_tau[doubtful], other, width)
        better = cost2 < cost[doubtful]
        tau[doubtful[better]] = tau2[better]
        amplitude[doubtful[better]] = amplitude2[better]
        cost[doubtful[better]] = cost2[better]
    return tau, amplitude, cost


def _fit_cluster(rir, tau, amplitude, bandwidth):
    """Joint Gauss-Newton (Levenberg-damped) on (A, tau) of pulses whose supports overlap,
    started from their separate fits. Returns tau, A and each pulse's share of the residual
    (the residual energy on its own support)."""
    tau = tau.astype(np.float64).copy()
    amplitude = amplitude.astype(np.float64).copy()
    first = int(np.rint(tau.min())) - HALF_WIDTH - 1
    last = int(np.rint(tau.max())) + HALF_WIDTH + 1
    k = np.arange(first, last + 1, dtype=np.float64)
    samples = rir[first : last + 1]
    m = tau.size
    for _ in range(CLUSTER_ITERATIONS):
        support = np.abs(k[None, :] - np.rint(tau)[:, None]) <= HALF_WIDTH
        g, slope = sinc_and_slope(k[None, :] - tau[:, None], bandwidth)
        g, slope = g * support, slope * support
        residual = samples - amplitude @ g
        jacobian = np.concatenate([g, -amplitude[:, None] * slope])  # (2m, K)
        normal = jacobian @ jacobian.T
        normal[np.diag_indices(2 * m)] *= 1.0 + 1e-6
        step = np.linalg.solve(normal, jacobian @ residual)
        amplitude += step[:m]
        tau += np.clip(step[m:], -MAX_STEP_SAMPLES, MAX_STEP_SAMPLES)
    support = np.abs(k[None, :] - np.rint(tau)[:, None]) <= HALF_WIDTH
    g, _ = sinc_and_slope(k[None, :] - tau[:, None], bandwidth)
    residual = samples - amplitude @ (g * support)
    return tau, amplitude, support @ residual**2


def fit_pulses(
    rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares delays, amplitudes and residual energies of the pulses near the sorted
    `initial_tau` (samples): each alone, jointly where neighbours are closer than
    2 HALF_WIDTH + 1 samples. Every centre must lie HALF_WIDTH + 1 samples inside `rir`."""
    tau, amplitude, cost = fit_isolated(rir, initial_tau, bandwidth)
    if tau.size < 2:
        return tau, amplitude, cost
    close = np.diff(initial_tau) <= 2 * HALF_WIDTH
    if not np.any(close):
        return tau, amplitude, cost
    cluster = np.concatenate([[0], np.cumsum(~close)])  # runs of peaks joined by small gaps
    in_pair = np.concatenate([close, [False]]) | np.concatenate([[False], close])
    for label in np.unique(cluster[in_pair]):
        members = np.flatnonzero(cluster == label)
        tau[members], amplitude[members], cost[members] = _fit_cluster(rir, tau[members], amplitude[members], bandwidth)
    return tau, amplitude, cost


def estimate_bandwidth(rirs: NDArray[np.float64], peak_indices: NDArray[np.int64]) -> float:
    """Pulse bandwidth B (fraction of Nyquist) shared by isolated strong peaks, one per row of
    `rirs` at `peak_indices` (their maximum samples).

    Gauss-Newton on (tau, B) of each peak with A profiled out, on the 5 samples around its
    maximum; the peaks' estimates are averaged with weights A^2 (their information on B).
    """
    rows = np.atleast_2d(rirs)
    centres = np.arange(rows.shape[0]) * rows.shape[1] + np.atleast_1d(peak_indices).astype(np.int64)
    k = centres[:, None] + OFFSETS[None, :]
    samples = rows.reshape(-1)[k]
    x0 = OFFSETS[None, :].astype(np.float64)
    tau = np.zeros(centres.size)  # relative to the centre
    bandwidth = np.full(centres.size, PETERSON_BANDWIDTH)
    low, high = BANDWIDTH_GRID[0], BANDWIDTH_GRID[-1]
    for _ in range(BANDWIDTH_ITERATIONS):
        x = x0 - tau[:, None]
        g, slope = sinc_and_slope(x, bandwidth[:, None])
        gg = np.sum(g * g, axis=1)
        amplitude = np.sum(samples * g, axis=1) / gg
        residual = samples - amplitude[:, None] * g
        columns = np.stack([-amplitude[:, None] * slope, amplitude[:, None] * x * slope / bandwidth[:, None]], axis=1)
        columns -= (np.sum(columns * g[:, None, :], axis=2) / gg[:, None])[:, :, None] * g[:, None, :]
        normal = np.einsum("pik,pjk->pij", columns, columns) + 1e-12 * np.eye(2)
        step = np.linalg.solve(normal, np.einsum("pik,pk->pi", columns, residual)[..., None])[..., 0]
        tau = np.clip(tau + np.clip(step[:, 0], -MAX_STEP_SAMPLES, MAX_STEP_SAMPLES), -0.5, 0.5)
        bandwidth = np.clip(bandwidth + np.clip(step[:, 1], -0.1, 0.1), low, high)
    g, _ = sinc_and_slope(x0 - tau[:, None], bandwidth[:, None])
    weight = (np.sum(samples * g, axis=1) / np.sum(g * g, axis=1)) ** 2
    return float(np.sum(weight * bandwidth) / np.sum(weight))


def timing_information(bandwidth: float) -> float:
    """Fisher information on tau per unit amplitude and unit noise variance, averaged over
    the fractional delay: mean of sum_k g'(k - tau)^2 after projecting out the amplitude."""
    fractions = np.linspace(-0.5, 0.5, 21)[:, None]
    g, slope = sinc_and_slope(OFFSETS[None, :] - fractions, bandwidth)
    perp = slope - (np.sum(slope * g, axis=1) / np.sum(g * g, axis=1))[:, None] * g
    return float(np.mean(np.sum(perp * perp, axis=1)))
