"""Sweeps scale with workers: the same four-task sweep (two random rooms x two SNRs, 400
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
    subprocess.run([sys.executable, "-m", "evaluation.cli", "sweep", "--rooms", "2", "--snr-db", "30,20", "--steps", "400",
                    "--odometry-noise", "0.02,2", "--workers", str(workers), "--out", str(out)],
                   check=True, capture_output=True)
    return time.perf_counter() - began


def reports(out: Path) -> dict[int, dict]:
    by_id = {}
    for line in (out / "results.jsonl").read_text().splitlines():
        entry = json.loads(line)
        report = entry["report"]
        report.pop("timing_ms"), report.pop("wall_time_s")
        by_id[entry["task"]["id"]] = report
    return by_id


def main() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        one = sweep(Path(scratch) / "one", 1)
        two = sweep(Path(scratch) / "two", 2)
        same = reports(Path(scratch) / "one") == reports(Path(scratch) / "two")
    print(f"four tasks: one worker {one:.1f} s, two workers {two:.1f} s: {one / two:.2f} x faster "
          f"(target >= 1.7); reports identical: {same}")


if __name__ == "__main__":
    main()
