"""Where a wall's direction error comes from when nothing but the room is there to blame:
random shoeboxes and poses rendered by the project's own image sources (to order 3, energy
absorption 0.2, pyroomacoustics' windowed-sinc arrivals) through a transducer chain, almost
without noise, each vertical wall's usable observation heard three ways:

- `full`: every arrival;
- `first-order`: the direct sound and the six first-order echoes only;
- `alone`: the direct sound and that wall's echo alone.

What `alone` leaves is the pulse model's own error against the chain's pulse; what `full`
adds is what the room's other arrivals put on its timing (through 300-8000 Hz its median
mostly from strong arrivals more than 8 samples away, its rare large errors from those within
a few samples: docs/development.md, session 22). Noise is not in it: these errors are the same at every listen from a pose,
so no number of listens averages them away. A band-limited exploration's map is turned about
the start by the information-weighted mean of its start walls' errors (docs/development.md,
session 22), which makes this the floor of its heading.

Printed: the median and RMS of the walls' azimuth errors each way, and the full error's
median over the alone one's.

    .venv/bin/python benchmarks/bench_timing_bias.py [POSES] [SEED] [broadband|LO-HI]
"""

from __future__ import annotations

import sys

import numpy as np

from frontend import WallObservation, observe_walls
from frontend.array import DEFAULT_ARRAY
from sim import Pose, ShoeboxRoom, transducers
from sim.engines import transducer_band
from sim.image_sources import ImageSources, image_sources
from sim.rir import Pulse, render_rirs

FS, C = DEFAULT_ARRAY.fs, DEFAULT_ARRAY.c
USABLE = 0.5  # the association's least first-order confidence
DELAY_SAMPLES = 40.0  # the arrivals start as pyroomacoustics' do
NOISE = 1e-4  # of the strongest sample: almost none, but a floor for the frontend to measure


def hear(images: ImageSources, microphones: np.ndarray, keep: np.ndarray, band: tuple[float, float] | None) -> list[WallObservation]:
    """What the frontend hears of the `keep` arrivals alone, through the chain `band`."""
    paths = images.distances_to(microphones)[:, keep]
    rirs = render_rirs(paths * FS / C + DELAY_SAMPLES, images.gains[keep][None, :] / paths, 8192, Pulse.SINC)
    if band is not None:
        rirs = transducer_band(rirs, FS, band)
    rirs = rirs + NOISE * np.max(np.abs(rirs)) * np.random.default_rng(0).normal(size=rirs.shape)
    return observe_walls(rirs, FS)


def azimuth_error_deg(observations: list[WallObservation], normals: np.ndarray, offsets: np.ndarray, wall: int) -> float | None:
    """The signed azimuth error of the usable observation of `wall` (robot frame), if heard."""
    for o in observations:
        if o.first_order_confidence < USABLE:
            continue
        angles = np.degrees(np.arccos(np.clip(normals @ o.normal, -1.0, 1.0)))
        if int(np.argmin(angles)) == wall and angles[wall] < 5.0 and abs(o.offset_m - offsets[wall]) < 0.1:
            true = normals[wall]
            return float(np.degrees(np.arctan2(true[0] * o.normal[1] - true[1] * o.normal[0], true @ o.normal)))
    return None


def main(poses: int, seed: int, band: tuple[float, float] | None) -> None:
    rng = np.random.default_rng(seed)
    errors: list[tuple[float, float, float]] = []
    for _ in range(poses):
        dimensions = rng.uniform((4.0, 3.0, 2.5), (10.0, 8.0, 4.0))
        pose = Pose(rng.uniform(1.0, dimensions[0] - 1.0), rng.uniform(1.0, dimensions[1] - 1.0),
                    rng.uniform(0.6, min(2.0, dimensions[2] - 0.6)), rng.uniform(-np.pi, np.pi))
        room = ShoeboxRoom(dimensions, np.sqrt(0.8))
        body = transducers(pose, DEFAULT_ARRAY)
        images = image_sources(room, body.source, 3)
        orders = images.orders
        normals = room.planes[:, :3] @ pose.rotation
        offsets = room.planes[:, :3] @ pose.position + room.planes[:, 3]
        full = hear(images, body.microphones, orders <= 3, band)
        first = hear(images, body.microphones, orders <= 1, band)
        for wall in range(4):  # the vertical walls: those the map's heading rests on
            heard = azimuth_error_deg(full, normals, offsets, wall)
            if heard is None:
                continue
            echo = (orders == 1) & (images.reflections[:, wall] == 1)
            alone = azimuth_error_deg(hear(images, body.microphones, (orders == 0) | echo, band), normals, offsets, wall)
            first_order = azimuth_error_deg(first, normals, offsets, wall)
            errors.append((heard, np.nan if first_order is None else first_order, np.nan if alone is None else alone))
    table = np.abs(np.array(errors)).reshape(-1, 3)
    chain = "broadband" if band is None else f"{band[0]:g}-{band[1]:g} Hz"
    print(f"{poses} poses (seed {seed}), {chain}: {len(table)} vertical walls heard usable")
    for name, column in zip(("full", "first-order", "alone"), table.T):
        print(f"  {name:12s} |azimuth error| median {np.nanmedian(column):.3f} deg, RMS {np.sqrt(np.nanmean(column**2)):.3f} deg"
              f" ({np.sum(np.isfinite(column))} heard)")
    print(f"  full over alone (medians): {np.nanmedian(table[:, 0]) / np.nanmedian(table[:, 2]):.2f}")


def _band(text: str) -> tuple[float, float] | None:
    if text == "broadband":
        return None
    low, high = (float(v) for v in text.split("-"))
    return low, high


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30, int(sys.argv[2]) if len(sys.argv) > 2 else 0,
         _band(sys.argv[3] if len(sys.argv) > 3 else "300-8000"))
