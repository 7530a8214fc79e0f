"""Grouping echo peaks across the four channels: one group per virtual source (thesis 3.2.1).

`group_lockstep` is the thesis's search (appendix A.3, find_peak_group): walk the channels in
lockstep; at the first peak in any channel take every channel's next peak; keep the four if
they lie within the window, else drop the earliest and go on. It assumes no two echoes share
a window.

`group_consistent` drops that assumption. For every peak of the first channel it tries each
combination of peaks in the other channels that the array's geometry allows (no two arrivals
further apart than the microphones are), locates the virtual source of each, and keeps the
combinations whose range residual is consistent with the timing noise. Peaks are then handed
out best fit first (the ranges' residual and the amplitudes' spread together), each once, so
two echoes in one window are resolved into two groups when the data allow it and otherwise
dropped, never merged into one wrong wall. Last, a peak
about twice as strong as the rest of a consistent group may serve a second group: two echoes
of equal path in that channel (the floor and ceiling seen from half-height, for instance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit
from numpy.typing import NDArray

from frontend.localization import Located, linear_inconsistency, locate

#: Thesis appendix A.3: the grouping window (array_thresh) and the search's end
#: (finish_thresh, 6 m of path at 44.1 kHz and 343 m/s), in samples.
THESIS_WINDOW_SAMPLES = 25
THESIS_LIMIT_SAMPLES = 771
#: Largest number of candidates per channel considered for one anchor peak.
MAX_CANDIDATES = 6
#: Chi-square gate of a group's range residual (1 degree of freedom for 4 microphones).
CHI2_GATE = 16.0
#: Combinations whose first-order chi-square exceeds the gate this many times are not
#: located (over some 70 000 combinations in reverberant rooms, it was at most 4.4 times the
#: located chi-square where that passed the gate).
LINEAR_GATE_FACTOR = 4.0
#: A peak at least this many times its group's other peaks may hold two merged echoes.
MERGED_AMPLITUDE_RATIO = 1.6
#: Most echoes one peak may hold.
MAX_MERGED = 3
#: Timing spread (samples) given to a peak that holds two merged echoes.
MERGED_SIGMA_SAMPLES = 0.3
#: Timing spread (samples) given to a peak bent by an unresolved arrival (the arrival may lie
#: a pulse's half-width away and pull it by up to a sample).
BENT_SIGMA_SAMPLES = 1.0
#: Two echoes merge into one peak of a channel when their arrivals there lie within this many
#: samples of it (a band-limited pulse resolves no closer pair).
MERGE_REACH_SAMPLES = 2.0
#: ... or this many standard deviations of where the other three channels put it.
MERGE_SIGMAS = 3.0
#: Timing spread (samples) of the merged peak's channel while the other three channels locate
#: each of a pair's two echoes (and say where it arrives there).
SET_ASIDE_SIGMA_SAMPLES = 1e3
#: Two echoes resolved from one merged peak are told apart where their two groups fit the
#: ranges worse with the arrivals exchanged by at least this chi-square (a standard deviation:
#: about as well, it is a coin's toss). Else which is which is unknown.
EXCHANGE_MARGIN_CHI2 = 1.0
#: Largest ratio of amplitude x path between the channels of one group, noise aside.
AMPLITUDE_SPREAD = 1.25
#: Spread (of the log) of amplitude x path across one source's channels, noise aside: what
#: ranks groups (the 90th percentile of true groups' spread in hybrid rooms is 0.04).
AMPLITUDE_MODEL_SPREAD = 0.05
#: Noise widens that ratio by this many standard deviations of the log-amplitudes.
AMPLITUDE_SIGMAS = 3.0


def group_lockstep(
    peak_samples: Sequence[NDArray[np.int64]],
    window: int = THESIS_WINDOW_SAMPLES,
    limit: int = THESIS_LIMIT_SAMPLES,
) -> list[NDArray[np.int64]]:
    """The thesis's lockstep grouping of integer peak positions, one sorted array per channel.

    Returns the groups in order of arrival, each an array of one peak position per channel.
    """
    remaining = [sorted(int(k) for k in channel) for channel in peak_samples]
    groups: list[NDArray[np.int64]] = []
    while True:
        starts = [channel[0] for channel in remaining if channel]
        if not starts:
            return groups
        first = min(starts)
        if first >= limit:
            return groups
        if not all(remaining):  # a channel has no peak left: the first peak cannot be grouped
            _drop_first_at(remaining, first)
            continue
        candidate = [channel[0] for channel in remaining]
        if max(candidate) - min(candidate) < window:
            groups.append(np.array(candidate, dtype=np.int64))
            for channel in remaining:
                channel.pop(0)
        else:
            _drop_first_at(remaining, first)


def _drop_first_at(remaining: list[list[int]], sample: int) -> None:
    """Drop the peak at `sample` from the lowest-numbered channel that has it (A.3's min)."""
    for channel in remaining:
        if channel and channel[0] == sample:
            channel.pop(0)
            return


@dataclass(frozen=True, eq=False)
class Groups:
    """Peak groups found by `group_consistent`.

    Attributes
    ----------
    delays_samples : (G, M) array
        One arrival per channel for each group.
    peak_index : (G, M) int array
        Which peak of each channel's list the arrival is.
    located : Located
        The virtual source of each group, as localized while grouping.
    resolved : (G, M) bool array
        The channel whose peak held this group's echo merged with another group's, its time
        there resolved from that peak (see `group_consistent`'s `merged_check`).
    ambiguous : (G, M) bool array
        Such a channel where the ranges could not tell which of the two arrivals is this
        group's: its time there is known only to their separation.
    """

    delays_samples: NDArray[np.float64]
    peak_index: NDArray[np.int64]
    located: Located
    resolved: NDArray[np.bool_]
    ambiguous: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.delays_samples.shape[0])


