"""Errors the simulator raises for bad scenarios."""

from frontend.errors import AcousticSlamError


class SimulationError(AcousticSlamError):
    """A scenario the simulator cannot run: a bad room, pose, signal or parameter."""
