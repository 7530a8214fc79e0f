"""Pictures and files of a run: the map seen from above, the map as it grew, a PLY cloud."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only, no screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from evaluation.scoring import place_points  # noqa: E402

if TYPE_CHECKING:
    from evaluation.result import BackendRun, FirstStep
    from sim.room import Room
    from evaluation.thesis_tables import PeakFit

COLOURS = {"factor_graph": "tab:blue", "ekf": "tab:green", "dead_reckoning": "tab:red"}
#: The thesis's Figures 4.2-4.8 show the map after these many steps.
THESIS_STEPS = (1, 10, 50, 150, 300, 500, 1000)


def _room(axes, room: Room | None) -> None:
    """The true walls from above (none drawn for a dataset without a room)."""
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    if room is None:
        return
    corners = np.vstack([room.floor_plan, room.floor_plan[:1]])
    axes.plot(corners[:, 0], corners[:, 1], color="black", linewidth=1.0, label="true walls")
    low, high = room.floor_plan.min(axis=0), room.floor_plan.max(axis=0)
    axes.set_xlim(low[0] - 0.5, high[0] + 0.5)
    axes.set_ylim(low[1] - 0.5, high[1] + 0.5)


def _seen_from_above(points: NDArray[np.float64], height: float) -> NDArray[np.float64]:
    """The map points on walls (near the robot's height): floor and ceiling points would
    fall on the robot's own path in a view from above."""
    return points[np.abs(points[:, 2] - height) < 1.0] if points.size else points.reshape(-1, 3)


def plot_map(path: Path, room: Room | None, truth: NDArray[np.float64], runs: Sequence[BackendRun]) -> None:
    """Map points and trajectories of every backend over the true room, from above."""
    figure, axes = plt.subplots(figsize=(8.5, 6))
    _room(axes, room)
    axes.plot(truth[:, 0], truth[:, 1], color="black", linestyle="--", linewidth=0.8, label="true path")
    # the first run (the one that steered) is drawn last, on top of the others
    for layer, run in enumerate(reversed(list(runs))):
        points = _seen_from_above(place_points(run.pose_index, run.wall_points, run.poses), truth[0, 2])
        colour = COLOURS.get(run.name, "tab:gray")
        axes.scatter(points[:, 0], points[:, 1], s=3, color=colour, zorder=2 + layer, label=f"{run.name} map")
        axes.plot(run.poses[:, 0], run.poses[:, 1], color=colour, linewidth=0.8, alpha=0.7, zorder=2 + layer, label=f"{run.name} path")
        _walls(axes, run, colour)
    if room is None:  # no room to frame the map: the paths and points do
        axes.autoscale(enable=False)
    axes.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(figure)


def _walls(axes, run: BackendRun, colour: str) -> None:
    """A backend's vertical walls as segments where they were heard, each with a band of
    +-2 standard deviations of its offset (too narrow to see when the map is good)."""
    drawn = False
    for patch in run.patches() if run.walls.size else []:
        segment = patch.segment
        if segment is None:
            continue
        axes.plot(segment[:, 0], segment[:, 1], color=colour, linewidth=2.0, alpha=0.9, solid_capstyle="butt",
                  label=None if drawn else f"{run.name} walls")
        drawn = True
        sigma = patch.sigma[0]
        if np.isfinite(sigma) and sigma > 0:
            normal = patch.plane[:2] / np.linalg.norm(patch.plane[:2])
            band = np.vstack([segment + 2 * sigma * normal, segment[::-1] - 2 * sigma * normal])
            axes.fill(band[:, 0], band[:, 1], color=colour, alpha=0.25, linewidth=0)


def plot_map_steps(path: Path, room: Room | None, run: BackendRun) -> None:
    """The map after 1, 10, 50, 150, 300, 500 and 1000 steps (thesis Figures 4.2-4.8)."""
    poses = run.poses
    steps = [s for s in THESIS_STEPS if s <= poses.shape[0] - 1] or [poses.shape[0] - 1]
    figure, grid = plt.subplots(1, len(steps), figsize=(3 * len(steps), 3.2))
    for axes, step in zip(np.atleast_1d(grid), steps):
        _room(axes, room)
        seen = run.pose_index < step
        points = _seen_from_above(place_points(run.pose_index[seen], run.wall_points[seen], poses), poses[0, 2])
        if points.size:
            axes.scatter(points[:, 0], points[:, 1], s=2, color=COLOURS.get(run.name, "tab:gray"))
        axes.plot(poses[:step, 0], poses[:step, 1], color="black", linewidth=0.6)
        axes.set_title(f"{step} step{'s' if step > 1 else ''}")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_rir(path: Path, step: FirstStep) -> None:
    """The first measurement's RIRs, one panel per microphone, with the arrivals the frontend
    detected and the true first-order arrivals marked (as thesis Figure 2.2)."""
    channels = step.rirs.shape[0]
    marks = [step.detected.reshape(-1)] + ([] if step.true is None else [step.true.reshape(-1)])
    last = max([float(np.max(m)) for m in marks if m.size] + [200.0])
    end = min(step.rirs.shape[1], int(last * 1.15) + 20)
    time_ms = np.arange(end) / step.fs * 1e3
    figure, axes = plt.subplots(channels, 1, figsize=(8, 1.6 * channels + 0.6), sharex=True, squeeze=False)
    for channel, ax in enumerate(axes[:, 0]):
        ax.plot(time_ms, step.rirs[channel, :end], color="black", linewidth=0.6)
        # the echoes, not the direct sound, set the scale (the direct sound is clipped)
        after = int(np.argmax(np.abs(step.rirs[channel, :end]))) + 10
        echoes = np.max(np.abs(step.rirs[channel, after:end])) if after < end else 0.0
        if echoes > 0:
            ax.set_ylim(-1.3 * echoes, 1.3 * echoes)
        if step.true is not None:
            for t in step.true[:, channel]:
                ax.axvline(t / step.fs * 1e3, color="tab:green", linewidth=0.8, alpha=0.6)
        for t in step.detected[:, channel]:
            ax.axvline(t / step.fs * 1e3, color="tab:red", linewidth=0.8, linestyle="--")
        ax.set_ylabel(f"mic {channel + 1}")
    axes[0, 0].set_title("first measurement (direct sound clipped): detected arrivals (red, dashed), "
                         "true first-order echoes (green)", fontsize=9)
    axes[-1, 0].set_xlabel("time after the excitation (ms)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


#: The animation shows at most this many frames (a frame every few steps) at this rate.
MAX_FRAMES = 100
FRAMES_PER_SECOND = 10


def animate_exploration(path: Path, room: Room | None, truth: NDArray[np.float64],
                        run: BackendRun) -> int:
    """exploration.gif: the steering backend's map growing and the robot moving (true path
    dashed, estimated path and map points in its colour), a frame every few steps. Returns
    the number of frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    poses = run.poses
    every = max(1, -(-poses.shape[0] // MAX_FRAMES))
    steps = list(range(0, poses.shape[0], every))
    if steps[-1] != poses.shape[0] - 1:
        steps.append(poses.shape[0] - 1)
    colour = COLOURS.get(run.name, "tab:gray")
    points = place_points(run.pose_index, run.wall_points, poses)
    figure, axes = plt.subplots(figsize=(5, 5))
    _room(axes, room)
    if room is None:
        margin = 1.0
        axes.set_xlim(poses[:, 0].min() - margin, poses[:, 0].max() + margin)
        axes.set_ylim(poses[:, 1].min() - margin, poses[:, 1].max() + margin)
    cloud = axes.scatter([], [], s=3, color=colour)
    true_path, = axes.plot([], [], color="black", linestyle="--", linewidth=0.8)
    path_line, = axes.plot([], [], color=colour, linewidth=1.0)
    robot, = axes.plot([], [], marker="o", color=colour)
    title = axes.set_title("")

    def frame(step: int):
        seen = _seen_from_above(points[run.pose_index <= step], truth[0, 2])
        cloud.set_offsets(seen[:, :2] if seen.size else np.zeros((0, 2)))
        true_path.set_data(truth[: step + 1, 0], truth[: step + 1, 1])
        path_line.set_data(poses[: step + 1, 0], poses[: step + 1, 1])
        robot.set_data([poses[step, 0]], [poses[step, 1]])
        title.set_text(f"{run.name}: step {step}")
        return cloud, true_path, path_line, robot, title

    FuncAnimation(figure, frame, frames=steps, blit=False).save(path, writer=PillowWriter(fps=FRAMES_PER_SECOND))
    plt.close(figure)
    return len(steps)


def plot_peak_fits(path: Path, quadratic: PeakFit, default: PeakFit) -> None:
    """figure_4_16.png: one echo timed by the thesis's parabola and by this project's pulse
    fit, with the true arrival (as thesis Figure 4.16)."""
    figure, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=False)
    for ax, fit, name, colour in ((axes[0], quadratic, "thesis: quadratic fit", "tab:red"),
                                  (axes[1], default, "this project: pulse fit", "tab:blue")):
        ax.stem(fit.samples, fit.values, linefmt="k-", markerfmt="ko", basefmt=" ")
        ax.plot(fit.curve_samples, fit.curve, color=colour, linewidth=1.2, label=name)
        ax.axvline(fit.true_time, color="tab:green", linewidth=1.0, label=f"true arrival {fit.true_time:.3f}")
        ax.axvline(fit.estimate, color=colour, linestyle="--", linewidth=1.0,
                   label=f"estimate {fit.estimate:.3f} ({fit.estimate - fit.true_time:+.1e})")
        ax.set_xlabel("sample")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("RIR (direct sound = 1)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