def group_consistent(
    delays_samples: Sequence[NDArray[np.float64]],
    amplitudes: Sequence[NDArray[np.float64]],
    sigma_samples: Sequence[NDArray[np.float64]],
    microphones: NDArray[np.float64],
    samples_per_metre: float,
    chi2_gate: float = CHI2_GATE,
    amplitude_sigmas: Sequence[NDArray[np.float64]] | None = None,
    bent: Sequence[NDArray[np.bool_]] | None = None,
    merged_check: MergedCheck | None = None,
) -> Groups:
    """Groups of one peak per channel that a single point source explains.

    Parameters
    ----------
    delays_samples : M arrays
        Peak arrival times of each channel (samples).
    amplitudes : M arrays
        Peak amplitudes.
    sigma_samples : M arrays
        Timing standard deviation of each of those peaks (samples).
    microphones : (M, 3) array
        Robot frame (m).
    samples_per_metre : float
        fs / c.
    amplitude_sigmas : M arrays, optional
        Standard deviation of each peak's amplitude; noisy peaks may differ more in amplitude.
    bent : M arrays of bool, optional
        Peaks whose pulse fit an unresolved arrival bent: a group with one such peak is
        located from its other three channels.
    merged_check : MergedCheck, optional
        Resolves one peak of a channel into two echoes expected there (the response itself
        tells). With it, two combinations of peaks that share a peak of one channel, each put
        near it by its other three channels, become two groups where the check resolves that
        peak into their two echoes: two walls nearly as far away, heard by one microphone at
        one time. Each is located again with its time there. (Each combination is a group
        already or of peaks no group holds but one made of the two's peaks alone, a chimera
        of the two, which they replace.) Where the ranges cannot tell which of the two arrivals
        is which echo's (the other three channels place one poorly along that channel, as a
        wall far to one side), each is given their separation as its spread there, and the
        channel is `Groups.ambiguous`.
    """
    n_channels = len(delays_samples)
    spacing = np.linalg.norm(microphones[:, None, :] - microphones[None, :, :], axis=-1) * samples_per_metre
    counts = np.array([len(d) for d in delays_samples], dtype=np.int64)
    padded = np.zeros((n_channels, max(int(counts.max(initial=0)), 1)))
    for channel, delays in enumerate(delays_samples):
        padded[channel, : len(delays)] = delays
    index = _feasible_combinations(padded, counts, np.ascontiguousarray(spacing), MAX_CANDIDATES)  # (C, M)
    if index.shape[0] == 0:
        return _empty_groups(n_channels)
    times = np.stack([delays_samples[ch][index[:, ch]] for ch in range(n_channels)], axis=1)
    sigmas = np.stack([sigma_samples[ch][index[:, ch]] for ch in range(n_channels)], axis=1)
    feasible = None
    if n_channels == 4:  # most chance combinations fail the ranges' gate: take them out first
        inconsistency, gradient = linear_inconsistency(times, microphones * samples_per_metre)
        linear = inconsistency**2 / np.maximum(np.sum((gradient * sigmas) ** 2, axis=1), 1e-300)
        feasible = (index, times, sigmas, inconsistency, gradient)
        plausible = linear <= LINEAR_GATE_FACTOR * chi2_gate
        index, times, sigmas = index[plausible], times[plausible], sigmas[plausible]
    amps = np.abs(np.stack([amplitudes[ch][index[:, ch]] for ch in range(n_channels)], axis=1))
    # One source's echo falls off as 1 / path, so amplitude x path is alike in every channel;
    # where two or three echoes of equal path arrive together the peak holds that many times
    # it (a wall, the floor and the ceiling all 1.5 m away, for instance).
    strength = amps * times
    ratio = strength / strength.min(axis=1, keepdims=True)
    echoes = np.where(merged_peaks(strength), np.clip(np.rint(ratio), 2, MAX_MERGED), 1)
    single = np.log(strength / echoes)
    relative = np.zeros(single.shape)
    if amplitude_sigmas is not None:
        relative = np.stack([amplitude_sigmas[ch][index[:, ch]] for ch in range(n_channels)], axis=1) / np.maximum(amps, 1e-300)
    consistent = _amplitudes_agree(single, relative, np.log(AMPLITUDE_SPREAD), AMPLITUDE_SIGMAS)
    # only combinations whose amplitudes agree are located
    index, times, sigmas, echoes = index[consistent], times[consistent], sigmas[consistent], echoes[consistent]
    single, relative = single[consistent], relative[consistent]
    merged = echoes > 1
    located = locate(times / samples_per_metre, microphones, sigmas / samples_per_metre)
    passed = np.flatnonzero(located.chi2 <= chi2_gate)
    # how far the channels' amplitudes x paths lie from their mean, in their standard deviations
    # (the noise's and AMPLITUDE_MODEL_SPREAD): a chance combination's spread more, a source's less
    weight = 1.0 / (relative[passed] ** 2 + AMPLITUDE_MODEL_SPREAD**2)
    centre = np.sum(single[passed] * weight, axis=1, keepdims=True) / np.sum(weight, axis=1, keepdims=True)
    amplitude_chi2 = np.sum((single[passed] - centre) ** 2 * weight, axis=1)
    # groups that read every peak as one echo first: a weak stray peak in one channel with the
    # other three read as merged echoes fits the ranges about as well by chance (one degree of
    # freedom), and would take those peaks from the true group. Of those, the best fit of
    # ranges and amplitudes together first: by the ranges alone a chance combination sharing a
    # peak with a true group ranks above it about as often as below
    passed = passed[np.lexsort((located.chi2[passed] + amplitude_chi2, np.any(merged[passed], axis=1)))]
    order = _hand_out(passed, index, echoes.astype(np.int64), padded.shape[1])
    order = _with_one_more_where_possible(order, passed, index, padded.shape[1])
    order = order[np.argsort(times[order].mean(axis=1))] if order.size else order
    result = Located(located.positions[order], located.covariances[order], located.chi2[order])
    chosen_bent = np.zeros_like(merged[order]) if bent is None else np.stack(
        [bent[ch][index[order, ch]] for ch in range(n_channels)], axis=1)
    relocate = np.flatnonzero(np.sum(merged[order] | chosen_bent, axis=1) == 1)
    if relocate.size:
        # A merged peak times two echoes at once: exact only if they coincide; a bent one was
        # pulled by an arrival its fit did not resolve. Where one channel holds such a peak it
        # is given the spread of two unresolved pulses (of a sample, bent) and the source found
        # again from the other three. (Where several hold merged peaks, as for the floor and
        # ceiling seen from half height, the echoes coincide by symmetry and are kept.)
        g = order[relocate]
        widened = np.where(merged[g], np.maximum(sigmas[g], MERGED_SIGMA_SAMPLES), sigmas[g])
        widened = np.where(chosen_bent[relocate], np.maximum(widened, BENT_SIGMA_SAMPLES), widened)
        again = locate(times[g] / samples_per_metre, microphones, widened / samples_per_metre)
        result.positions[relocate] = again.positions
        result.covariances[relocate] = again.covariances
        result.chi2[relocate] = again.chi2
    unresolved = np.zeros((order.size, n_channels), dtype=bool)
    groups = Groups(times[order], index[order], result, unresolved, unresolved.copy())
    if merged_check is None or feasible is None:
        return groups
    # log(amplitude x path) of every peak, by channel and peak (0 where a channel has fewer)
    log_strength = np.zeros(padded.shape)
    for channel, (amplitude, delays) in enumerate(zip(amplitudes, delays_samples)):
        log_strength[channel, : len(delays)] = np.log(np.maximum(np.abs(amplitude) * delays, 1e-300))
    bent_peaks = np.zeros(padded.shape, dtype=bool)  # by channel and peak
    for channel, flags in enumerate([] if bent is None else bent):
        bent_peaks[channel, : len(flags)] = flags
    groups = _with_merged_pairs(groups, *feasible, log_strength, microphones, samples_per_metre, merged_check)
    return _with_shared_pairs(groups, *feasible[:3], log_strength, bent_peaks, microphones, samples_per_metre, merged_check,
                              chi2_gate)


