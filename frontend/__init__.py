"""The robot's ears: MLS, deconvolution, echo peaks, virtual sources and wall planes."""

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError
from frontend.mls import deconvolve, deconvolve_hadamard, mls
from frontend.observe import WallObservation, impulse_responses, observe_recording, observe_walls
from frontend.peaks import PeakMethod, Peaks, find_peaks
from frontend.settings import FrontendMethod, FrontendSettings

__all__ = [
    "DEFAULT_ARRAY",
    "AcousticSlamError",
    "ArrayGeometry",
    "FrontendMethod",
    "FrontendSettings",
    "PeakMethod",
    "Peaks",
    "WallObservation",
    "deconvolve",
    "deconvolve_hadamard",
    "find_peaks",
    "impulse_responses",
    "mls",
    "observe_recording",
    "observe_walls",
]
