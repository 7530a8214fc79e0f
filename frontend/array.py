"""The one definition of the robot's transducers: tetrahedral array and loudspeaker.

Robot frame (DESIGN.md): origin at the centre of the tetrahedron's base, x forward, y left,
z up. Microphone positions follow thesis section 3.2.2; the loudspeaker sits 0.15 m ahead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from frontend.errors import AcousticSlamError

SPEED_OF_SOUND_M_S = 343.0
SAMPLE_RATE_HZ = 44100.0
EDGE_M = 0.15


def tetrahedron_microphones(edge_m: float) -> NDArray[np.float64]:
    """Microphone positions M1..M4 of thesis section 3.2.2, shape (4, 3), robot frame.

    Parameters
    ----------
    edge_m : float
        Edge length a of the regular tetrahedron (m).
    """
    a = edge_m
    return np.array(
        [
            [0.0, 0.0, np.sqrt(6.0) / 3.0 * a],
            [-np.sqrt(3.0) / 3.0 * a, 0.0, 0.0],
            [np.sqrt(3.0) / 6.0 * a, a / 2.0, 0.0],
            [np.sqrt(3.0) / 6.0 * a, -a / 2.0, 0.0],
        ]
    )


@dataclass(frozen=True, eq=False)
class ArrayGeometry:
    """Microphones, loudspeaker and acquisition constants of the robot.

    Attributes
    ----------
    microphones : (4, 3) array
        Microphone positions in the robot frame (m).
    source : (3,) array
        Loudspeaker position in the robot frame (m).
    fs : float
        Sample rate (Hz).
    c : float
        Speed of sound assumed by the robot (m/s).
    """

    microphones: NDArray[np.float64] = field(
        default_factory=lambda: tetrahedron_microphones(EDGE_M)
    )
    source: NDArray[np.float64] = field(default_factory=lambda: np.array([0.15, 0.0, 0.0]))
    fs: float = SAMPLE_RATE_HZ
    c: float = SPEED_OF_SOUND_M_S

    def __post_init__(self) -> None:
        mics = np.array(self.microphones, dtype=np.float64)
        source = np.array(self.source, dtype=np.float64)
        if mics.ndim != 2 or mics.shape[1] != 3 or mics.shape[0] < 4:
            raise AcousticSlamError(
                f"the array needs at least four microphones as an (M, 3) array, got shape {mics.shape}"
            )
        if source.shape != (3,):
            raise AcousticSlamError(f"the loudspeaker position must be 3 numbers, got shape {source.shape}")
        if not (np.all(np.isfinite(mics)) and np.all(np.isfinite(source))):
            raise AcousticSlamError("array geometry contains NaN or inf")
        if not (np.isfinite(self.fs) and self.fs > 0):
            raise AcousticSlamError(f"the sample rate must be positive, got fs = {self.fs}")
        if not (np.isfinite(self.c) and self.c > 0):
            raise AcousticSlamError(f"the speed of sound must be positive, got c = {self.c}")
        mics.setflags(write=False)
        source.setflags(write=False)
        object.__setattr__(self, "microphones", mics)
        object.__setattr__(self, "source", source)

    @property
    def n_microphones(self) -> int:
        """How many microphones the array has."""
        return int(self.microphones.shape[0])

    @property
    def aperture_m(self) -> float:
        """Largest distance between two microphones (m): the grouping window of eq. 3.1."""
        diff = self.microphones[:, None, :] - self.microphones[None, :, :]
        return float(np.max(np.linalg.norm(diff, axis=-1)))

    @property
    def direct_distances_m(self) -> NDArray[np.float64]:
        """Loudspeaker-to-microphone distances (m), one per microphone."""
        return np.linalg.norm(self.microphones - self.source, axis=1)

    @property
    def body_radius_m(self) -> float:
        """Horizontal radius of the smallest circle about the origin holding every transducer."""
        points = np.vstack([self.microphones, self.source])
        return float(np.max(np.linalg.norm(points[:, :2], axis=1)))


DEFAULT_ARRAY = ArrayGeometry()
