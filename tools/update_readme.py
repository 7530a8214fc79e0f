"""Regenerate the README's Results from the current code: the thesis tables and the map figure.

    .venv/bin/python tools/update_readme.py

Runs `reproduce` (all tables), the thesis scenario with noisy odometry and recording
(`explore --odometry-noise 0.02,2 --snr-db 20 --seed 1`) and the L-shaped room, then rewrites
the README between the markers `<!-- reproduce:begin -->` and `<!-- reproduce:end -->` and
the files docs/results/figure_4_16.png, map.png and l_room.png. About three minutes.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.explore import explore  # noqa: E402
from evaluation.reproduce import format_tables, write_reproduction  # noqa: E402
from evaluation.settings import Scenario, Settings  # noqa: E402
from sim.engines import Engine  # noqa: E402
from tools.readme_markers import replace_between  # noqa: E402

#: The README's L-shaped room: pyroomacoustics' hybrid engine, absorption 0.2, scattering 0.1.
L_ROOM = Scenario(engine=Engine.PYROOMACOUSTICS, room_polygon=((0.0, 0.0), (8.0, 0.0), (8.0, 4.0), (4.0, 4.0), (4.0, 7.0), (0.0, 7.0)), height=3.0,
                  start=(1.5, 1.2, 1.2), steps=400, odometry_noise=(0.02, 2.0), snr_db=30.0, absorption=0.2, seed=1)
BEGIN, END = "<!-- reproduce:begin -->", "<!-- reproduce:end -->"
RESULTS = ROOT / "docs" / "results"


def main() -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        tables = write_reproduction(Path(scratch) / "reproduce")
        shutil.copyfile(Path(scratch) / "reproduce" / "figure_4_16.png", RESULTS / "figure_4_16.png")
        settings = Settings(Scenario(odometry_noise=(0.02, 2.0), snr_db=20.0, seed=1))
        for name, run, figure in (("the thesis room", settings, "map.png"), ("the L-shaped room", Settings(L_ROOM), "l_room.png")):
            report = explore(run, Path(scratch) / figure).report()
            shutil.copyfile(Path(scratch) / figure / "map.png", RESULTS / figure)
            graph, planner = report["backends"]["factor_graph"], report["planner"]
            print(f"{name}: factor graph map RMS {graph['map_rms_m']:.4f} m, ATE {graph['ate_rmse_m']:.4f} m, planes "
                  f"found {graph['walls_found']}, false {graph['false_walls']}; collisions {planner['collisions']}, "
                  f"clearance {planner['min_clearance_m']:.2f} m, coverage {planner['perimeter_coverage']:.2f}")
            for wall in graph["walls"]:
                if wall["true_index"] is None:
                    print(f"  false plane: normal {[round(v, 3) for v in wall['normal']]}, offset {wall['offset_m']:.3f} m")
    replace_between(ROOT / "README.md", BEGIN, END, format_tables(tables, markdown=True))
    print(f"rewrote README.md between the markers, and {RESULTS}/figure_4_16.png, map.png, l_room.png")


if __name__ == "__main__":
    main()
