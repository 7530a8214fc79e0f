"""Room impulse responses from image sources: integer-rounded, Peterson's fractional delay, or
pyroomacoustics' windowed sinc."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError
from sim.image_sources import ImageSources, image_sources
from sim.room import ShoeboxRoom
from sim.validation import finite_array, positive

#: Peterson's pulse (thesis eq. 2.3): sinc(omega_c t) with omega_c = 3/5 pi, kept over +-2 samples.
PETERSON_CUTOFF = 0.6
PETERSON_HALF_WIDTH = 2
#: pyroomacoustics' fractional delay filter (`utilities.fractional_delay`, 81 taps): a full-band
#: sinc under a Hann window of the taps. Peterson's pulse is kept on the 5 samples round the
#: arrival, so its shape, and its spectrum, change with where it falls between two samples;
#: this one's do not, to some 1e-3 (a physical arrival's do not at all).
SINC_HALF_WIDTH = 40
_SINC_WINDOW = np.hanning(2 * SINC_HALF_WIDTH + 1)


class Pulse(enum.Enum):
    """How an arrival at a non-integer sample is drawn into the sampled RIR."""

    ROUNDED = "rounded"  # Allen & Berkley: the nearest sample (the thesis's mapping runs)
    PETERSON = "peterson"  # Peterson 1986: sinc(3/5 (k - tau)) for k within +-2 of round(tau)
    SINC = "sinc"  # pyroomacoustics: sinc(k - tau) under a Hann window, k within +-40 of round(tau)


def pulse_taps(pulse: Pulse) -> NDArray[np.int64]:
    """Sample offsets from round(tau) that an arrival writes to."""
    if pulse is Pulse.ROUNDED:
        return np.zeros(1, dtype=np.int64)
    if pulse is Pulse.SINC:
        return np.arange(-SINC_HALF_WIDTH, SINC_HALF_WIDTH + 1)
    return np.arange(-PETERSON_HALF_WIDTH, PETERSON_HALF_WIDTH + 1)


def pulse_values(
    pulse: Pulse, offsets_samples: NDArray[np.float64], taps: NDArray[np.int64] | None = None
) -> NDArray[np.float64]:
    """The pulse evaluated `offsets_samples` (k - tau) from its centre, at `taps` (k - round(tau),
    broadcast against the offsets; by default the offsets rounded)."""
    if pulse is Pulse.ROUNDED:
        return np.ones_like(offsets_samples)
    if pulse is Pulse.SINC:  # the window is the taps', as pyroomacoustics has it
        tap = np.rint(offsets_samples).astype(np.int64) if taps is None else np.asarray(taps)
        return _SINC_WINDOW[np.clip(tap + SINC_HALF_WIDTH, 0, 2 * SINC_HALF_WIDTH)] * np.sinc(offsets_samples)
    return np.sinc(PETERSON_CUTOFF * offsets_samples)


def render_rirs(
    delays_samples: ArrayLike,
    amplitudes: ArrayLike,
    length: int,
    pulse: Pulse = Pulse.PETERSON,
) -> NDArray[np.float64]:
    """Sum one pulse per arrival into sampled RIRs, one row per channel.

    Parameters
    ----------
    delays_samples : (M, K) array
        Arrival time of each of K paths at each of M channels, in samples (r fs / c).
    amplitudes : (M, K) array
        Amplitude of each arrival.
    length : int
        Number of samples per RIR; taps that fall outside [0, length) are dropped.
    pulse : Pulse

    Returns
    -------
    (M, length) array
    """
    tau = np.atleast_2d(finite_array(delays_samples, "arrival delays"))
    amp = np.broadcast_to(np.atleast_2d(finite_array(amplitudes, "arrival amplitudes")), tau.shape)
    n_channels = tau.shape[0]
    taps = pulse_taps(pulse)
    sample = np.rint(tau)[..., None].astype(np.int64) + taps  # (M, K, T)
    values = amp[..., None] * pulse_values(pulse, sample - tau[..., None], taps)
    keep = (sample >= 0) & (sample < length)
    channel = np.broadcast_to(np.arange(n_channels)[:, None, None], sample.shape)
    flat = (channel * length + sample)[keep]
    rirs = np.bincount(flat, weights=values[keep], minlength=n_channels * length).astype(np.float64, copy=False)
    return rirs.reshape(n_channels, length)


@dataclass(frozen=True, eq=False)
class RoomResponse:
    """The true RIRs from one source to several microphones, and the paths behind them.

    Attributes
    ----------
    rirs : (M, L) array
        One RIR per microphone; amplitude gain / distance (1/m), sample k at time k / fs.
    images : ImageSources
        The image sources that made every arrival.
    delays_samples : (M, K) array
        Arrival of each image at each microphone, in samples.
    """

    rirs: NDArray[np.float64]
    images: ImageSources
    delays_samples: NDArray[np.float64]


def room_response(
    room: ShoeboxRoom,
    source: ArrayLike,
    microphones: ArrayLike,
    *,
    fs: float,
    c: float,
    n: int = 2,
    pulse: Pulse = Pulse.PETERSON,
    length: int | None = None,
) -> RoomResponse:
    """The image-source RIRs from `source` to every microphone (thesis section 2.3, A.2).

    Parameters
    ----------
    room : ShoeboxRoom
    source : (3,) array
        Loudspeaker position, world frame (m).
    microphones : (M, 3) array
        Microphone positions, world frame (m).
    fs : float
        Sample rate (Hz).
    c : float
        True speed of sound (m/s).
    n : int
        Image index range: (2n+1)^3 image sources.
    pulse : Pulse
    length : int, optional
        RIR length in samples; by default 3 samples past the last arrival's last tap.
    """
    fs = positive(fs, "the sample rate fs")
    c = positive(c, "the speed of sound c")
    mics = np.atleast_2d(finite_array(microphones, "microphone positions"))
    if mics.ndim != 2 or mics.shape[1] != 3:
        raise SimulationError(f"microphone positions must be an (M, 3) array, got shape {mics.shape}")
    for index, mic in enumerate(mics):
        if not room.contains(mic):
            raise SimulationError(
                f"microphone {index + 1} at {mic.tolist()} lies outside the room {room.dimensions.tolist()}"
            )
    images = image_sources(room, source, n)
    distances = images.distances_to(mics)  # (M, K)
    delays = distances * fs / c
    if length is None:
        length = int(np.ceil(delays.max())) + int(pulse_taps(pulse).max()) + 3
    elif int(length) != length or length <= 0:
        raise SimulationError(f"the RIR length must be a positive whole number of samples, got {length}")
    amplitudes = images.gains[None, :] / np.maximum(distances, 1e-9)
    rirs = render_rirs(delays, amplitudes, int(length), pulse)
    return RoomResponse(rirs=rirs, images=images, delays_samples=delays)
