"""Shared helpers for frontend tests: true walls and image sources in the robot frame."""

import numpy as np

from frontend.mls import deconvolve, mls
from sim import Pose, ShoeboxRoom, record, room_response, transducers

FS = 44100.0
C = 343.0
MLS15 = mls(15)


def true_walls(room: ShoeboxRoom, pose: Pose):
    """The room's six planes in the robot frame: normals (6, 3) and offsets (6,)."""
    planes = room.planes
    return planes[:, :3] @ pose.rotation, planes[:, :3] @ pose.position + planes[:, 3]


def measured_rirs(room: ShoeboxRoom, pose: Pose, c: float = C):
    """The noiseless MLS-15 measurement at `pose`, deconvolved, and the true response."""
    body = transducers(pose)
    response = room_response(room, body.source, body.microphones, fs=FS, c=c, n=2)
    return deconvolve(record(response.rirs, MLS15), MLS15), response


def images_in_robot_frame(response, pose: Pose):
    return (response.images.positions - pose.position) @ pose.rotation


def match(observation, normals, offsets):
    """(wall index, angle error in degrees, offset error in m) of the nearest true wall."""
    angles = np.degrees(np.arccos(np.clip(normals @ observation.normal, -1.0, 1.0)))
    wall = int(np.argmin(angles))
    return wall, float(angles[wall]), float(observation.offset_m - offsets[wall])
