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
BANDWIDTH_ITERATIONS = 4
GAUSS_NEWTON_ITERATIONS = 3
CLUSTER_ITERATIONS = 5
MAX_STEP_SAMPLES = 0.3
#: Starts this far from an integer may belong to the neighbouring support.
AMBIGUOUS_FRACTION = 0.3


def sinc_and_slope(x: NDArray[np.float64], bandwidth: float | NDArray[np.float64]):
    """sinc(B x) and its derivative with respect to x."""
    pu = np.pi * bandwidth * x
    pu = np.where(pu == 0.0, 1e-12, pu)  # sinc(0) = 1, slope 0, to 1e-24
    value = np.sin(pu) / pu
    return value, (np.pi * bandwidth) * ((np.cos(pu) - value) / pu)


def _fit_on_centres(rir, tau, centres, bandwidth):
    """Gauss-Newton for (A, tau) of every pulse on the 5 samples around its centre, tau kept
    within half a sample of the centre, A profiled out. Returns tau, A, residual sum."""
    k = centres[:, None] + OFFSETS[None, :]
    samples = rir[k]
    k = k.astype(np.float64)
    bandwidth = np.asarray(bandwidth, dtype=np.float64).reshape(-1, 1) if np.ndim(bandwidth) else bandwidth
    low, high = centres - 0.5, centres + 0.5
    tau = np.clip(tau, low, high)
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        g, slope = sinc_and_slope(k - tau[:, None], bandwidth)
        gg = (g * g).sum(axis=1)
        amplitude = (samples * g).sum(axis=1) / gg
        residual = samples - amplitude[:, None] * g
        # d(model)/d(tau) = -A g'; with A profiled out, project g out of it
        d_tau = slope * amplitude[:, None]
        d_tau -= ((d_tau * g).sum(axis=1) / gg)[:, None] * g
        step = -(d_tau * residual).sum(axis=1) / np.maximum((d_tau * d_tau).sum(axis=1), 1e-300)
        tau = np.clip(tau + np.clip(step, -MAX_STEP_SAMPLES, MAX_STEP_SAMPLES), low, high)
    g, _ = sinc_and_slope(k - tau[:, None], bandwidth)
    amplitude = (samples * g).sum(axis=1) / (g * g).sum(axis=1)
    residual = samples - amplitude[:, None] * g
    return tau, amplitude, (residual * residual).sum(axis=1)


def fit_isolated(rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth):
    """Least-squares (tau, A, cost) of pulses near `initial_tau` (samples), each on its own.

    A pulse is fitted on the 5 samples around round(tau). Where the start lies near a
    half-integer, the other support it could have is fitted too and the better kept: a
    truncated pulse leaves the sample just outside its support at zero, which tells them
    apart. Every centre must lie at least HALF_WIDTH + 1 samples inside the RIR.
    """
    centre = np.rint(initial_tau).astype(np.int64)
    doubtful = np.flatnonzero(np.abs(initial_tau - centre) > AMBIGUOUS_FRACTION)
    other = centre[doubtful] + np.where(initial_tau[doubtful] > centre[doubtful], 1, -1)
    if np.ndim(bandwidth):
        bandwidth = np.concatenate([bandwidth, np.asarray(bandwidth)[doubtful]])
    # both hypotheses of every doubtful pulse in one batch
    tau, amplitude, cost = _fit_on_centres(
        rir, np.concatenate([initial_tau, initial_tau[doubtful]]), np.concatenate([centre, other]), bandwidth
    )
    n = initial_tau.size
    better = cost[n:] < cost[doubtful]
    chosen = doubtful[better]
    tau[chosen], amplitude[chosen], cost[chosen] = tau[n:][better], amplitude[n:][better], cost[n:][better]
    return tau[:n], amplitude[:n], cost[:n]


def _fit_clusters(rir, clusters, tau, amplitude, bandwidth):
    """Joint Gauss-Newton on (A, tau) of each cluster of pulses whose supports overlap, all
    clusters at once (padded to the largest), started from the pulses' separate fits.
    Returns tau, A and each pulse's share of the residual (its energy on the pulse's support)."""
    n_clusters, size = len(clusters), max(len(c) for c in clusters)
    members = np.full((n_clusters, size), -1)
    for row, cluster in enumerate(clusters):
        members[row, : len(cluster)] = cluster
    real = members >= 0
    t = np.where(real, tau[members], 0.0)
    a = np.where(real, amplitude[members], 0.0)
    centre = np.rint(np.where(real, t, np.inf))
    first = np.min(centre, axis=1).astype(np.int64) - HALF_WIDTH
    last = np.max(np.where(real, centre, -np.inf), axis=1).astype(np.int64) + HALF_WIDTH
    k = first[:, None] + np.arange(int(np.max(last - first)) + 1)[None, :]  # (C, K)
    inside = k <= last[:, None]
    samples = np.where(inside, rir[np.minimum(k, rir.size - 1)], 0.0)
    kf = k.astype(np.float64)[:, None, :]
    pad = np.concatenate([~real, ~real], axis=1).astype(np.float64)  # pins the padding

    def pulses(t):
        support = (np.abs(kf - np.rint(t)[:, :, None]) <= HALF_WIDTH) & real[:, :, None] & inside[:, None, :]
        g, slope = sinc_and_slope(kf - t[:, :, None], bandwidth)
        return g * support, slope * support, support

    for _ in range(CLUSTER_ITERATIONS):
        g, slope, _ = pulses(t)
        residual = samples - np.einsum("cm,cmk->ck", a, g)
        jacobian = np.concatenate([g, -a[:, :, None] * slope], axis=1)  # (C, 2m, K)
        normal = np.einsum("cik,cjk->cij", jacobian, jacobian)
        diagonal = np.einsum("cii->ci", normal)
        normal[:, np.arange(2 * size), np.arange(2 * size)] = diagonal * (1.0 + 1e-6) + pad + 1e-300
        step = np.linalg.solve(normal, np.einsum("cik,ck->ci", jacobian, residual)[..., None])[..., 0]
        a = a + step[:, :size]
        t = t + np.clip(step[:, size:], -MAX_STEP_SAMPLES, MAX_STEP_SAMPLES)
    g, _, support = pulses(t)
    residual = samples - np.einsum("cm,cmk->ck", a, g)
    share = np.einsum("cmk,ck->cm", support.astype(np.float64), residual**2)
    tau, amplitude = tau.copy(), amplitude.copy()
    cost = np.zeros(tau.size)
    tau[members[real]], amplitude[members[real]], cost[members[real]] = t[real], a[real], share[real]
    return tau, amplitude, cost


