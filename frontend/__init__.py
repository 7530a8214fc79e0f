"""The robot's ears: MLS, deconvolution, echo peaks, virtual sources and wall planes."""

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError
from frontend.mls import deconvolve, deconvolve_hadamard, mls
from frontend.observe import ExcitationSignal, WallObservation, impulse_responses, observe_recording, observe_walls
from frontend.peaks import PeakMethod, Peaks, find_peaks
from frontend.settings import FrontendMethod, FrontendSettings
from frontend.sweep import Sweep, exponential_sweep

__all__ = [
    "DEFAULT_ARRAY",
    "ExcitationSignal",
    "AcousticSlamError",
    "ArrayGeometry",
    "FrontendMethod",
    "FrontendSettings",
    "PeakMethod",
    "Peaks",
    "Sweep",
    "WallObservation",
    "deconvolve",
    "deconvolve_hadamard",
    "exponential_sweep",
    "find_peaks",
    "impulse_responses",
    "mls",
    "observe_recording",
    "observe_walls",
]
