"""The world: shoebox rooms, image sources, RIRs, recordings and the robot's noisy wheels."""

from sim.errors import SimulationError
from sim.image_sources import ImageSources, image_sources
from sim.motion import MoveCommand, MoveOutcome, OdometryNoise, execute_move
from sim.recording import add_noise, periodic_recording, record
from sim.rir import Pulse, RoomResponse, render_rirs, room_response
from sim.robot import Pose, Transducers, transducers
from sim.room import WALL_NAMES, PolygonRoom, ShoeboxRoom

__all__ = [
    "WALL_NAMES",
    "ImageSources",
    "MoveCommand",
    "MoveOutcome",
    "OdometryNoise",
    "PolygonRoom",
    "Pose",
    "Pulse",
    "RoomResponse",
    "ShoeboxRoom",
    "SimulationError",
    "Transducers",
    "add_noise",
    "execute_move",
    "image_sources",
    "periodic_recording",
    "record",
    "render_rirs",
    "room_response",
    "transducers",
]
