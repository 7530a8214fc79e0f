"""The late, diffuse part of a room's response: decaying noise at the level statistical
acoustics gives, for the built-in engine's image sources to stand on.

Reverberation time from the room's absorption: Sabine, T = 24 ln(10) V / (c S a), and Eyring,
T = 24 ln(10) V / (-c S ln(1 - a)), with a the mean energy absorption (1 - r^2 for a pressure
reflection coefficient r). Level: image sources fill the space around the receiver with
density 4 pi (c t)^2 / V per metre of path, each of amplitude g(t) / (c t), so the expected
squared response is 4 pi c g(t)^2 / V per second, g(t)^2 = 10^(-6 t / T) (the energy falls
60 dB in T). The tail stands for the orders the image sources leave out, so it begins where
they stop: at the path length of the first order not simulated, (n + 1) times the room's
smallest dimension, with a 5 ms raised-cosine onset.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.errors import SimulationError

ONSET_S = 0.005


def _surface_and_volume(dimensions: NDArray[np.float64]) -> tuple[float, float]:
    length, width, height = (float(v) for v in dimensions)
    return 2.0 * (length * width + length * height + width * height), length * width * height


def sabine_rt60(dimensions: NDArray[np.float64], absorption: float, c: float = 343.0) -> float:
    """Sabine's reverberation time (s) of a box whose walls absorb `absorption` of the energy."""
    surface, volume = _surface_and_volume(np.asarray(dimensions, dtype=np.float64))
    if not 0.0 < absorption <= 1.0:
        raise SimulationError(f"the energy absorption must lie in (0, 1], got {absorption}")
    return 24.0 * np.log(10.0) * volume / (c * surface * absorption)


def eyring_rt60(dimensions: NDArray[np.float64], absorption: float, c: float = 343.0) -> float:
    """Eyring's reverberation time (s): Sabine's with -ln(1 - a) for a, right for absorbent rooms."""
    surface, volume = _surface_and_volume(np.asarray(dimensions, dtype=np.float64))
    if not 0.0 < absorption < 1.0:
        raise SimulationError(f"the energy absorption must lie in (0, 1) for Eyring's formula, got {absorption}")
    return 24.0 * np.log(10.0) * volume / (-c * surface * np.log1p(-absorption))


def diffuse_tail(channels: int, samples: int, fs: float, c: float, dimensions: NDArray[np.float64], reflection: float,
                 image_order: int, pulse_energy: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(channels, samples) of independent Gaussian noise with the envelope of the diffuse field
    (Eyring's T for absorption 1 - r^2), from the first order the image sources leave out.
    `pulse_energy` is the sum of squares of one arrival's pulse of unit amplitude (samples)."""
    dims = np.asarray(dimensions, dtype=np.float64)
    rt60 = eyring_rt60(dims, 1.0 - reflection**2, c)
    volume = float(np.prod(dims))
    t = np.arange(samples) / fs
    onset = (image_order + 1) * float(np.min(dims)) / c
    ramp = np.clip((t - onset) / ONSET_S, 0.0, 1.0)
    shape = 0.5 - 0.5 * np.cos(np.pi * ramp)
    sigma = np.sqrt(4.0 * np.pi * c * pulse_energy / (volume * fs)) * 10.0 ** (-3.0 * t / rt60) * shape
    return rng.standard_normal((channels, samples)) * sigma
