"""The Cramer-Rao bounds against the literature's worked numbers and against the frontend's
own estimator, which attains them."""

import numpy as np
import pytest

from frontend.array import DEFAULT_ARRAY
from frontend.bounds import band_timing_crb_samples, pulse_timing_crb_samples, wall_crb
from frontend.localization import locate
from frontend.pulse import fit_isolated, sinc_and_slope
from frontend.walls import wall_bisector


@pytest.mark.parametrize("snr_db, expected", [(20.0, 0.055), (30.0, 0.017), (40.0, 0.0055)])
def test_full_band_timing_bound_matches_the_worked_numbers(snr_db, expected):
    assert band_timing_crb_samples(snr_db, (0.0, 22050.0), 44100.0) == pytest.approx(expected, rel=0.05)


def test_the_pulse_fit_attains_the_pulse_timing_bound():
    rng = np.random.default_rng(0)
    bandwidth, noise, taus = 0.9, 0.01, rng.uniform(30.0, 31.0, 3000)
    k = np.arange(64.0)
    rirs = np.stack([sinc_and_slope(k - t, bandwidth)[0] for t in taus]) + rng.normal(0, noise, (taus.size, 64))
    flat = rirs.reshape(-1)
    starts = np.rint(taus) + np.arange(taus.size) * 64
    fitted = fit_isolated(flat, starts.astype(np.float64), bandwidth)[0] - np.arange(taus.size) * 64
    assert np.std(fitted - taus) == pytest.approx(pulse_timing_crb_samples(1.0, noise, bandwidth), rel=0.1)


@pytest.mark.parametrize("normal, offset", [([-1, 0, 0], 3.0), ([0, 1, 0], 1.5), ([0.6, -0.8, 0], 4.0), ([0, 0, 1], 1.2)])
def test_the_localization_attains_the_wall_bound(normal, offset):
    """Monte Carlo of `locate` and the bisector on ranges with Gaussian errors: its offset
    and normal spreads are the bound's (an efficient estimator)."""
    rng = np.random.default_rng(1)
    n = np.array(normal, dtype=np.float64) / np.linalg.norm(normal)
    image = DEFAULT_ARRAY.source - 2.0 * (n @ DEFAULT_ARRAY.source + offset) * n
    ranges = np.linalg.norm(DEFAULT_ARRAY.microphones - image, axis=1)
    sigma = 0.03 * 343.0 / 44100.0
    located = locate(ranges + rng.normal(0.0, sigma, (20000, 4)), DEFAULT_ARRAY.microphones, sigma)
    normals, offsets = wall_bisector(located.positions, DEFAULT_ARRAY.source)
    offset_bound, angle_bound = wall_crb(n, offset, sigma)
    assert np.std(offsets) == pytest.approx(offset_bound, rel=0.05)
    tilt = np.arccos(np.clip(normals @ n, -1.0, 1.0))
    # the tilt's RMS over both directions lies between the better and the worse one's bound
    assert angle_bound / np.sqrt(2) * 0.9 < np.sqrt(np.mean(tilt**2)) / np.sqrt(2) < angle_bound * 1.05