def merged_peaks(strengths: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which channels of each group (rows of amplitude x path, (G, M)) hear its echo merged
    with another: a peak MERGED_AMPLITUDE_RATIO times as strong as the group's weakest or more."""
    return strengths >= MERGED_AMPLITUDE_RATIO * strengths.min(axis=1, keepdims=True)


@njit(cache=True)
def _amplitudes_agree(single, relative, spread, sigmas):
    """Whether every two channels' log(amplitude x path) of a combination (`single`, (C, M))
    lie within `spread` plus `sigmas` times their relative amplitude errors together
    (`relative`, (C, M))."""
    n_combinations, n_channels = single.shape
    agree = np.ones(n_combinations, dtype=np.bool_)
    for c in range(n_combinations):
        for i in range(n_channels):
            for j in range(i + 1, n_channels):
                if not abs(single[c, i] - single[c, j]) <= spread + sigmas * np.hypot(relative[c, i], relative[c, j]):
                    agree[c] = False
    return agree


class MergedCheck(Protocol):
    def __call__(self, channels: NDArray[np.int64], peaks: NDArray[np.int64], arrivals: NDArray[np.float64],
                 arrival_sigmas: NDArray[np.float64], amplitudes: NDArray[np.float64],
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Each peak `peaks[p]` of channel `channels[p]` resolved into two echoes expected at
        `arrivals[p]` (samples, times of flight, known to `arrival_sigmas[p]`) with about
        `amplitudes[p]` (all (P, 2)): their times and the times' standard deviations (P, 2),
        and a misfit (P,), at most 1 where the peak is those two echoes (lower better), inf
        where it is not."""


def _with_merged_pairs(
    groups: Groups, index: NDArray[np.int64], times: NDArray[np.float64], sigmas: NDArray[np.float64],
    inconsistency: NDArray[np.float64], gradient: NDArray[np.float64], log_strength: NDArray[np.float64],
    microphones: NDArray[np.float64], samples_per_metre: float, merged_check: MergedCheck,
) -> Groups:
    """`groups` with the merged pairs (see `group_consistent`) found among the combinations
    `index` (C, 4), given each one's `linear_inconsistency` (samples). `holder` keeps one group
    per peak: where two share a merged peak, the later one."""
    n_channels, n_peaks = log_strength.shape
    holder = _holders(np.ascontiguousarray(groups.peak_index), n_peaks)
    pairs, is_group = _pair_trials(index, inconsistency, gradient, sigmas, holder, np.ascontiguousarray(groups.peak_index),
                                   log_strength, np.log(AMPLITUDE_SPREAD))
    if pairs.shape[0] == 0:
        return groups
    members = pairs[:, :2].reshape(-1)
    aside = np.repeat(pairs[:, 2], 2)
    widened = sigmas[members].copy()
    widened[np.arange(members.size), aside] = SET_ASIDE_SIGMA_SAMPLES
    located = locate(times[members] / samples_per_metre, microphones, widened / samples_per_metre)
    towards = located.positions - microphones[aside]
    distance = np.linalg.norm(towards, axis=1)
    unit = towards / distance[:, None]
    arrivals = (distance * samples_per_metre).reshape(-1, 2)
    variance = np.maximum(np.einsum("gi,gij,gj->g", unit, located.covariances, unit), 0.0)
    arrival_sigmas = (np.sqrt(variance) * samples_per_metre).reshape(-1, 2)
    member_strength = log_strength[np.arange(n_channels)[None, :], index[members]]
    kept = np.where(np.arange(n_channels)[None, :] != aside[:, None], member_strength, 0.0)
    amplitudes = np.exp(kept.sum(axis=1) / (n_channels - 1)).reshape(-1, 2) / arrivals
    merged_at = times[pairs[:, 0], pairs[:, 2]]
    merged_peak = index[pairs[:, 0], pairs[:, 2]]
    near = np.all(np.abs(arrivals - merged_at[:, None]) <= MERGE_REACH_SAMPLES + MERGE_SIGMAS * arrival_sigmas, axis=1)
    # only the pairs whose arrivals both lie near the peak are tried
    resolved_times, resolved_sigmas, misfit = np.zeros(arrivals.shape), np.zeros(arrivals.shape), np.full(len(pairs), np.inf)
    if np.any(near):
        resolved_times[near], resolved_sigmas[near], misfit[near] = merged_check(
            pairs[near, 2], merged_peak[near], arrivals[near], arrival_sigmas[near], amplitudes[near])
    # a peak that pairs of different peaks could be is none of them surely (the tail's dense
    # peaks); of pairs of the same peaks, assigned otherwise, the best fit is kept
    passing = np.flatnonzero(misfit <= 1.0)
    peak_sets: dict[int, set[tuple[tuple[int, ...], ...]]] = {}
    for p in passing:
        a, b, k = pairs[p]
        peak_set = tuple(tuple(sorted({int(index[a, ch]), int(index[b, ch])})) for ch in range(n_channels))
        peak_sets.setdefault(int(k * n_peaks + merged_peak[p]), set()).add(peak_set)
    for p in passing:
        if len(peak_sets[int(pairs[p, 2] * n_peaks + merged_peak[p])]) > 1:
            misfit[p] = np.inf
    result_times, result_sigmas = times.copy(), sigmas.copy()
    accepted: list[int] = []
    dropped: set[int] = set()
    for p in np.argsort(misfit):
        if not misfit[p] <= 1.0:
            break
        a, b, k = pairs[p]
        peaks = np.concatenate([index[a], index[b]])
        rows_of = np.tile(np.arange(n_channels), 2)
        if np.any(holder[rows_of, peaks] == -2) or not _only_own_groups(index[a], index[b], is_group[a], is_group[b], holder,
                                                                          groups.peak_index):
            continue
        dropped.update(int(g) for g in holder[rows_of, peaks] if g >= 0)
        holder[rows_of, peaks] = -2  # now a pair's
        result_times[a, k], result_times[b, k] = resolved_times[p]
        result_sigmas[a, k], result_sigmas[b, k] = resolved_sigmas[p]
        accepted.append(int(p))
    if not accepted:
        return groups
    chosen = pairs[accepted][:, :2].reshape(-1)
    told = _told_apart(result_times, result_sigmas, pairs[accepted], microphones, samples_per_metre)
    for (a, b, k), certain in zip(pairs[accepted], told):
        if not certain:  # either echo may be either arrival: each is known to their separation
            apart = abs(result_times[a, k] - result_times[b, k])
            result_sigmas[a, k], result_sigmas[b, k] = max(result_sigmas[a, k], apart), max(result_sigmas[b, k], apart)
    again = locate(result_times[chosen] / samples_per_metre, microphones, result_sigmas[chosen] / samples_per_metre)
    keep = np.setdiff1d(np.arange(len(groups)), np.array(sorted(dropped), dtype=np.int64))
    resolved, ambiguous = np.zeros((chosen.size, n_channels), dtype=bool), np.zeros((chosen.size, n_channels), dtype=bool)
    resolved[np.arange(chosen.size), np.repeat(pairs[accepted][:, 2], 2)] = np.repeat(told, 2)
    ambiguous[np.arange(chosen.size), np.repeat(pairs[accepted][:, 2], 2)] = np.repeat(~told, 2)
    return _joined(_kept(groups, keep), Groups(result_times[chosen], index[chosen], again, resolved, ambiguous))


def _told_apart(times: NDArray[np.float64], sigmas: NDArray[np.float64], pairs: NDArray[np.int64],
                microphones: NDArray[np.float64], samples_per_metre: float) -> NDArray[np.bool_]:
    """For each pair (a, b, k) of combinations given their resolved arrivals in channel k,
    whether the ranges tell which echo is which: with the two arrivals exchanged, both groups
    fit them worse by EXCHANGE_MARGIN_CHI2. (Where the other three channels place a source
    poorly along channel k, as for a wall far to one side, they cannot.)"""
    a, b, k = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    rows = np.arange(len(pairs))
    both = np.concatenate([times[a], times[b]])
    exchanged = both.copy()
    exchanged[rows, k], exchanged[len(pairs) + rows, k] = times[b, k], times[a, k]
    spread = np.concatenate([sigmas[a], sigmas[b]])
    as_resolved = locate(both / samples_per_metre, microphones, spread / samples_per_metre).chi2
    as_exchanged = locate(exchanged / samples_per_metre, microphones, spread / samples_per_metre).chi2
    return (as_exchanged - as_resolved).reshape(2, -1).sum(axis=0) >= EXCHANGE_MARGIN_CHI2


def _kept(groups: Groups, keep: NDArray[np.int64]) -> Groups:
    """The groups `keep` of `groups`."""
    located = Located(groups.located.positions[keep], groups.located.covariances[keep], groups.located.chi2[keep])
    return Groups(groups.delays_samples[keep], groups.peak_index[keep], located, groups.resolved[keep], groups.ambiguous[keep])


def _joined(*parts: Groups) -> Groups:
    """The groups of all `parts`, in order of their mean arrival."""
    times = np.concatenate([part.delays_samples for part in parts])
    order = np.argsort(times.mean(axis=1), kind="stable")
    located = Located(*(np.concatenate([getattr(part.located, name) for part in parts])[order]
                        for name in ("positions", "covariances", "chi2")))
    return Groups(times[order], np.concatenate([part.peak_index for part in parts])[order], located,
                  np.concatenate([part.resolved for part in parts])[order], np.concatenate([part.ambiguous for part in parts])[order])


#: Where two echoes share the peaks of two or three channels, each shared peak is resolved from
#: expected arrivals this far (samples) either side of it, each known to SHARED_SIGMA_SAMPLES.
SHARED_OFFSET_SAMPLES = 0.5
SHARED_SIGMA_SAMPLES = 1.0
#: ... and the best way round must fit the ranges better than any other by this much.
SHARED_MARGIN_CHI2 = 9.0


def _with_shared_pairs(
    groups: Groups, index: NDArray[np.int64], times: NDArray[np.float64], sigmas: NDArray[np.float64],
    log_strength: NDArray[np.float64], bent_peaks: NDArray[np.bool_], microphones: NDArray[np.float64],
    samples_per_metre: float, merged_check: MergedCheck, chi2_gate: float,
) -> Groups:
    """`groups` with the pairs of combinations among `index` (C, 4), of peaks no group holds,
    that share the peaks of two or three channels (the floor and the ceiling nearly as far
    away, heard by three microphones at one time): each shared peak as strong as the two
    echoes can add up to (their own channels' amplitude x path; see `_shared_pair_trials`),
    resolved by `merged_check` into two arrivals either way round; of the ways to hand those to
    the two echoes, the one whose two groups fit the ranges best, where both pass the gate and
    every other way fits worse by SHARED_MARGIN_CHI2."""
    n_channels, n_peaks = log_strength.shape
    held = _holders(np.ascontiguousarray(groups.peak_index), n_peaks) >= 0
    free = np.flatnonzero(_all_free(index, held))
    if free.size < 2:
        return groups
    pairs = _shared_pair_trials(np.ascontiguousarray(index[free]), log_strength, bent_peaks, np.log(AMPLITUDE_SPREAD))
    if pairs.shape[0] == 0:
        return groups
    pairs = free[pairs]
    shared = index[pairs[:, 0]] == index[pairs[:, 1]]
    # each echo's amplitude x path, from its own channels
    member_strength = log_strength[np.arange(n_channels)[None, None, :], index[pairs]]  # (P, 2, M)
    own_strength = np.exp(np.sum(np.where(shared[:, None, :], 0.0, member_strength), axis=2)
                          / np.sum(~shared, axis=1)[:, None])
    # every shared peak fitted as the two echoes, the first of them early and then late
    # (a row for each shared channel of each pair in turn, and each order: pair by pair)
    pair_of, channel_of = np.nonzero(shared)
    channels = np.repeat(channel_of, 2)
    peaks = np.repeat(index[pairs[pair_of, 0], channel_of], 2)
    at = np.repeat(times[pairs[pair_of, 0], channel_of], 2)
    arrivals = at[:, None] + np.array([-SHARED_OFFSET_SAMPLES, SHARED_OFFSET_SAMPLES])[None, :]
    amplitudes = own_strength[np.repeat(pair_of, 2)]
    amplitudes[1::2] = amplitudes[1::2, ::-1]  # the first echo the later
    amplitudes /= at[:, None]
    resolved, spread, misfit = merged_check(channels, peaks, arrivals, np.full(arrivals.shape, SHARED_SIGMA_SAMPLES), amplitudes)
    fits = np.arange(channels.size).reshape(-1, 2)
    best = _best_ways(times[pairs], sigmas[pairs], shared, fits, resolved, spread, misfit, microphones, samples_per_metre, chi2_gate)
    accepted, members, used = [], [], held.copy()
    for p in np.argsort([np.inf if way is None else way[0] for way in best]):
        if best[p] is None:
            break
        a, b = pairs[p]
        peaks_of_pair, rows_of = np.concatenate([index[a], index[b]]), np.tile(np.arange(n_channels), 2)
        if np.any(used[rows_of, peaks_of_pair]):
            continue
        used[rows_of, peaks_of_pair] = True
        accepted.append(best[p])
        members.extend([a, b])
    if not members:
        return groups
    return _joined(groups, *(Groups(way[1], index[[a, b]], way[2], np.stack([way[3], way[3]]), np.zeros((2, n_channels), dtype=bool))
                             for way, (a, b) in zip(accepted, np.array(members).reshape(-1, 2))))


def _best_ways(
    times: NDArray[np.float64], sigmas: NDArray[np.float64], shared: NDArray[np.bool_], fits: NDArray[np.int64],
    resolved: NDArray[np.float64], spread: NDArray[np.float64], misfit: NDArray[np.float64], microphones: NDArray[np.float64],
    samples_per_metre: float, chi2_gate: float,
) -> list[tuple[float, NDArray[np.float64], Located, NDArray[np.bool_]] | None]:
    """For each pair p of echoes (`times` and `sigmas` (P, 2, M)), of the ways to hand each
    `shared` channel's two resolved arrivals to its two echoes (`fits`, a row for each shared
    channel of each pair in turn: the rows of `resolved`, `spread` and `misfit` that fitted the
    first echo the earlier, then the later), the one whose two groups fit the ranges best: its
    total chi-square, both groups' times (2, M) and where they are, and `shared[p]`; None
    unless both pass the gate and every other way fits worse by SHARED_MARGIN_CHI2. The pairs
    sharing as many channels are taken together, all their ways located at once."""
    n_pairs, n_channels = shared.shape
    counts = np.sum(shared, axis=1)
    first_fit = np.cumsum(counts) - counts
    best: list[tuple[float, NDArray[np.float64], Located, NDArray[np.bool_]] | None] = [None] * n_pairs
    for count in np.unique(counts):
        these = np.flatnonzero(counts == count)
        channels = np.nonzero(shared[these])[1].reshape(these.size, count)
        later = (np.arange(2**count)[:, None] >> np.arange(count)[None, :]) & 1  # (ways, shared): 0, the first's the earlier
        rows = fits[first_fit[these][:, None, None] + np.arange(count)[None, None, :], later[None, :, :]]  # (pairs, ways, shared)
        pair, way, channel = np.arange(these.size)[:, None, None], np.arange(len(later))[None, :, None], channels[:, None, :]
        first = (later == 0)[None, :, :]
        both = np.repeat(times[these][:, None], len(later), axis=1)  # (pairs, ways, 2, M)
        both_sigma = np.repeat(sigmas[these][:, None], len(later), axis=1)
        both[pair, way, 0, channel] = np.where(first, resolved[rows, 0], resolved[rows, 1])
        both[pair, way, 1, channel] = np.where(first, resolved[rows, 1], resolved[rows, 0])
        both_sigma[pair, way, 0, channel] = np.where(first, spread[rows, 0], spread[rows, 1])
        both_sigma[pair, way, 1, channel] = np.where(first, spread[rows, 1], spread[rows, 0])
        located = locate(both.reshape(-1, n_channels) / samples_per_metre, microphones,
                         both_sigma.reshape(-1, n_channels) / samples_per_metre)
        chi2 = located.chi2.reshape(these.size, len(later), 2)
        total = np.where(np.max(misfit[rows], axis=2) <= 1.0, chi2.sum(axis=2), np.inf)
        ranked = np.argsort(total, axis=1)
        w, runner_up = ranked[:, 0], ranked[:, 1]
        picked = np.arange(these.size)
        passing = np.all(chi2[picked, w] <= chi2_gate, axis=1) & (total[picked, runner_up] >= total[picked, w] + SHARED_MARGIN_CHI2)
        for i in np.flatnonzero(passing):
            kept = slice(2 * (i * len(later) + w[i]), 2 * (i * len(later) + w[i]) + 2)
            best[these[i]] = (float(total[i, w[i]]), both[i, w[i]],
                              Located(located.positions[kept], located.covariances[kept], located.chi2[kept]), shared[these[i]])
    return best


@njit(cache=True)
def _shares_peaks_of_two(index, a, b, first, log_strength, bent_peaks, max_spread):
    """Whether combinations a and b share peaks in two or three channels, `first` the first
    of them, and each shared peak is as strong as the two echoes can add up to (see
    `_shared_pair_trials`)."""
    n_channels = index.shape[1]
    n_shared = 0
    for ch in range(n_channels):
        if index[a, ch] == index[b, ch]:
            if ch < first:
                return False
            n_shared += 1
    if n_shared < 2 or n_shared == n_channels:
        return False
    own = np.zeros(2)
    for which in range(2):
        row = a if which == 0 else b
        low, high, total, count = np.inf, -np.inf, 0.0, 0
        for ch in range(n_channels):
            if index[a, ch] != index[b, ch]:
                value = log_strength[ch, index[row, ch]]
                low, high, total, count = min(low, value), max(high, value), total + value, count + 1
        if high - low > max_spread:
            return False
        own[which] = np.exp(total / count)
    both, stronger = np.log(own[0] + own[1]), np.log(max(own[0], own[1]))
    for ch in range(n_channels):
        if index[a, ch] == index[b, ch]:
            value = log_strength[ch, index[a, ch]]
            least = stronger if bent_peaks[ch, index[a, ch]] else both
            if value > both + max_spread or value < least - max_spread:
                return False
    return True


@njit(cache=True)
def _shared_pair_trials(index, log_strength, bent_peaks, max_spread):
    """The pairs (a, b) of combinations (rows of `index`) that hold the same peaks in two or
    three channels and differ in the others, where each shared peak is as strong as the two
    echoes can add up to: its amplitude x path (`log_strength`, per channel and peak) within
    `max_spread` of the log of the sum of theirs, each echo's taken from its own channels (which
    must agree within it), or of anything from the stronger's to that sum where the peak's
    fit was bent (`bent_peaks`, per channel and peak): two pulses add up to their sum where
    they coincide, to little more than the stronger a pulse width apart, and there one pulse
    fitted to both leaves a residual. Pairs with their combinations in row order, (P, 2)."""
    n_combinations, n_channels = index.shape
    found = []
    for first in range(n_channels):  # the first channel the two share
        order = np.argsort(index[:, first], kind="mergesort")
        start = 0
        while start < n_combinations:
            stop = start + 1
            while stop < n_combinations and index[order[stop], first] == index[order[start], first]:
                stop += 1
            for i in range(start, stop):
                for j in range(i + 1, stop):
                    a, b = min(order[i], order[j]), max(order[i], order[j])
                    if _shares_peaks_of_two(index, a, b, first, log_strength, bent_peaks, max_spread):
                        found.append((a, b))
            start = stop
    pairs = np.empty((len(found), 2), dtype=np.int64)
    for p in range(len(found)):
        pairs[p, 0], pairs[p, 1] = found[p]
    return pairs


@njit(cache=True)
def _pair_trials(index, inconsistency, gradient, sigmas, holder, group_peaks, log_strength, max_spread):
    """The pairs (a, b, k) of combinations that may share a merged peak in channel k: both
    put near it by their other three channels (to first order, the `linear_inconsistency`
    over its gradient: within MERGE_REACH_SAMPLES and MERGE_SIGMAS of the spread the other
    three channels' `sigmas` give it), whose amplitudes x paths (`log_strength`, per channel
    and peak) agree within `max_spread` of the log, noise aside (a looser test let more chance
    pairs through); apart in every other channel; their peaks free or held by one of them or
    by a group made of their peaks alone. And which group each combination is (-1: none)."""
    n_combinations, n_channels = index.shape
    is_group = np.full(n_combinations, -1)
    for c in range(n_combinations):
        g = holder[0, index[c, 0]]
        if g >= 0:
            same = True
            for ch in range(n_channels):
                same = same and group_peaks[g, ch] == index[c, ch]
            if same:
                is_group[c] = g
    keys = np.empty(n_combinations * n_channels, dtype=np.int64)
    members = np.empty(n_combinations * n_channels, dtype=np.int64)
    n = 0
    n_peaks = holder.shape[1]
    for c in range(n_combinations):
        total = 0.0
        for ch in range(n_channels):
            total += (gradient[c, ch] * sigmas[c, ch]) ** 2
        for k in range(n_channels):
            slope = abs(gradient[c, k])
            spread = np.sqrt(max(total - (gradient[c, k] * sigmas[c, k]) ** 2, 0.0))
            if abs(inconsistency[c]) > MERGE_REACH_SAMPLES * slope + MERGE_SIGMAS * spread:
                continue
            low, high = np.inf, -np.inf
            for ch in range(n_channels):
                if ch != k:
                    value = log_strength[ch, index[c, ch]]
                    low, high = min(low, value), max(high, value)
            if high - low <= max_spread:
                keys[n], members[n] = k * n_peaks + index[c, k], c * n_channels + k
                n += 1
    order = np.argsort(keys[:n])
    found = []
    for i in range(n):
        first = order[i]
        for j in range(i + 1, n):
            second = order[j]
            if keys[second] != keys[first]:
                break
            a, b, k = members[first] // n_channels, members[second] // n_channels, members[first] % n_channels
            apart = True
            for ch in range(n_channels):
                apart = apart and (ch == k or index[a, ch] != index[b, ch])
            if apart and _only_own_groups(index[a], index[b], is_group[a], is_group[b], holder, group_peaks):
                found.append((a, b, k))
    pairs = np.empty((len(found), 3), dtype=np.int64)
    for p in range(len(found)):
        pairs[p, 0], pairs[p, 1], pairs[p, 2] = found[p]
    return pairs, is_group


@njit(cache=True)
def _holders(peak_index, n_peaks):
    """(M, n_peaks): the group holding each channel's peak (-1: none; of two, the later)."""
    holder = np.full((peak_index.shape[1], n_peaks), -1)
    for g in range(peak_index.shape[0]):
        for ch in range(peak_index.shape[1]):
            holder[ch, peak_index[g, ch]] = g
    return holder


@njit(cache=True)
def _all_free(index, held):
    """Which combinations (rows of `index`) hold no peak `held` (M, n_peaks) marks."""
    free = np.ones(index.shape[0], dtype=np.bool_)
    for c in range(index.shape[0]):
        for ch in range(index.shape[1]):
            if held[ch, index[c, ch]]:
                free[c] = False
                break
    return free


@njit(cache=True)
def _only_own_groups(first, second, first_group, second_group, holder, group_peaks):
    """Whether every group holding a peak of the two combinations `first` and `second` is one
    of them, or made of their peaks alone (a chimera of the two echoes)."""
    n_channels = first.size
    for which in range(2):
        row = first if which == 0 else second
        for ch in range(n_channels):
            g = holder[ch, row[ch]]
            if g < 0 or g == first_group or g == second_group:
                continue
            for other in range(n_channels):
                if group_peaks[g, other] != first[other] and group_peaks[g, other] != second[other]:
                    return False
    return True


@njit(cache=True)
def _with_one_more_where_possible(chosen, candidates, index, n_peaks):
    """The `chosen` groups, and each of the other `candidates` (in the order tried) whose peaks
    are free but one, which a chosen group holds, where that group can give it up for another
    candidate that differs from it in that channel only and holds a free peak there: then both
    are kept. (A chance combination that took one echo's peak of another group fits the ranges
    as well as the source's own, one degree of freedom; the peaks are best explained each once.)"""
    n_channels = index.shape[1]
    holder = np.full((n_channels, n_peaks), -1)
    out = list(chosen)
    for i in range(len(out)):
        for ch in range(n_channels):
            holder[ch, index[out[i], ch]] = i
    for r in candidates:
        held, channel, clash = 0, -1, -1
        for ch in range(n_channels):
            if holder[ch, index[r, ch]] >= 0:
                held += 1
                channel, clash = ch, holder[ch, index[r, ch]]
        if held != 1:
            continue
        g = out[clash]
        for q in candidates:
            if holder[channel, index[q, channel]] >= 0 or index[q, channel] == index[r, channel]:
                continue
            same = True
            for other in range(n_channels):
                same = same and (other == channel or index[q, other] == index[g, other])
            if same:
                holder[channel, index[g, channel]] = -1
                out[clash] = q
                holder[channel, index[q, channel]] = clash
                out.append(r)
                for ch in range(n_channels):
                    holder[ch, index[r, ch]] = len(out) - 1
                break
    return np.array(out, dtype=np.int64)


@njit(cache=True)
def _hand_out(candidates, index, echoes, n_peaks):
    """The candidates (rows of `index`, in the order tried) that get their peaks: a peak serves
    one group, or as many as the merged echoes all its groups see in it."""
    n_channels = index.shape[1]
    uses = np.zeros((n_channels, n_peaks), dtype=np.int64)  # groups holding each peak
    uses_merged = np.zeros((n_channels, n_peaks), dtype=np.bool_)
    chosen = np.empty(candidates.size, dtype=np.int64)
    n_chosen = 0
    for c in candidates:
        free = True
        for ch in range(n_channels):
            held = uses[ch, index[c, ch]]
            if held >= echoes[c, ch] or (held >= 1 and not uses_merged[ch, index[c, ch]]):
                free = False
        if not free:
            continue
        chosen[n_chosen] = c
        n_chosen += 1
        for ch in range(n_channels):
            uses[ch, index[c, ch]] += 1
            uses_merged[ch, index[c, ch]] = echoes[c, ch] > 1
    return chosen[:n_chosen]


@njit(cache=True)
def _feasible_combinations(delays, counts, spacing, max_candidates):
    """(C, M) peak indices: for every peak of channel 0, each combination of the nearest
    `max_candidates` peaks of every other channel that the array's size allows against it
    (|r_0 - r_j| <= |m_0 - m_j| plus a sample), kept if every pair is so allowed."""
    n_channels, n_anchors = delays.shape[0], counts[0]
    options = np.zeros((n_anchors, n_channels, max_candidates), dtype=np.int64)
    n_options = np.zeros((n_anchors, n_channels), dtype=np.int64)
    nearest, nearest_gap = np.empty(max_candidates, dtype=np.int64), np.empty(max_candidates)
    # each channel's peaks in time order, to find those nearest an anchor by bisection
    by_time = np.zeros(delays.shape, dtype=np.int64)
    in_order = np.zeros(delays.shape)
    for ch in range(n_channels):
        by_time[ch, : counts[ch]] = np.argsort(delays[ch, : counts[ch]], kind="mergesort")
        for k in range(counts[ch]):
            in_order[ch, k] = delays[ch, by_time[ch, k]]
    total = 0
    for anchor in range(n_anchors):
        options[anchor, 0, 0], n_options[anchor, 0] = anchor, 1
        combinations = 1
        for ch in range(1, n_channels):
            # the nearest max_candidates peaks, nearest first: outwards from the anchor's time
            later = np.searchsorted(in_order[ch, : counts[ch]], delays[0, anchor])
            earlier, kept = later - 1, 0
            while kept < max_candidates and (earlier >= 0 or later < counts[ch]):
                before = delays[0, anchor] - in_order[ch, earlier] if earlier >= 0 else np.inf
                after = in_order[ch, later] - delays[0, anchor] if later < counts[ch] else np.inf
                if before <= after:
                    nearest[kept], nearest_gap[kept] = by_time[ch, earlier], before
                    earlier -= 1
                else:
                    nearest[kept], nearest_gap[kept] = by_time[ch, later], after
                    later += 1
                kept += 1
            for k in range(kept):
                if nearest_gap[k] <= spacing[0, ch] + 1.0:
                    options[anchor, ch, n_options[anchor, ch]] = nearest[k]
                    n_options[anchor, ch] += 1
            combinations *= n_options[anchor, ch]
        total += combinations
    found = np.empty((total, n_channels), dtype=np.int64)
    rows = 0
    digit = np.zeros(n_channels, dtype=np.int64)
    for anchor in range(n_anchors):
        empty = False
        for ch in range(n_channels):
            digit[ch] = 0
            empty = empty or n_options[anchor, ch] == 0
        if empty:
            continue
        while True:
            feasible = True
            for i in range(n_channels):
                found[rows, i] = options[anchor, i, digit[i]]
                for j in range(i):
                    gap = abs(delays[i, found[rows, i]] - delays[j, found[rows, j]])
                    feasible = feasible and gap <= spacing[i, j] + 1.0
            rows += 1 if feasible else 0
            ch = n_channels - 1  # the next combination: the last channel turns fastest
            while ch >= 1:
                digit[ch] += 1
                if digit[ch] < n_options[anchor, ch]:
                    break
                digit[ch] = 0
                ch -= 1
            if ch == 0:
                break
    return found[:rows]


def _empty_groups(n_channels: int) -> Groups:
    return Groups(
        delays_samples=np.zeros((0, n_channels)),
        peak_index=np.zeros((0, n_channels), dtype=np.int64),
        located=Located(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)),
        resolved=np.zeros((0, n_channels), dtype=bool),
        ambiguous=np.zeros((0, n_channels), dtype=bool),
    )
