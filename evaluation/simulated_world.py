"""The simulator behind slam's World protocol: a robot in a room."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.signal import fftconvolve

from frontend import ExcitationSignal, Sweep
from frontend.array import ArrayGeometry
from sim import (MoveCommand, OdometryNoise, Pose, Pulse, ShoeboxRoom, SimulationError, add_noise, execute_move, record,
                 transducers)
from sim.engines import AcousticEngine, BuiltinEngine, transducer_band
from sim.loudspeaker import distorted
from sim.recording import fold_to_period
from sim.room import Room
from slam.geometry import PlanarMotion


class SimulatedWorld:
    """Records what the microphones would hear at the true pose and drives with noisy wheels.

    `excitation=None` hands back the true RIRs (the ideal excitation)."""

    def __init__(
        self,
        room: Room,
        start: Pose,
        array: ArrayGeometry,
        *,
        excitation: ExcitationSignal,
        snr_db: float | None,
        odometry_noise: OdometryNoise,
        rng: np.random.Generator,
        image_order: int = 2,
        pulse: Pulse = Pulse.PETERSON,
        engine: AcousticEngine | None = None,
        band_hz: tuple[float, float] | None = None,
        latency_samples: int = 0,
        microphone_error_m: float = 0.0,
        speed_of_sound: float | None = None,
        loudspeaker_distortion: float | None = None,
    ):
        self.room = room
        self.array = array
        self.truth: list[Pose] = [start]
        self.collisions = 0
        self._excitation = excitation
        self._snr_db = snr_db
        self._noise = odometry_noise
        self._rng = rng
        if engine is None:
            if not isinstance(room, ShoeboxRoom):
                raise SimulationError("a room that is not a box needs an engine that is not the built-in one")
            engine = BuiltinEngine(room, image_order, pulse)
        self._engine = engine
        self._band = band_hz
        self._latency = int(latency_samples)
        # what the loudspeaker radiates when driven with the excitation
        self._played: NDArray[np.float64] | None = None
        if isinstance(excitation, Sweep):
            self._played = excitation.signal
        elif excitation is not None:
            self._played = excitation
        if self._played is not None and loudspeaker_distortion is not None:
            self._played = distorted(self._played, array.fs, loudspeaker_distortion, periodic=not isinstance(excitation, Sweep))
        self._c = array.c if speed_of_sound is None else float(speed_of_sound)
        # where the microphones really are: off their nominal places by a fixed error, drawn once
        self._microphone_error = rng.normal(0.0, microphone_error_m, (array.n_microphones, 3)) if microphone_error_m > 0 else None

    @property
    def pose(self) -> Pose:
        """The robot's true pose now."""
        return self.truth[-1]

    def measure(self) -> NDArray[np.float64]:
        """What the four microphones record at the true pose: one period of the excitation
        through the room (the RIRs themselves for the ideal excitation), (4, N). A response
        longer than the period folds onto it, as a periodic measurement does."""
        body = transducers(self.pose, self.array)
        microphones = body.microphones
        if self._microphone_error is not None:
            c, s = np.cos(self.pose.heading), np.sin(self.pose.heading)
            microphones = microphones + self._microphone_error @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        period = None if self._excitation is None or isinstance(self._excitation, Sweep) else self._excitation.size
        length = period if isinstance(self._engine, BuiltinEngine) else None
        rirs = self._engine.rirs(body.source, microphones, self.array.fs, self._c, length, self._rng)
        if self._band is not None:
            rirs = transducer_band(rirs, self.array.fs, self._band)
        if self._latency:  # the recording starts late: every arrival comes that many samples later
            rirs = np.concatenate([np.zeros((rirs.shape[0], self._latency)), rirs], axis=1)
        if isinstance(self._excitation, Sweep):  # played once: the sweep and the room's tail
            assert self._played is not None
            heard = fftconvolve(rirs, self._played[None, :], axes=1)
            return heard if self._snr_db is None else add_noise(heard, self._snr_db, self._rng)
        if period is not None:
            rirs = fold_to_period(rirs, period)
        return record(rirs, self._played, snr_db=self._snr_db, rng=self._rng)

    def move(self, forward_m: float, turn_rad: float) -> PlanarMotion:
        """Turn, then drive, with the wheels' errors; returns what the odometry reports."""
        outcome = execute_move(self.room, self.pose, MoveCommand(forward_m, turn_rad), self._noise, self._rng, self.array)
        self.truth.append(outcome.pose)
        self.collisions += int(outcome.collided)
        return PlanarMotion.turn_then_drive(outcome.odometry.forward_m, outcome.odometry.turn_rad)

    def truth_array(self) -> NDArray[np.float64]:
        """The true poses so far, (K, 4): x, y, z, heading."""
        return np.array([[p.x, p.y, p.z, p.heading] for p in self.truth])
