"""Sweeps scale with workers: the same four-task sweep (two random rooms x two SNRs, 1000
steps each, MLS-15) on a local Dask cluster of one worker and of two, whole command timed.

    .venv/bin/python benchmarks/bench_sweep.py

Target on this two-core machine: two workers at least 1.7 x faster, and the reports the same.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def sweep(out: Path, workers: int) -> float:
    began = time.perf_counter()
    subprocess.run([sys.executable, "-m", "evaluation.cli", "sweep", "--rooms", "2", "--snr-db", "30,20", "--steps", "1000",
                    "--odometry-noise", "0.02,2", "--workers", str(workers), "--out", str(out)],
                   check=True, capture_output=True)
    return time.perf_counter() - began


def task_seconds(out: Path) -> float:
    """The tasks' own run times, summed."""
    return sum(json.loads(line)["report"]["wall_time_s"] for line in (out / "results.jsonl").read_text().splitlines())


def reports(out: Path) -> dict[int, dict]:
    by_id = {}
    for line in (out / "results.jsonl").read_text().splitlines():
        entry = json.loads(line)
        report = entry["report"]
        report.pop("timing_ms"), report.pop("wall_time_s")
        by_id[entry["task"]["id"]] = report
    return by_id


LOOP = "import time; t = time.perf_counter(); s = sum(i * i for i in range(20_000_000)); print(time.perf_counter() - t)"


def parallel_capacity() -> float:
    """How many CPU-bound processes' worth of work two side by side get done, measured now:
    2 x (a plain loop's time alone) / (its time with a twin beside it). 2.0 on two free cores."""
    alone = float(subprocess.run([sys.executable, "-c", LOOP], capture_output=True, text=True, check=True).stdout)
    twins = [subprocess.Popen([sys.executable, "-c", LOOP], stdout=subprocess.PIPE, text=True) for _ in range(2)]
    side_by_side = [float(p.communicate()[0]) for p in twins]
    return 2.0 * alone / (sum(side_by_side) / 2.0)


def main() -> None:
    capacity = parallel_capacity()
    print(f"this machine now: two CPU-bound processes side by side do {capacity:.2f} x the work of one "
          "(the bound on any two-worker speedup)")
    with tempfile.TemporaryDirectory() as scratch:
        one = sweep(Path(scratch) / "one", 1)
        two = sweep(Path(scratch) / "two", 2)
        same = reports(Path(scratch) / "one") == reports(Path(scratch) / "two")
        busy = task_seconds(Path(scratch) / "one"), task_seconds(Path(scratch) / "two")
    print(f"four tasks: one worker {one:.1f} s, two workers {two:.1f} s: {one / two:.2f} x faster "
          f"(target >= 1.7); reports identical: {same}")
    print(f"the tasks' own run times, summed: {busy[0]:.1f} s on one worker, {busy[1]:.1f} s on two "
          "(the rest is starting Python, the cluster and the workers' kernels, and the summary)")


if __name__ == "__main__":
    main()