def fit_pulses(
    rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares delays, amplitudes and residual energies of the pulses near the sorted
    `initial_tau` (samples): each alone, jointly where neighbours' supports may overlap.
    Every centre must lie HALF_WIDTH + 1 samples inside `rir`."""
    tau, amplitude, cost = fit_isolated(rir, initial_tau, bandwidth)
    if tau.size < 2:
        return tau, amplitude, cost
    close = np.diff(initial_tau) <= 2 * HALF_WIDTH + 1  # supports may share a sample
    if not np.any(close):
        return tau, amplitude, cost
    label = np.concatenate([[0], np.cumsum(~close)])  # runs of peaks joined by small gaps
    in_pair = np.concatenate([close, [False]]) | np.concatenate([[False], close])
    clusters = [np.flatnonzero(label == value) for value in np.unique(label[in_pair])]
    joint_tau, joint_amplitude, joint_cost = _fit_clusters(rir, clusters, tau, amplitude, bandwidth)
    joint = np.concatenate(clusters)
    tau[joint], amplitude[joint], cost[joint] = joint_tau[joint], joint_amplitude[joint], joint_cost[joint]
    return tau, amplitude, cost


def refit_with(
    rir: NDArray[np.float64],
    tau: NDArray[np.float64],
    amplitude: NDArray[np.float64],
    cost: NDArray[np.float64],
    new_tau: NDArray[np.float64],
    bandwidth: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Add the pulses starting at `new_tau` to a fit: only the new pulses and the fitted ones
    whose supports may overlap theirs (transitively) are fitted again."""
    start = np.concatenate([tau, new_tau])
    order = np.argsort(start)
    start = start[order]
    is_new = np.concatenate([np.zeros(tau.size, bool), np.ones(new_tau.size, bool)])[order]
    label = np.concatenate([[0], np.cumsum(np.diff(start) > 2 * HALF_WIDTH + 1)])
    touched = np.isin(label, label[is_new])
    all_tau = start.copy()
    all_amplitude = np.concatenate([amplitude, np.zeros(new_tau.size)])[order]
    all_cost = np.concatenate([cost, np.zeros(new_tau.size)])[order]
    all_tau[touched], all_amplitude[touched], all_cost[touched] = fit_pulses(rir, start[touched], bandwidth)
    return all_tau, all_amplitude, all_cost


def refit_without(
    rir: NDArray[np.float64],
    tau: NDArray[np.float64],
    amplitude: NDArray[np.float64],
    cost: NDArray[np.float64],
    keep: NDArray[np.bool_],
    bandwidth: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Drop the pulses not in `keep` (sorted `tau`) from a fit: only the pulses that shared a
    cluster with a dropped one are fitted again."""
    label = np.concatenate([[0], np.cumsum(np.diff(tau) > 2 * HALF_WIDTH + 1)])
    touched = np.isin(label, label[~keep])[keep]
    tau, amplitude, cost = tau[keep], amplitude[keep], cost[keep]
    if np.any(touched):
        tau[touched], amplitude[touched], cost[touched] = fit_pulses(rir, tau[touched], bandwidth)
    return tau, amplitude, cost


def render_pulses(length: int, tau: NDArray[np.float64], amplitude: NDArray[np.float64], bandwidth: float) -> NDArray[np.float64]:
    """The modelled RIR: every pulse A sinc(B (k - tau)) on its 5 samples, summed."""
    k = np.rint(tau).astype(np.int64)[:, None] + OFFSETS[None, :]
    g, _ = sinc_and_slope(k - tau[:, None], bandwidth)
    keep = (k >= 0) & (k < length)
    return np.bincount(k[keep], weights=(amplitude[:, None] * g)[keep], minlength=length).astype(np.float64, copy=False)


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
        bandwidth = np.clip(bandwidth + np.clip(step[:, 1], -0.2, 0.2), low, high)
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
