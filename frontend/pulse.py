"""The band-limited pulse an arrival leaves in a sampled RIR, and fitting it.

An arrival of amplitude A at fractional sample tau is modelled, as in thesis eq. 2.3, by
A sinc(B (k - tau)) on the samples k within +-2 of round(tau); Peterson's pulse has B = 3/5,
a full-band fractional-delay filter B = 1. Fitting that model by least squares removes the
bias a parabola has on such a peak. Arrivals closer than a pulse width are fitted jointly.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

HALF_WIDTH = 2
OFFSETS = np.arange(-HALF_WIDTH, HALF_WIDTH + 1)
PETERSON_BANDWIDTH = 0.6
BANDWIDTH_GRID = np.linspace(0.3, 1.0, 15)
BANDWIDTH_ITERATIONS = 4
GAUSS_NEWTON_ITERATIONS = 3
CLUSTER_ITERATIONS = 5
#: A joint fit stops early once no delay moves by more than this many samples in a step (its
#: timing spread is some 0.01 samples at best; on an order-6 room's fits the delays moved by
#: at most 5e-5 samples against a tolerance of 1e-6, and the fits took 12 % less).
CONVERGED_SAMPLES = 1e-4
MAX_STEP_SAMPLES = 0.3
#: Most pulses fitted jointly in one piece.
MAX_CLUSTER_PULSES = 4
#: Starts this far from an integer may belong to the neighbouring support.
AMBIGUOUS_FRACTION = 0.3


@njit(cache=True)
def sinc_at(x: float, bandwidth: float) -> tuple[float, float]:
    """sinc(B x) and its derivative with respect to x, at one point."""
    pu = np.pi * bandwidth * x
    if pu == 0.0:
        pu = 1e-12  # sinc(0) = 1, slope 0, to 1e-24
    value = np.sin(pu) / pu
    return value, np.pi * bandwidth * ((np.cos(pu) - value) / pu)


@njit(cache=True)
def sinc_rows(x_first, low, high, nearest, bandwidth, values, slopes, row):
    """`sinc_at` at x_first + j for j in low .. high - 1 into values[row, j] and slopes[row, j]:
    taken at j = `nearest` (the sample nearest the pulse's centre, within half a sample of
    it) by `sinc_at`, and from there by turning its sine and cosine by pi B a sample (a
    rounding unit or two a turn, where |x| > 1/2 and the sinc is no longer near its top)."""
    step = np.pi * bandwidth
    values[row, nearest], slopes[row, nearest] = sinc_at(x_first + nearest, bandwidth)
    phase = step * (x_first + nearest)
    if phase == 0.0:
        phase = 1e-12  # as sinc_at
    turn_cos, turn_sin = np.cos(step), np.sin(step)
    start_sine, start_cosine = np.sin(phase), np.cos(phase)
    sine, cosine = start_sine, start_cosine
    for j in range(nearest + 1, high):
        sine, cosine = sine * turn_cos + cosine * turn_sin, cosine * turn_cos - sine * turn_sin
        phase = step * (x_first + j)
        values[row, j] = sine / phase
        slopes[row, j] = step * ((cosine - values[row, j]) / phase)
    sine, cosine = start_sine, start_cosine
    for j in range(nearest - 1, low - 1, -1):
        sine, cosine = sine * turn_cos - cosine * turn_sin, cosine * turn_cos + sine * turn_sin
        phase = step * (x_first + j)
        values[row, j] = sine / phase
        slopes[row, j] = step * ((cosine - values[row, j]) / phase)


@njit(cache=True)
def _sinc_flat(x, bandwidth):
    value, slope = np.empty_like(x), np.empty_like(x)
    for i in range(x.size):
        value[i], slope[i] = sinc_at(x[i], bandwidth[i])
    return value, slope


def sinc_and_slope(x: ArrayLike, bandwidth: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """sinc(B x) and its derivative with respect to x, broadcast over `x` and `bandwidth`."""
    xs, bs = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(bandwidth, dtype=np.float64))
    value, slope = _sinc_flat(np.ascontiguousarray(xs).reshape(-1), np.ascontiguousarray(bs).reshape(-1))
    return value.reshape(xs.shape), slope.reshape(xs.shape)


@njit(cache=True)
def _fit_one(rir, start, centre, bandwidth):
    """Gauss-Newton for (A, tau) of one pulse on the 5 samples around `centre`, tau kept
    within half a sample of it, A profiled out. Returns tau, A and the residual energy.
    (Scalar loops throughout: they compile in a fraction of the time array expressions take.)"""
    width = 2 * HALF_WIDTH + 1
    values, slopes = np.empty((1, width)), np.empty((1, width))
    g, slope = values[0], slopes[0]
    first = centre - HALF_WIDTH
    low, high = centre - 0.5, centre + 0.5
    t = min(max(start, low), high)
    amplitude = 0.0
    for iteration in range(GAUSS_NEWTON_ITERATIONS + 1):
        sinc_rows(first - t, 0, width, min(max(int(np.rint(t)) - first, 0), width - 1), bandwidth, values, slopes, 0)
        gg, gs = 0.0, 0.0
        for j in range(width):
            gg += g[j] * g[j]
            gs += g[j] * rir[first + j]
        amplitude = gs / gg
        if iteration == GAUSS_NEWTON_ITERATIONS:
            break
        # d(model)/d(tau) = -A g'; with A profiled out, project g out of it
        dg = 0.0
        for j in range(width):
            dg += amplitude * slope[j] * g[j]
        numerator, denominator = 0.0, 0.0
        for j in range(width):
            d_tau = amplitude * slope[j] - dg / gg * g[j]
            numerator += d_tau * (rir[first + j] - amplitude * g[j])
            denominator += d_tau * d_tau
        step = -numerator / max(denominator, 1e-300)
        t = min(max(t + min(max(step, -MAX_STEP_SAMPLES), MAX_STEP_SAMPLES), low), high)
    cost = 0.0
    for j in range(width):
        cost += (rir[first + j] - amplitude * g[j]) ** 2
    return t, amplitude, cost


@njit(cache=True)
def _fit_isolated_kernel(rir, initial_tau, bandwidth):
    n = initial_tau.size
    tau, amplitude, cost = np.empty(n), np.empty(n), np.empty(n)
    for p in range(n):
        centre = int(np.rint(initial_tau[p]))
        tau[p], amplitude[p], cost[p] = _fit_one(rir, initial_tau[p], centre, bandwidth[p])
        if abs(initial_tau[p] - centre) > AMBIGUOUS_FRACTION:
            other = centre + (1 if initial_tau[p] > centre else -1)
            t, a, c = _fit_one(rir, initial_tau[p], other, bandwidth[p])
            # a fit held at its support's edge is no least-squares fit there (see EDGE_SAMPLES):
            # of the two, the one within its support, else the lesser residual
            here, there = _at_edge(tau[p], centre), _at_edge(t, other)
            if (c < cost[p] and here == there) or (here and not there):
                tau[p], amplitude[p], cost[p] = t, a, c
    return tau, amplitude, cost


#: A fit whose delay ends this near the half sample it is held within wanted to leave its
#: support: it is no least-squares fit there, whatever its residual.
EDGE_SAMPLES = 1e-3


@njit(cache=True)
def _at_edge(t, centre):
    """Whether a delay `t` fitted within half a sample of `centre` ended at that edge."""
    return abs(t - centre) >= 0.5 - EDGE_SAMPLES


def fit_isolated(rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth):
    """Least-squares (tau, A, cost) of pulses near `initial_tau` (samples), each on its own.

    A pulse is fitted on the 5 samples around round(tau). Where the start lies near a
    half-integer, the other support it could have is fitted too and the better kept: a
    truncated pulse leaves the sample just outside its support at zero, which tells them
    apart. A fit whose delay ended at its support's half-sample edge is the worse, whatever
    its residual, unless both did (through an equalized chain the model's small misfit made
    such a fit the lesser residual often enough to leave echoes up to 0.14 samples off, no
    noise: tests/frontend/test_sidelobes.py). Every centre must lie at least HALF_WIDTH + 1
    samples inside the RIR.
    """
    start = np.asarray(initial_tau, dtype=np.float64)
    # a copy: writable and contiguous whatever was given, so that one compiled kernel serves
    per_pulse = np.array(np.broadcast_to(np.asarray(bandwidth, dtype=np.float64), start.shape))
    return _fit_isolated_kernel(rir, start, per_pulse)


@njit(cache=True)
def _cluster_pulses(first, size, t, centres, bandwidth, g, slope, support):
    """Each pulse of a cluster on the cluster's samples first .. first + size - 1: its values,
    slopes and support (the 5 samples around its centre) into (m, size) arrays."""
    for i in range(t.size):
        low = min(max(int(centres[i]) - HALF_WIDTH - first, 0), size)
        high = max(min(int(centres[i]) + HALF_WIDTH + 1 - first, size), low)
        for j in range(size):
            g[i, j], slope[i, j] = 0.0, 0.0
            support[i, j] = 1.0 if low <= j < high else 0.0
        if high > low:
            nearest = min(max(int(np.rint(t[i])) - first, low), high - 1)
            sinc_rows(first - t[i], low, high, nearest, bandwidth, g, slope, i)


@njit(cache=True)
def _solve_in_place(a, b):
    """b := a^-1 b for a small square `a` (overwritten), Gaussian elimination with partial
    pivoting (a LAPACK call costs more than the solve at this size)."""
    n = b.size
    for k in range(n):
        pivot = k
        for i in range(k + 1, n):
            if abs(a[i, k]) > abs(a[pivot, k]):
                pivot = i
        if pivot != k:
            for j in range(n):
                a[k, j], a[pivot, j] = a[pivot, j], a[k, j]
            b[k], b[pivot] = b[pivot], b[k]
        for i in range(k + 1, n):
            factor = a[i, k] / a[k, k]
            for j in range(k, n):
                a[i, j] -= factor * a[k, j]
            b[i] -= factor * b[k]
    for k in range(n - 1, -1, -1):
        for j in range(k + 1, n):
            b[k] -= a[k, j] * b[j]
        b[k] /= a[k, k]


@njit(cache=True)
def _joint_fit(rir, t, a, centres, bandwidth, first, size, pinned):
    """Joint Gauss-Newton on (A, tau) of a cluster's pulses (t, a updated in place; at most
    CLUSTER_ITERATIONS steps, fewer once no delay moves CONVERGED_SAMPLES), each on the 5
    samples around its centre: round(tau) as it moves, or, `pinned`, the given centres, tau
    kept within half a sample of them. Returns the residual energy over the cluster's
    samples, each pulse's share of it (on its own support), and whether a centre ever moved
    from the one given (if not, the fit is the pinned one)."""
    m = t.size
    moved = False
    g, slope, support = np.empty((m, size)), np.empty((m, size)), np.empty((m, size))
    jacobian, residual = np.empty((2 * m, size)), np.empty(size)
    normal, step = np.empty((2 * m, 2 * m)), np.empty(2 * m)
    low, high = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    converged = False
    for iteration in range(CLUSTER_ITERATIONS + 1):
        if not pinned:
            for i in range(m):
                moved = moved or centres[i] != np.rint(t[i])
                centres[i] = np.rint(t[i])
        _cluster_pulses(first, size, t, centres, bandwidth, g, slope, support)
        # each pulse lives on its support alone: sums run over supports and their overlaps
        for i in range(m):
            low[i] = max(int(centres[i]) - HALF_WIDTH - first, 0)
            high[i] = min(int(centres[i]) + HALF_WIDTH - first, size - 1) + 1
        for j in range(size):
            residual[j] = rir[first + j]
        for i in range(m):
            for j in range(low[i], high[i]):
                residual[j] -= a[i] * g[i, j]
        if iteration == CLUSTER_ITERATIONS or converged:
            break
        for i in range(m):
            for j in range(size):
                jacobian[i, j], jacobian[m + i, j] = g[i, j], -a[i] * slope[i, j]
        for r in range(2 * m):
            i = r % m
            step[r] = 0.0
            for j in range(low[i], high[i]):
                step[r] += jacobian[r, j] * residual[j]
            for q in range(r, 2 * m):  # symmetric: the lower triangle is the same sums
                k = q % m
                total = 0.0
                for j in range(max(low[i], low[k]), min(high[i], high[k])):
                    total += jacobian[r, j] * jacobian[q, j]
                normal[r, q] = normal[q, r] = total
            normal[r, r] = normal[r, r] * (1.0 + 1e-6) + 1e-300
        _solve_in_place(normal, step)
        converged = True
        for i in range(m):
            a[i] += step[i]
            before = t[i]
            t[i] += min(max(step[m + i], -MAX_STEP_SAMPLES), MAX_STEP_SAMPLES)
            if pinned:
                t[i] = min(max(t[i], centres[i] - 0.5), centres[i] + 0.5)
            converged = converged and abs(t[i] - before) <= CONVERGED_SAMPLES
    share, energy = np.zeros(m), 0.0
    for j in range(size):
        energy += residual[j] * residual[j]
        for i in range(m):
            share[i] += support[i, j] * residual[j] * residual[j]
    return energy, share, moved


@njit(cache=True)
def _held_at_edge(t, centres):
    """Whether a fit held within half a sample of its `centres` left a delay at that edge."""
    for i in range(t.size):
        if _at_edge(t[i], centres[i]):
            return True
    return False


@njit(cache=True)
def _fit_cluster(rir, t, a, bandwidth):
    """Joint fit of a cluster of pulses whose supports overlap, from their separate fits
    (t, a; updated in place). A truncated pulse leaves the sample just outside its support at
    zero, so a pulse near a half-integer may belong to either support, and the fit has local
    minima: the cluster is fitted with each support following its delay, and with the supports
    the separate fits chose held; from the better, each pulse that ends near a half-integer is
    tried on its other support. The least residual wins. Returns each pulse's share of it."""
    m = t.size
    start_t, start_a = t.copy(), a.copy()
    centres = np.empty(m)
    for i in range(m):
        centres[i] = np.rint(t[i])
    first = int(np.min(centres)) - HALF_WIDTH - 1  # a sample to spare each side: a support may move out
    size = int(np.max(centres)) + HALF_WIDTH + 1 - first + 1
    held_centres = centres.copy()
    energy, share, moved = _joint_fit(rir, t, a, centres, bandwidth, first, size, False)
    if moved:  # else the held fit is this one
        held_t, held_a = start_t.copy(), start_a.copy()
        held_energy, held_share, _ = _joint_fit(rir, held_t, held_a, held_centres, bandwidth, first, size, True)
        if held_energy < energy and not _held_at_edge(held_t, held_centres):
            energy, share, centres = held_energy, held_share, held_centres
            t[:], a[:] = held_t, held_a
    for i in range(m):
        if abs(t[i] - centres[i]) <= AMBIGUOUS_FRACTION:
            continue
        other = centres.copy()
        other[i] = centres[i] + (1.0 if t[i] > centres[i] else -1.0)
        trial_t, trial_a = t.copy(), a.copy()
        trial_t[i] = min(max(start_t[i], other[i] - 0.5), other[i] + 0.5)
        trial_a[i] = start_a[i]
        trial_energy, trial_share, _ = _joint_fit(rir, trial_t, trial_a, other, bandwidth, first, size, True)
        if trial_energy < energy and not _held_at_edge(trial_t, other):
            energy, share, centres = trial_energy, trial_share, other
            t[:], a[:] = trial_t, trial_a
    return share


