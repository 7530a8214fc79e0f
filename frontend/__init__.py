"""The robot's ears: MLS, deconvolution, echo peaks, virtual sources and wall planes."""

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError
from frontend.mls import deconvolve, deconvolve_hadamard, mls
from frontend.observe import FrontendMethod, WallObservation, observe_walls
from frontend.peaks import PeakMethod, Peaks, find_peaks

__all__ = [
    "DEFAULT_ARRAY",
    "AcousticSlamError",
    "ArrayGeometry",
    "FrontendMethod",
    "PeakMethod",
    "Peaks",
    "WallObservation",
    "deconvolve",
    "deconvolve_hadamard",
    "find_peaks",
    "mls",
    "observe_walls",
]
