"""Regenerate the README's Results from the current code: the thesis tables and the map figure.

    .venv/bin/python tools/update_readme.py

Runs `reproduce` (all tables) and the thesis scenario with noisy odometry and recording
(`explore --odometry-noise 0.02,2 --snr-db 20 --seed 1`), then rewrites the README between
the markers `<!-- reproduce:begin -->` and `<!-- reproduce:end -->` and the files
docs/results/figure_4_16.png and docs/results/map.png. About two minutes.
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
    readme = ROOT / "README.md"
    text = readme.read_text()
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    if BEGIN not in text or END not in rest:
        raise SystemExit(f"README.md lacks the markers {BEGIN} ... {END}")
    readme.write_text(f"{head}{BEGIN}\n{format_tables(tables, markdown=True)}\n{END}{tail}")
    print(f"rewrote {readme} between the markers, {RESULTS / 'figure_4_16.png'}, {RESULTS / 'map.png'}")


if __name__ == "__main__":
    main()
