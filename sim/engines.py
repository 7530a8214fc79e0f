"""The acoustic engines a simulated world can sound with: the built-in image-source model, and
pyroomacoustics' hybrid engine (image sources to a low order plus ray tracing for the diffuse
tail, frequency-dependent materials, air absorption), an independent simulator.

Both give RIRs in this project's time convention: sample k is k / fs after the loudspeaker
starts. pyroomacoustics centres every arrival `frac_delay_length // 2` (40) samples late and
high-passes its RIRs at 10 Hz; the delay is taken out here, the filter is kept (a real
loudspeaker passes no DC either).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from sim.errors import SimulationError
from sim.diffuse import diffuse_tail, eyring_rt60
from sim.rir import Pulse, pulse_taps, pulse_values, room_response
from sim.room import PolygonRoom, ShoeboxRoom


def transducer_band(rirs: NDArray[np.float64], fs: float, band_hz: tuple[float, float]) -> NDArray[np.float64]:
    """RIRs heard through a loudspeaker-and-microphone chain that passes `band_hz` (Hz): a
    causal 4th-order Butterworth band-pass, with the delay and ringing a real chain has."""
    from scipy.signal import butter, sosfilt

    low, high = band_hz
    if not (0.0 < low < high < fs / 2):
        raise SimulationError(f"--transducer-band must satisfy 0 < LO < HI < fs / 2 = {fs / 2:g} Hz, got {low:g},{high:g}")
    sos = butter(4, [low, high], btype="bandpass", fs=fs, output="sos")
    return sosfilt(sos, rirs, axis=-1)


class Engine(enum.Enum):
    """Which simulator a world sounds with."""

    BUILTIN = "builtin"
    PYROOMACOUSTICS = "pyroomacoustics"


class AcousticEngine(Protocol):
    """What a world needs of an engine: the RIRs between a loudspeaker and microphones."""

    def rirs(self, source: NDArray[np.float64], microphones: NDArray[np.float64], fs: float, c: float,
             length: int | None, rng: np.random.Generator) -> NDArray[np.float64]:
        """(M, length) RIRs, world-frame positions (m); `length` None: as long as they last;
        `rng` for an engine that draws (the ray tracer's rays)."""
        ...


@dataclass(frozen=True)
class BuiltinEngine:
    """McGovern's image sources (thesis A.2) drawn with Peterson's pulse (eq. 2.3) or another
    `pulse`, and, if `diffuse`, the diffuse tail of the orders they leave out (`sim.diffuse`)."""

    room: ShoeboxRoom
    image_order: int = 2
    pulse: Pulse = Pulse.PETERSON
    diffuse: bool = False

    def rirs(self, source: NDArray[np.float64], microphones: NDArray[np.float64], fs: float, c: float,
             length: int | None, rng: np.random.Generator) -> NDArray[np.float64]:
        """The (2n+1)^3 image sources' arrivals, gain r^order / distance; the diffuse tail
        drawn from `rng` (nothing drawn without it)."""
        rirs = room_response(self.room, source, microphones, fs=fs, c=c, n=self.image_order, pulse=self.pulse,
                             length=length).rirs
        if not self.diffuse:
            return rirs
        reflection = float(np.mean(self.room.reflection))
        if length is None:  # the tail lasts until it has fallen 60 dB
            rt60 = eyring_rt60(self.room.dimensions, 1.0 - reflection**2, c)
            rirs = np.pad(rirs, ((0, 0), (0, max(0, int(rt60 * fs) - rirs.shape[1]))))
        energy = float(np.sum(pulse_values(self.pulse, pulse_taps(self.pulse).astype(np.float64)) ** 2))
        return rirs + diffuse_tail(rirs.shape[0], rirs.shape[1], fs, c, self.room.dimensions, reflection,
                                   self.image_order, energy, rng)


@dataclass(frozen=True)
class HybridEngine:
    """pyroomacoustics 0.10's hybrid engine in a shoebox or in a floor plan extruded.

    Attributes
    ----------
    room : (3,) tuple or PolygonRoom
        The shoebox's dimensions (m), or a floor plan and height (pyroomacoustics'
        `Room.from_corners` and `extrude`).
    absorption : float
        Energy absorption of every wall (used unless `material` is given).
    scattering : float
        Energy scattering of every wall (the diffuse part the ray tracer carries).
    material : str or None
        A name from pyroomacoustics' materials database (frequency dependent), for every wall.
    image_order : int
        Image sources up to this order; the ray tracer does the rest.
    rays : int
        Rays traced per source (0: image sources only, no ray tracing).
    air_absorption : bool
    """

    room: tuple[float, float, float] | PolygonRoom
    absorption: float = 0.2
    scattering: float = 0.1
    material: str | None = None
    image_order: int = 3
    rays: int = 2000
    air_absorption: bool = True

    def rirs(self, source: NDArray[np.float64], microphones: NDArray[np.float64], fs: float, c: float,
             length: int | None, rng: np.random.Generator) -> NDArray[np.float64]:
        """The hybrid engine's RIRs, its 40-sample delay taken out, cut or padded to `length`;
        the ray tracer's rays drawn afresh from `rng` at every call."""
        import pyroomacoustics as pra

        seed = int(rng.integers(2**31))
        pra.random.seed(numpy=seed, libroom=seed)
        if self.material is not None:
            try:
                material = pra.Material(self.material)
            except (KeyError, ValueError, TypeError):
                raise SimulationError(f"unknown material {self.material!r}: see pyroomacoustics' materials database") from None
        else:
            material = pra.Material(energy_absorption=float(self.absorption), scattering=float(self.scattering))
        options = dict(fs=int(round(fs)), materials=material, max_order=int(self.image_order),
                       air_absorption=self.air_absorption, ray_tracing=self.rays > 0)
        if isinstance(self.room, PolygonRoom):
            room = pra.Room.from_corners(np.asarray(self.room.floor_plan).T, **options)
            room.extrude(self.room.height, materials=material)
        else:
            room = pra.ShoeBox(list(self.room), **options)
        room.set_sound_speed(float(c))
        if self.rays > 0:
            room.set_ray_tracing(receiver_radius=0.1, n_rays=int(self.rays), energy_thres=1e-6)
        room.add_source(np.asarray(source, dtype=np.float64))
        room.add_microphone_array(np.asarray(microphones, dtype=np.float64).T)
        room.compute_rir()
        delay = pra.constants.get("frac_delay_length") // 2
        channels = [np.asarray(room.rir[m][0], dtype=np.float64)[delay:] for m in range(len(microphones))]
        longest = max(len(h) for h in channels)
        size = longest if length is None else int(length)
        out = np.zeros((len(channels), size))
        for m, h in enumerate(channels):
            out[m, : min(size, len(h))] = h[:size]
        return out
