"""`evaluate` on a 1000-step MLS-15 dataset: steps per second and peak memory.

The dataset is recorded first (the thesis scenario, `--odometry-noise 0.02,2 --snr-db 20`),
then evaluated in a fresh process, which reads it a measurement at a time.

    .venv/bin/python benchmarks/bench_evaluate.py [STEPS]

Target: peak resident memory under 500 MB.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, resource, sys, time
from pathlib import Path
from evaluation.replay import dataset_header, evaluate, settings_for
from evaluation.settings import Settings
began = time.perf_counter()
path = Path(sys.argv[1])
result = evaluate(path, settings_for(dataset_header(path), Settings()), Path(sys.argv[2]))
print(json.dumps({"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "seconds": time.perf_counter() - began, "measurements": result.steps + 1,
                  "map_rms_m": result.report()["backends"]["factor_graph"]["map_rms_m"]}))
"""


def main(steps: int) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        dataset = Path(scratch) / "run.sofa"
        subprocess.run([sys.executable, "-m", "evaluation.cli", "record", "--steps", str(steps), "--odometry-noise", "0.02,2",
                        "--snr-db", "20", "--seed", "1", "--out", str(dataset)], check=True, capture_output=True)
        size_mb = dataset.stat().st_size / 2**20
        done = subprocess.run([sys.executable, "-c", CHILD, str(dataset), str(Path(scratch) / "out")],
                              capture_output=True, text=True, check=True)
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"dataset: {figures['measurements']} measurements of MLS-15 RIRs, {size_mb:.0f} MB on disk")
    print(f"evaluate: {figures['measurements'] / figures['seconds']:.1f} steps/s ({figures['seconds']:.1f} s, all three "
          f"backends), peak resident {figures['peak_mb']:.0f} MB (target < 500 MB); factor graph map RMS "
          f"{figures['map_rms_m']:.4f} m")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000)