@njit(cache=True)
def _fit_runs(rir, initial_tau, tau, amplitude, cost, bandwidth):
    """Each run of pulses whose starts lie within a pulse width of the next (their supports
    may share a sample) fitted jointly, in place. A run of more than MAX_CLUSTER_PULSES (a
    reverberant room's dense tail, where the joint fit's cost grows as the cube of the run)
    is fitted in consecutive pieces of at most that many."""
    n, begin = initial_tau.size, 0
    for end in range(1, n + 1):
        if end < n and initial_tau[end] - initial_tau[end - 1] <= 2 * HALF_WIDTH + 1 and end - begin < MAX_CLUSTER_PULSES:
            continue
        if end - begin >= 2:
            t, a = tau[begin:end].copy(), amplitude[begin:end].copy()
            share = _fit_cluster(rir, t, a, bandwidth)
            for i in range(end - begin):
                tau[begin + i], amplitude[begin + i], cost[begin + i] = t[i], a[i], share[i]
        begin = end


def fit_pulses(
    rir: NDArray[np.float64], initial_tau: NDArray[np.float64], bandwidth: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares delays, amplitudes and residual energies of the pulses near the sorted
    `initial_tau` (samples): each alone, jointly where neighbours' supports may overlap.
    Every centre must lie HALF_WIDTH + 1 samples inside `rir`."""
    tau, amplitude, cost = fit_isolated(rir, initial_tau, bandwidth)
    _fit_runs(rir, np.asarray(initial_tau, dtype=np.float64), tau, amplitude, cost, float(bandwidth))
    return tau, amplitude, cost


#: A refit after pulses are added or dropped fits again the pulses starting within this many
#: samples of them (their supports' neighbours' neighbours), the others taken out of the signal.
REFIT_REACH = 2 * (2 * HALF_WIDTH + 1)


@njit(cache=True)
def _less_pulses(signal, tau, amplitude, bandwidth):
    """`signal` less each pulse on its support (the 5 samples around round(tau))."""
    out = signal.copy()
    values, slopes = np.empty((1, 2 * HALF_WIDTH + 1)), np.empty((1, 2 * HALF_WIDTH + 1))
    for p in range(tau.size):
        centre = int(np.rint(tau[p]))
        first = centre - HALF_WIDTH
        low, high = max(-first, 0), min(out.size - first, 2 * HALF_WIDTH + 1)
        if high <= low:
            continue
        sinc_rows(first - tau[p], low, high, min(max(HALF_WIDTH, low), high - 1), bandwidth, values, slopes, 0)
        for j in range(low, high):
            out[first + j] -= amplitude[p] * values[0, j]
    return out


def within_reach(tau: NDArray[np.float64], changed: NDArray[np.float64], reach: float = REFIT_REACH) -> NDArray[np.bool_]:
    """Which of `tau` lie within `reach` samples of one of `changed` (by a sorted search)."""
    if changed.size == 0:
        return np.zeros(tau.size, dtype=bool)
    changed = np.sort(changed)
    at = np.clip(np.searchsorted(changed, tau), 1, changed.size) - 1
    gap = np.minimum(np.abs(tau - changed[at]), np.abs(tau - changed[np.minimum(at + 1, changed.size - 1)]))
    return gap <= reach


def _refit_near(rir, tau, amplitude, cost, touched, bandwidth):
    """The `touched` pulses of a fit fitted again, on the signal less every other pulse."""
    others = ~touched
    background = _less_pulses(rir, tau[others], amplitude[others], float(bandwidth))
    tau, amplitude, cost = tau.copy(), amplitude.copy(), cost.copy()
    tau[touched], amplitude[touched], cost[touched] = fit_pulses(background, tau[touched], bandwidth)
    return tau, amplitude, cost


def refit_with(
    rir: NDArray[np.float64],
    tau: NDArray[np.float64],
    amplitude: NDArray[np.float64],
    cost: NDArray[np.float64],
    new_tau: NDArray[np.float64],
    bandwidth: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Add the pulses starting at `new_tau` to a fit: only they and the fitted pulses within
    REFIT_REACH samples of them are fitted again, the rest taken out of the signal (in a
    reverberant tail the supports chain from one echo to the next over the whole response)."""
    start = np.concatenate([tau, new_tau])
    order = np.argsort(start)
    start = start[order]
    all_amplitude = np.concatenate([amplitude, np.zeros(new_tau.size)])[order]
    all_cost = np.concatenate([cost, np.zeros(new_tau.size)])[order]
    return _refit_near(rir, start, all_amplitude, all_cost, within_reach(start, np.asarray(new_tau, dtype=np.float64)), bandwidth)


def refit_without(
    rir: NDArray[np.float64],
    tau: NDArray[np.float64],
    amplitude: NDArray[np.float64],
    cost: NDArray[np.float64],
    keep: NDArray[np.bool_],
    bandwidth: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Drop the pulses not in `keep` (sorted `tau`) from a fit: only the pulses within
    REFIT_REACH samples of a dropped one are fitted again, the rest taken out of the signal."""
    touched = within_reach(tau[keep], tau[~keep])
    tau, amplitude, cost = tau[keep], amplitude[keep], cost[keep]
    if not np.any(touched):
        return tau, amplitude, cost
    return _refit_near(rir, tau, amplitude, cost, touched, bandwidth)


#: Gauss-Newton iterations of the fit of two merged pulses.
MERGED_ITERATIONS = 8


def fit_merged_pulses(
    rirs: NDArray[np.float64], rows: NDArray[np.int64], expected_tau: NDArray[np.float64], tau_sigmas: NDArray[np.float64],
    expected_amplitudes: NDArray[np.float64], amplitude_sigmas: NDArray[np.float64], noise: NDArray[np.float64],
    bandwidth: float, merged_tau: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
           NDArray[np.int64]]:
    """P pairs of pulses A_i sinc(B (k - tau_i)), each fitted to its row of `rirs` (M, N) where
    one pulse was fitted at `merged_tau` (P,), each pulse drawn towards where it is expected
    (`expected_tau` +- `tau_sigmas`, `expected_amplitudes` +- `amplitude_sigmas`, all (P, 2)):
    Gauss-Newton on the residual of the samples from HALF_WIDTH before the earlier to
    HALF_WIDTH after the later expected pulse, in units of `noise` (P,), and on those priors;
    started from the expected delays and from each with the other mirrored about `merged_tau`
    (one pulse fitted to two lies between them, nearer the stronger), the best fit kept.

    Returns the delays, their standard deviations and the amplitudes (P, 2), the samples'
    chi-square and the priors' (P,), and how many samples were fitted (P,; 0 where they run off
    the response: chi-squares inf)."""
    return _fit_merged_pairs(
        np.ascontiguousarray(rirs, dtype=np.float64), np.ascontiguousarray(rows, dtype=np.int64),
        np.ascontiguousarray(expected_tau, dtype=np.float64), np.ascontiguousarray(tau_sigmas, dtype=np.float64),
        np.ascontiguousarray(expected_amplitudes, dtype=np.float64), np.ascontiguousarray(amplitude_sigmas, dtype=np.float64),
        np.ascontiguousarray(noise, dtype=np.float64), float(bandwidth), np.ascontiguousarray(merged_tau, dtype=np.float64),
    )


@njit(cache=True)
def _fit_merged_pairs(rirs, rows, expected_tau, tau_sigmas, expected_amplitudes, amplitude_sigmas, noise, bandwidth, merged_tau):
    n_pairs = rows.size
    tau, sigma, amplitude = expected_tau.copy(), np.full((n_pairs, 2), np.inf), np.zeros((n_pairs, 2))
    data, priors, counts = np.full(n_pairs, np.inf), np.full(n_pairs, np.inf), np.zeros(n_pairs, dtype=np.int64)
    starts, prior, prior_sigma = np.empty((3, 2)), np.empty(4), np.empty(4)
    for p in range(n_pairs):
        first = int(np.rint(min(expected_tau[p, 0], expected_tau[p, 1]))) - HALF_WIDTH
        last = int(np.rint(max(expected_tau[p, 0], expected_tau[p, 1]))) + HALF_WIDTH
        if first < 0 or last >= rirs.shape[1]:
            continue
        for i in range(2):
            prior[i], prior[2 + i] = expected_tau[p, i], expected_amplitudes[p, i]
            prior_sigma[i], prior_sigma[2 + i] = tau_sigmas[p, i], amplitude_sigmas[p, i]
            starts[0, i] = expected_tau[p, i]
        starts[1, 0], starts[1, 1] = 2.0 * merged_tau[p] - expected_tau[p, 1], expected_tau[p, 1]
        starts[2, 0], starts[2, 1] = expected_tau[p, 0], 2.0 * merged_tau[p] - expected_tau[p, 0]
        best, best_sigma, best_fit = _fit_merged(rirs[rows[p], first : last + 1], float(first), starts, prior, prior_sigma,
                                                 noise[p], bandwidth)
        tau[p, 0], tau[p, 1], sigma[p, 0], sigma[p, 1] = best[0], best[1], best_sigma[0], best_sigma[1]
        amplitude[p, 0], amplitude[p, 1] = best[2], best[3]
        data[p], priors[p], counts[p] = best_fit[0], best_fit[1], last - first + 1
    return tau, sigma, amplitude, data, priors, counts


@njit(cache=True)
def _fit_merged(samples, first, starts, prior, prior_sigma, noise, bandwidth):
    """`fit_merged_pulses` for one pair: from each row of `starts` (the two delays; the
    amplitudes start at their priors), the fit of least total chi-square: its delays and
    amplitudes, the delays' standard deviations, and its samples' and priors' chi-squares."""
    n = samples.size
    best, best_sigma, best_fit, best_total = prior.copy(), np.full(2, np.inf), np.full(2, np.inf), np.inf
    information, gradient, inverse = np.zeros((4, 4)), np.zeros(4), np.zeros((4, 4))
    row, lower, scratch = np.zeros(4), np.zeros((4, 4)), np.zeros(4)
    values, slopes = np.empty((2, n)), np.empty((2, n))
    for s in range(starts.shape[0]):
        if _started_before(starts, s):
            continue  # (two mirrored starts coincide where the pulses are expected either side of the merged one)
        parameters = prior.copy()
        parameters[0], parameters[1] = starts[s, 0], starts[s, 1]
        data, priors = 0.0, 0.0
        for iteration in range(MERGED_ITERATIONS + 1):
            information[:, :] = 0.0
            gradient[:] = 0.0
            data, priors = 0.0, 0.0
            for i in range(2):
                nearest = min(max(int(np.rint(parameters[i] - first)), 0), n - 1)
                sinc_rows(first - parameters[i], 0, n, nearest, bandwidth, values, slopes, i)
            for j in range(n):
                g0, s0 = values[0, j], slopes[0, j]
                g1, s1 = values[1, j], slopes[1, j]
                residual = (samples[j] - parameters[2] * g0 - parameters[3] * g1) / noise
                # d(residual)/d(tau_i) = A_i g'(k - tau_i) / noise; d(residual)/d(A_i) = -g_i / noise
                row[0], row[1], row[2], row[3] = parameters[2] * s0 / noise, parameters[3] * s1 / noise, -g0 / noise, -g1 / noise
                data += residual * residual
                for a in range(4):
                    gradient[a] += row[a] * residual
                    for b in range(4):
                        information[a, b] += row[a] * row[b]
            for a in range(4):
                residual = (parameters[a] - prior[a]) / prior_sigma[a]
                priors += residual * residual
                gradient[a] += residual / prior_sigma[a]
                information[a, a] += 1.0 / prior_sigma[a] ** 2
            _invert_spd(information, inverse, lower, scratch)
            if iteration == MERGED_ITERATIONS:
                break
            for a in range(4):
                step = 0.0
                for b in range(4):
                    step -= inverse[a, b] * gradient[b]
                if a < 2:
                    step = min(max(step, -MAX_STEP_SAMPLES), MAX_STEP_SAMPLES)
                parameters[a] += step
        if data + priors < best_total:
            best_total = data + priors
            best[:] = parameters
            best_sigma[0], best_sigma[1] = np.sqrt(max(inverse[0, 0], 0.0)), np.sqrt(max(inverse[1, 1], 0.0))
            best_fit[0], best_fit[1] = data, priors
    return best, best_sigma, best_fit


#: Two starts of a merged pair's fit this close (samples) are one.
SAME_START_SAMPLES = 1e-9


@njit(cache=True)
def _started_before(starts, s):
    """Whether row s of `starts` is one of the earlier rows, to SAME_START_SAMPLES."""
    for earlier in range(s):
        if abs(starts[earlier, 0] - starts[s, 0]) <= SAME_START_SAMPLES and abs(starts[earlier, 1] - starts[s, 1]) <= SAME_START_SAMPLES:
            return True
    return False


@njit(cache=True)
def _invert_spd(m, inverse, lower, y):
    """`inverse` := the inverse of the small symmetric positive definite matrix `m` (Cholesky),
    `lower` and `y` (as large as `m` and a row of it) the scratch space."""
    size = m.shape[0]
    lower[:, :] = 0.0
    for i in range(size):
        for j in range(i + 1):
            total = m[i, j]
            for p in range(j):
                total -= lower[i, p] * lower[j, p]
            lower[i, j] = np.sqrt(max(total, 1e-300)) if i == j else total / lower[j, j]
    for column in range(size):  # solve L L^T x = e_column
        for i in range(size):
            total = 1.0 if i == column else 0.0
            for p in range(i):
                total -= lower[i, p] * y[p]
            y[i] = total / lower[i, i]
        for i in range(size - 1, -1, -1):
            total = y[i]
            for p in range(i + 1, size):
                total -= lower[p, i] * inverse[p, column]
            inverse[i, column] = total / lower[i, i]


def estimate_bandwidth(rirs: NDArray[np.float64], peak_indices: NDArray[np.int64]) -> float:
    """Pulse bandwidth B (fraction of Nyquist) shared by isolated strong peaks, one per row of
    `rirs` at `peak_indices` (their maximum samples).

    Gauss-Newton on (tau, B) of each peak with A profiled out, on the 5 samples around its
    maximum; the peaks' estimates are averaged with weights A^2 (their information on B).
    """
    rows = np.atleast_2d(np.asarray(rirs, dtype=np.float64))
    centres = np.arange(rows.shape[0]) * rows.shape[1] + np.atleast_1d(peak_indices).astype(np.int64)
    samples = np.ascontiguousarray(rows.reshape(-1)[centres[:, None] + OFFSETS[None, :]])
    bandwidth, weight = _fit_bandwidths(samples)
    return float(np.sum(weight * bandwidth) / np.sum(weight))


@njit(cache=True)
def _fit_bandwidths(samples):
    """(B, A^2) of the pulse on each row of `samples` (5 samples around a maximum)."""
    n, width = samples.shape
    bandwidths, weights = np.empty(n), np.empty(n)
    g, slope = np.empty(width), np.empty(width)
    low, high = BANDWIDTH_GRID[0], BANDWIDTH_GRID[-1]
    for p in range(n):
        tau, b = 0.0, PETERSON_BANDWIDTH  # tau relative to the centre
        for iteration in range(BANDWIDTH_ITERATIONS + 1):
            gg, gs = 0.0, 0.0
            for j in range(width):
                g[j], slope[j] = sinc_at(j - HALF_WIDTH - tau, b)
                gg += g[j] * g[j]
                gs += g[j] * samples[p, j]
            amplitude = gs / gg
            if iteration == BANDWIDTH_ITERATIONS:
                break
            # columns d(model)/d(tau) and d(model)/dB, g projected out of both (A profiled out)
            c0g, c1g = 0.0, 0.0
            for j in range(width):
                c0g += -amplitude * slope[j] * g[j]
                c1g += amplitude * (j - HALF_WIDTH - tau) * slope[j] / b * g[j]
            n00, n01, n11, r0, r1 = 1e-12, 0.0, 1e-12, 0.0, 0.0
            for j in range(width):
                c0 = -amplitude * slope[j] - c0g / gg * g[j]
                c1 = amplitude * (j - HALF_WIDTH - tau) * slope[j] / b - c1g / gg * g[j]
                residual = samples[p, j] - amplitude * g[j]
                n00, n01, n11 = n00 + c0 * c0, n01 + c0 * c1, n11 + c1 * c1
                r0, r1 = r0 + c0 * residual, r1 + c1 * residual
            determinant = n00 * n11 - n01 * n01
            step_tau, step_b = (n11 * r0 - n01 * r1) / determinant, (n00 * r1 - n01 * r0) / determinant
            tau = min(max(tau + min(max(step_tau, -MAX_STEP_SAMPLES), MAX_STEP_SAMPLES), -0.5), 0.5)
            b = min(max(b + min(max(step_b, -0.2), 0.2), low), high)
        bandwidths[p], weights[p] = b, amplitude * amplitude
    return bandwidths, weights


#: The model's support is 5 samples: a neighbour closer than NEIGHBOUR_WIDTHS pulse widths
#: (1 / B samples) leaves its unmodelled tail on a pulse's support and its own fit pulls on the
#: pulse's, which biases both delays. Measured on pairs of windowed sinc pulses (no noise,
#: B = 1 and B = 0.33, the neighbour 0.2 to 5 times as strong; tests/frontend/test_peaks.py):
#: RMS 0.03 to 0.05 pulse widths per unit of the neighbour's relative amplitude 1.5 to 2.5
#: widths apart, which NEIGHBOUR_ERROR rounds up, the ratio counted to NEIGHBOUR_RATIO_CAP
#: (a stronger one bends it little more); further out about a hundredth of a width per unit,
#: at or below the noise at 30 dB, and not counted.
NEIGHBOUR_WIDTHS = 3.0
NEIGHBOUR_ERROR = 0.05
NEIGHBOUR_RATIO_CAP = 2.0


def neighbour_timing_error(delays: NDArray[np.float64], amplitudes: NDArray[np.float64], bandwidth: float,
                           error: float = NEIGHBOUR_ERROR) -> NDArray[np.float64]:
    """The timing error (samples, a standard deviation) the truncated pulse model leaves on each
    of one channel's fitted pulses (sorted `delays`, samples) from its near neighbours: the
    root sum of squares of `error` / B x their relative amplitudes (`error` pulse widths per
    unit; 0 for a pulse that is the model, Peterson's); zero where no neighbour is within
    NEIGHBOUR_WIDTHS pulse widths."""
    t, a = np.asarray(delays, dtype=np.float64), np.maximum(np.abs(np.asarray(amplitudes, dtype=np.float64)), 1e-300)
    reach = NEIGHBOUR_WIDTHS / bandwidth
    squares = np.zeros(t.size)
    for lag in range(1, t.size):  # the pulses `lag` places apart, while any lie within reach
        near = t[lag:] - t[:-lag] <= reach
        if not np.any(near):
            break
        later, earlier = np.flatnonzero(near) + lag, np.flatnonzero(near)
        squares[earlier] += _counted_ratio(a[later], a[earlier]) ** 2
        squares[later] += _counted_ratio(a[earlier], a[later]) ** 2
    return error / bandwidth * np.sqrt(squares)


def pair_timing_error(amplitudes: NDArray[np.float64], bandwidth: float, error: float = NEIGHBOUR_ERROR) -> NDArray[np.float64]:
    """`neighbour_timing_error` of each pulse of pairs (P, 2 amplitudes) fitted on each other's
    support, each pulse's only neighbour the other, (P, 2) samples."""
    a = np.maximum(np.abs(np.asarray(amplitudes, dtype=np.float64)), 1e-300)
    return error / bandwidth * _counted_ratio(a[:, ::-1], a)


def _counted_ratio(neighbour: NDArray[np.float64], own: NDArray[np.float64]) -> NDArray[np.float64]:
    """A neighbour's amplitude relative to the pulse's, counted to NEIGHBOUR_RATIO_CAP."""
    return np.minimum(neighbour / own, NEIGHBOUR_RATIO_CAP)


def timing_information(bandwidth: float) -> float:
    """Fisher information on tau per unit amplitude and unit noise variance, averaged over
    the fractional delay: mean of sum_k g'(k - tau)^2 after projecting out the amplitude."""
    return _timing_information(float(bandwidth))


@njit(cache=True)
def _timing_information(bandwidth):
    fractions, width = 21, 2 * HALF_WIDTH + 1
    g, slope = np.empty(width), np.empty(width)
    total = 0.0
    for f in range(fractions):
        fraction = -0.5 + f / (fractions - 1)
        gg, gs = 0.0, 0.0
        for j in range(width):
            g[j], slope[j] = sinc_at(j - HALF_WIDTH - fraction, bandwidth)
            gg, gs = gg + g[j] * g[j], gs + g[j] * slope[j]
        for j in range(width):
            total += (slope[j] - gs / gg * g[j]) ** 2
    return total / fractions
