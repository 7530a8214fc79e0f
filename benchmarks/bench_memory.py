"""Peak memory of a long run: `explore --backend factor-graph --excitation ideal
--odometry-noise 0.02,2` at 1000, 10 000 and 50 000 steps (50 000 steps are ten hours of a
robot's time), each in a fresh process, with the backend's median update time.

    .venv/bin/python benchmarks/bench_memory.py [STEPS ...]

Target: 50 000 steps stay under 500 MB resident, and memory grows by far less than a
kilobyte a step.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, resource, sys
from pathlib import Path
from evaluation.explore import explore
from evaluation.settings import Scenario, Settings
scenario = Scenario(steps=int(sys.argv[1]), backend="factor-graph", excitation="ideal", odometry_noise=(0.02, 2.0), seed=1)
result = explore(Settings(scenario), Path(sys.argv[2]))
print(json.dumps({"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "backend_ms": result.report()["timing_ms"]["backend"]["median"],
                  "wall_time_s": result.wall_time_s}))
"""


def main(steps: list[int]) -> None:
    rows = []
    for count in steps:
        with tempfile.TemporaryDirectory() as scratch:
            done = subprocess.run([sys.executable, "-c", CHILD, str(count), str(Path(scratch) / "run")],
                                  capture_output=True, text=True, check=True)
        figures = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append((count, figures))
        print(f"{count:6d} steps: peak resident {figures['peak_mb']:.0f} MB, backend update median "
              f"{figures['backend_ms']:.2f} ms, run {figures['wall_time_s']:.0f} s", flush=True)
    if len(rows) > 1:
        (first, a), (last, b) = rows[0], rows[-1]
        print(f"growth: {(b['peak_mb'] - a['peak_mb']) * 1024 / (last - first):.2f} kB a step; target: under 500 MB at 50 000 steps")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1000, 10_000, 50_000])
