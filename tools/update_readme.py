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
        explore(settings, Path(scratch) / "explore")
        shutil.copyfile(Path(scratch) / "explore" / "map.png", RESULTS / "map.png")
        explore(Settings(L_ROOM), Path(scratch) / "l_room")
        shutil.copyfile(Path(scratch) / "l_room" / "map.png", RESULTS / "l_room.png")
    replace_between(ROOT / "README.md", BEGIN, END, format_tables(tables, markdown=True))
    print(f"rewrote README.md between the markers, and {RESULTS}/figure_4_16.png, map.png, l_room.png")


if __name__ == "__main__":
    main()
