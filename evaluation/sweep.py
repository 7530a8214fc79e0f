"""`acoustic-slam sweep`: many rooms, noise draws and settings, run on Dask distributed.

A sweep is a grid: `--rooms N` random shoeboxes (or `--datasets FILE...`) x `--seeds K` noise
draws x every `--snr-db` x every `--odometry-noise` x every value of every `--set KEY=V1,V2`.
Each grid cell is a task of plain data (a settings tree as a dict, and a dataset path where
there is one) run by `run_task` on a worker, which returns plain data (the report): GTSAM
objects never cross a process. Every task draws from its own seed, so a sweep gives the same
reports whatever the number of workers.

Results are appended to `OUT/results.jsonl` as they come, one line a task (`{"task", "report"}`
or `{"task", "error"}`), each written whole and synced; a rerun with the same OUT skips the
tasks it finds there. `OUT/summary.json` (median and p90 of every metric, per backend and grid
point) and `OUT/summary.png` are written when the sweep ends.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.output import MANIFEST, PROGRAM, read_manifest
from evaluation.settings import Settings, apply_overrides, setting_keys, to_dict
from frontend.errors import AcousticSlamError

RESULTS = "results.jsonl"
PLAN = "sweep.json"
SUMMARY = "summary.json"
FIGURE = "summary.png"
#: The random rooms of a sweep: sides (m), heights (m), and the start's distance from the walls.
SIDES_M = (3.0, 15.0)
HEIGHTS_M = (2.5, 10.0)
WALL_MARGIN_M = 1.0
METRICS = ("map_rms_m", "ate_rmse_m", "wall_offset_rmse_m", "wall_angle_rmse_deg", "walls_found", "false_walls")
ALIGNED_METRICS = ("ate_rmse_m", "wall_offset_rmse_m", "wall_angle_rmse_deg")
PLANNER_METRICS = ("min_clearance_m", "collisions", "perimeter_coverage")


@dataclass(frozen=True)
class SweepGrid:
    """What varies in a sweep; every combination is a task."""

    rooms: int
    seeds: int
    snr_db: tuple[float | None, ...]
    odometry_noise: tuple[tuple[float, float], ...]
    sets: tuple[tuple[str, tuple[Any, ...]], ...]  # (dotted key, values)
    datasets: tuple[str, ...] = ()


def random_room(rng: np.random.Generator) -> dict[str, Any]:
    """A shoebox with sides of 3 to 15 m and a height of 2.5 to 10 m, a start at least 1 m
    from every wall (and from the floor and ceiling) and a heading, as scenario keys."""
    dimensions = rng.uniform(*SIDES_M, 3)
    dimensions[2] = rng.uniform(*HEIGHTS_M)
    start = rng.uniform(WALL_MARGIN_M, dimensions - WALL_MARGIN_M)
    return {"room": [round(float(v), 3) for v in dimensions], "start": [round(float(v), 3) for v in start],
            "heading_deg": round(float(rng.uniform(-180.0, 180.0)), 2)}


def plan_tasks(base: Settings, grid: SweepGrid, seed: int, synthesize_odometry: bool = False) -> list[dict[str, Any]]:
    """Every task of the sweep, in a fixed order: plain dicts with an `id`, what varies in
    it, and the whole settings tree it runs with (a dataset path where there is one, whose
    odometry is synthesized from its poses if `synthesize_odometry`)."""
    if grid.seeds < 1 or not grid.snr_db or not grid.odometry_noise or any(not values for _, values in grid.sets):
        raise AcousticSlamError("the sweep's grid is empty: every list needs at least one value")
    if not grid.datasets and grid.rooms < 1:
        raise AcousticSlamError("the sweep's grid is empty: give --rooms N (N >= 1) or --datasets FILE ...")
    known = set(setting_keys())
    for key, _ in grid.sets:
        if key not in known:
            raise AcousticSlamError(f"--set {key}: no such setting (acoustic-slam config lists them)")
    rng = np.random.default_rng(seed)
    places: list[dict[str, Any]] = [{"dataset": path} for path in grid.datasets] or [
        {"room_index": r, **random_room(rng)} for r in range(grid.rooms)
    ]
    keys = [key for key, _ in grid.sets]
    tasks: list[dict[str, Any]] = []
    for (number, place), draw, snr, noise, values in itertools.product(
        enumerate(places), range(grid.seeds), grid.snr_db, grid.odometry_noise, itertools.product(*(v for _, v in grid.sets))
    ):
        varied: dict[str, Any] = {"scenario.snr_db": snr, "scenario.odometry_noise": list(noise), **dict(zip(keys, values))}
        room = {f"scenario.{k}": v for k, v in place.items() if k in ("room", "start", "heading_deg")}
        # one noise draw per place and draw number, the same at every grid point: paired comparisons
        noise_seed = int(np.random.default_rng([seed, number, draw]).integers(2**31))
        settings = apply_overrides(base, {**room, **varied, "scenario.seed": noise_seed})
        tasks.append({
            "id": len(tasks), "place": place, "draw": draw, "grid": varied,
            "settings": to_dict(settings),
            **({"dataset": place["dataset"], "synthesize_odometry": synthesize_odometry} if "dataset" in place else {}),
        })
    return tasks


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """One task, on a worker: plain data in (the task), plain data out (its report)."""
    from evaluation.explore import run_exploration
    from evaluation.settings import apply_mapping

    settings = apply_mapping(Settings(), task["settings"])
    if "dataset" in task:
        from evaluation.replay import replay

        return replay(Path(task["dataset"]), settings, odometry_given=task["synthesize_odometry"]).report()
    return run_exploration(settings).report()


def warm_up() -> bool:
    """Load every compiled kernel in this worker once (numba's cache), before any task."""
    from evaluation.explore import run_exploration
    from evaluation.settings import Scenario

    run_exploration(Settings(Scenario(room=(4.0, 3.0, 2.5), start=(1.2, 1.2, 1.0), steps=2, snr_db=30.0)))
    return True


def plan_digest(tasks: Sequence[dict[str, Any]]) -> str:
    """A fingerprint of a sweep's tasks: a rerun resumes only the same sweep."""
    return hashlib.sha256(json.dumps(tasks, sort_keys=True).encode()).hexdigest()


def prepare_out(out: Path, tasks: Sequence[dict[str, Any]]) -> set[int]:
    """Make OUT ready for this sweep and return the ids of the tasks already done there.

    A new or empty OUT becomes this sweep's; an OUT holding this same sweep is resumed (a
    torn last line, from a kill mid-write, is cut off first); anything else is refused."""
    out = Path(out)
    digest = plan_digest(tasks)
    if out.exists() and not out.is_dir():
        raise AcousticSlamError(f"--out {out} exists and is not a directory: choose a new or empty directory")
    if out.is_dir() and any(out.iterdir()):
        manifest = read_manifest(out)
        plan_path = out / PLAN
        if manifest is None or not plan_path.is_file():
            raise AcousticSlamError(f"--out {out} is not empty and holds no sweep of {PROGRAM}: choose a new or empty directory")
        try:
            earlier = json.loads(plan_path.read_text()).get("digest")
        except (OSError, ValueError, AttributeError):
            earlier = None
        if earlier != digest:
            raise AcousticSlamError(f"--out {out} holds another sweep's results: choose a new directory, or rerun that sweep")
        return _finished(out / RESULTS)
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write_whole(out / PLAN, json.dumps({"digest": digest, "tasks": tasks}, indent=1))
        _write_whole(out / MANIFEST, json.dumps({"program": PROGRAM, "command": "sweep", "files": {
            name: [] for name in (PLAN, RESULTS, SUMMARY, FIGURE)}}, indent=1))
    except OSError as exc:
        raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return set()


def _write_whole(path: Path, text: str) -> None:
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    os.replace(partial, path)


def _finished(results: Path) -> set[int]:
    """The task ids with a line in results.jsonl; a last line without its newline (a kill
    mid-write) is cut off."""
    if not results.exists():
        return set()
    data = results.read_bytes()
    complete = data[: data.rfind(b"\n") + 1]
    if len(complete) != len(data):
        with results.open("r+b") as stream:
            stream.truncate(len(complete))
    done = set()
    for line in complete.decode().splitlines():
        if line.strip():
            done.add(int(json.loads(line)["task"]["id"]))
    return done


def append_result(results: Path, line: dict[str, Any]) -> None:
    """One task's line, written with one call and synced, so a kill leaves whole lines."""
    text = json.dumps(line) + "\n"
    with results.open("a") as stream:
        stream.write(text)
        stream.flush()
        os.fsync(stream.fileno())


def run_sweep(tasks: list[dict[str, Any]], out: Path, *, workers: int = 2, scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run the tasks not yet in OUT on Dask and summarise every task's result.

    Parameters
    ----------
    tasks : list of dict
        From `plan_tasks`.
    out : Path
        The sweep's directory (`prepare_out` rules).
    workers : int
        Worker processes of the local cluster (one thread each), without `scheduler`.
    scheduler : str, optional
        The address of a running Dask scheduler (tcp://HOST:PORT) to use instead.
    progress : callable, optional
        Called with (done, total) as tasks finish.

    Returns
    -------
    dict
        The summary written to OUT/summary.json.
    """
    from distributed import Client, LocalCluster, as_completed

    done = prepare_out(out, tasks)
    remaining = [task for task in tasks if task["id"] not in done]
    results = Path(out) / RESULTS
    if remaining:
        try:
            if scheduler is None:
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")  # any free port
                client = Client(cluster)
            else:
                cluster, client = None, Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise AcousticSlamError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
        try:
            client.run(warm_up)
            futures = {client.submit(run_task, task, pure=False, key=f"acoustic-slam-task-{plan_digest([task])[:12]}"): task
                       for task in remaining}
            count = len(done)
            for future in as_completed(futures):
                task = futures[future]
                try:
                    line = {"task": _task_line(task), "report": future.result()}
                except Exception as exc:  # a failed or crashed task is recorded; the sweep goes on
                    line = {"task": _task_line(task), "error": f"{type(exc).__name__}: {exc}"}
                append_result(results, line)
                count += 1
                if progress is not None:
                    progress(count, len(tasks))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    summary = summarise(results)
    _write_whole(Path(out) / SUMMARY, json.dumps(summary, indent=1))
    plot_summary(Path(out) / FIGURE, summary)
    return summary


def _task_line(task: dict[str, Any]) -> dict[str, Any]:
    """What results.jsonl says of a task (its settings are in sweep.json)."""
    return {key: task[key] for key in ("id", "place", "draw", "grid")}


def grid_label(grid: dict[str, Any]) -> str:
    """A grid point as text: `snr_db=30.0, odometry_noise=[0.02, 2.0], ...`."""
    return ", ".join(f"{key.split('.')[-1]}={value}" for key, value in grid.items())


def summarise(results: Path) -> dict[str, Any]:
    """Median and p90 of every metric per backend and grid point, over the rooms and draws."""
    groups: dict[str, dict[str, list[float]]] = {}
    failed = 0
    lines = [json.loads(line) for line in results.read_text().splitlines() if line.strip()] if results.exists() else []
    for line in lines:
        if "error" in line:
            failed += 1
            continue
        label = grid_label(line["task"]["grid"])
        report = line["report"]
        for backend, scores in report["backends"].items():
            for metric in METRICS:
                if scores.get(metric) is not None:
                    groups.setdefault(label, {}).setdefault(f"{backend}.{metric}", []).append(float(scores[metric]))
            aligned = scores.get("aligned") or {}  # the same once the trajectory is aligned to the truth
            for metric in ALIGNED_METRICS:
                if aligned.get(metric) is not None:
                    groups.setdefault(label, {}).setdefault(f"{backend}.aligned.{metric}", []).append(float(aligned[metric]))
        for metric in PLANNER_METRICS:
            if report["planner"].get(metric) is not None:
                groups.setdefault(label, {}).setdefault(f"planner.{metric}", []).append(float(report["planner"][metric]))
    points = {
        label: {key: {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "n": len(v)}
                for key, v in sorted(values.items())}
        for label, values in groups.items()
    }
    return {"tasks": len(lines), "failed": failed, "grid_points": points}


def plot_summary(path: Path, summary: dict[str, Any]) -> None:
    """Median and p90 of the main metrics per backend across the grid points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(summary["grid_points"])
    shown = ("map_rms_m", "ate_rmse_m", "walls_found", "false_walls")
    figure, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.6 + 0.25 * len(labels)), squeeze=False)
    backends = sorted({key.split(".")[0] for point in summary["grid_points"].values() for key in point} - {"planner"})
    for ax, metric in zip(axes[0], shown):
        for offset, backend in enumerate(backends):
            medians = [summary["grid_points"][g].get(f"{backend}.{metric}", {}).get("median", np.nan) for g in labels]
            p90 = [summary["grid_points"][g].get(f"{backend}.{metric}", {}).get("p90", np.nan) for g in labels]
            y = np.arange(len(labels)) + 0.2 * (offset - (len(backends) - 1) / 2)
            ax.errorbar(medians, y, xerr=[np.zeros(len(y)), np.maximum(np.subtract(p90, medians), 0)], fmt="o",
                        capsize=2, label=backend)
        ax.set_yticks(np.arange(len(labels)), labels if ax is axes[0][0] else [""] * len(labels), fontsize=7)
        ax.set_xlabel(metric + " (median, bar to p90)")
        if metric.endswith("_m"):
            ax.set_xscale("symlog", linthresh=1e-4)  # millimetres to metres; zero allowed
        ax.set_xlim(left=0.0 if metric.endswith("_m") else -0.5)
    axes[0][0].legend(fontsize=7)
    figure.suptitle(f"sweep: {summary['tasks']} tasks, {summary['failed']} failed")
    figure.tight_layout()
    partial = path.with_name(f".{path.name}.partial.png")
    figure.savefig(partial, dpi=120)
    plt.close(figure)
    os.replace(partial, path)


def parse_values(text: str) -> tuple[Any, ...]:
    """`--set KEY=V1,V2`'s values: numbers and true/false as JSON reads them, anything else
    as a word (an enum's value); each is checked against its key when the tree is built."""
    values = []
    for item in text.split(","):
        item = item.strip()
        try:
            values.append(json.loads(item))
        except ValueError:
            values.append(item)
    return tuple(values)
