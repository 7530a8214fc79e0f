"""The robot's ears: MLS, deconvolution, echo peaks, virtual sources and wall planes."""

from frontend.array import DEFAULT_ARRAY, ArrayGeometry
from frontend.errors import AcousticSlamError

__all__ = ["DEFAULT_ARRAY", "AcousticSlamError", "ArrayGeometry"]
