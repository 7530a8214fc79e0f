"""`acoustic-slam reproduce`: the thesis's Tables 4.1-4.4 and 5.1 beside this project's figures.

Each row has three sets of figures: the thesis's printed ones, this project in thesis mode
(the appendix code followed exactly: `evaluation.thesis_mapping` for the mapping tables,
`evaluation.thesis_tables` for the peak-timing ones), and this project's default (default
frontend and factor graph) on the same scenario: the appendix's start (1, 1, 5), right wall
kept at 1 m, turn at 1.0 m, at most 0.2 m a step, Kp = 0.1, perfect odometry, no noise, and no
listening at the start before the first move. Like the thesis, each row of Tables 4.1 and 4.2
is its own run of that many timesteps (measurements).

Every map error is given two ways: `avg_error_m` by the thesis's formula (A.1:
sqrt(sum of squared errors) / N, the RMS divided by sqrt(N), comparable with its tables) and
`rms_m`, the true RMS distance of the map points to the nearest true wall.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.explore import run_exploration
from evaluation.output import output_directory
from evaluation.settings import BackendSelection, Excitation, Scenario, Settings
from evaluation.thesis_mapping import (
    START,
    THESIS_TABLE_4_1,
    THESIS_TABLE_4_2,
    THESIS_TABLE_5_1,
    TIMESTEPS,
    MappingRun,
    appendix_run,
)
from evaluation.thesis_tables import table_4_3, table_4_4
from frontend.errors import AcousticSlamError
from frontend.settings import FrontendMethod, FrontendSettings
from slam.planner import THESIS_APPENDIX

TABLES = ("4.1", "4.2", "4.3", "4.4", "5.1")
#: The mapping tables' excitation.
EXCITATION = {"4.1": Excitation.IDEAL, "4.2": Excitation.MLS}
THESIS_MAPPING = {"4.1": THESIS_TABLE_4_1, "4.2": THESIS_TABLE_4_2}


def appendix_settings(timesteps: int, excitation: Excitation) -> Settings:
    """This project's default on the appendix's scenario, for a run of `timesteps` measurements."""
    scenario = Scenario(start=START, heading_deg=0.0, steps=timesteps - 1, excitation=excitation,
                        backend=BackendSelection.FACTOR_GRAPH)
    return Settings(scenario=scenario, frontend=FrontendSettings(method=FrontendMethod.DEFAULT),
                    planner=THESIS_APPENDIX)


def default_mapping(timesteps: int, excitation: Excitation, progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """The factor graph's map after a run of `timesteps` measurements: both errors, samples."""
    report = run_exploration(appendix_settings(timesteps, excitation), progress).report()
    scores = report["backends"]["factor_graph"]
    rms, samples = scores["map_rms_m"], scores["reflector_points"]
    return {"avg_error_m": None if rms is None else rms / np.sqrt(samples), "rms_m": rms, "samples": samples}


class Reproduction:
    """The runs the tables need, each made once, on demand."""

    def __init__(self, progress: Callable[[int], None] | None = None):
        self._progress = progress
        self._thesis: dict[str, MappingRun] = {}
        self._default: dict[tuple[str, int], dict[str, Any]] = {}

    def thesis(self, table: str) -> MappingRun:
        """Appendix A's run for Table 4.1 (ideal) or 4.2 (MLS), as long as the longest row."""
        if table not in self._thesis:
            self._thesis[table] = appendix_run(max(TIMESTEPS), EXCITATION[table].value, progress=self._progress)
        return self._thesis[table]

    def default(self, table: str, timesteps: int) -> dict[str, Any]:
        """This project's default for one row of Table 4.1 or 4.2."""
        key = (table, timesteps)
        if key not in self._default:
            self._default[key] = default_mapping(timesteps, EXCITATION[table], self._progress)
        return self._default[key]

    def mapping_rows(self, table: str) -> list[dict[str, Any]]:
        """Table 4.1 or 4.2: one row per timestep count."""
        rows = []
        for timesteps in TIMESTEPS:
            printed_error, printed_samples = THESIS_MAPPING[table][timesteps]
            ours = self.thesis(table).after(timesteps)
            default = self.default(table, timesteps)
            rows.append({
                "timesteps": timesteps,
                "thesis_avg_error_m": printed_error, "thesis_samples": printed_samples,
                "thesis_mode_avg_error_m": ours["avg_error_m"], "thesis_mode_rms_m": ours["rms_m"],
                "thesis_mode_unrotated_rms_m": ours["formula_rms_m"], "thesis_mode_samples": ours["samples"],
                "default_avg_error_m": default["avg_error_m"], "default_rms_m": default["rms_m"],
                "default_samples": default["samples"],
            })
        return rows

    def summary_rows(self) -> list[dict[str, Any]]:
        """Table 5.1: MLS minus ideal average error (thesis formula), MLS / ideal samples; an
        "average" row last, the mean of the seven (of those with a figure)."""
        ideal, reconstructed = self.mapping_rows("4.1"), self.mapping_rows("4.2")
        rows = []
        for a, b in zip(ideal, reconstructed):
            diff, ratio = THESIS_TABLE_5_1[a["timesteps"]]
            rows.append({"timesteps": a["timesteps"], "thesis_diff_m": diff, "thesis_ratio": ratio,
                         **_difference(a, b, "thesis_mode"), **_difference(a, b, "default")})
        diff, ratio = THESIS_TABLE_5_1["average"]
        average: dict[str, Any] = {"timesteps": "average", "thesis_diff_m": diff, "thesis_ratio": ratio}
        for key in ("thesis_mode_diff_m", "thesis_mode_ratio", "default_diff_m", "default_ratio"):
            # over the rows that have the figure (the default maps nothing from one timestep)
            values = [row[key] for row in rows if row[key] is not None]
            average[key] = float(np.mean(values)) if values else None
        return rows + [average]


def _difference(ideal: dict[str, Any], mls: dict[str, Any], mode: str) -> dict[str, float | None]:
    a, b = ideal[f"{mode}_avg_error_m"], mls[f"{mode}_avg_error_m"]
    samples_a, samples_b = ideal[f"{mode}_samples"], mls[f"{mode}_samples"]
    return {f"{mode}_diff_m": None if a is None or b is None else b - a,
            f"{mode}_ratio": samples_b / samples_a if samples_a else None}


def check_tables(tables: Sequence[str]) -> None:
    """Refuse, with one line, a table the thesis does not have."""
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise AcousticSlamError(f"--table {unknown[0]}: the thesis's tables are {', '.join(TABLES)}")


def reproduce(tables: Sequence[str] = TABLES, progress: Callable[[int], None] | None = None) -> dict[str, list[dict[str, Any]]]:
    """The rows of every table asked for, keyed table_4_1 ... (reproduce.json's contents).

    Parameters
    ----------
    tables : sequence of "4.1", "4.2", "4.3", "4.4", "5.1"
    progress : callable, optional
        Called after every simulated measurement.
    """
    check_tables(tables)
    runs = Reproduction(progress)
    build: dict[str, Callable[[], list[dict[str, Any]]]] = {
        "4.1": lambda: runs.mapping_rows("4.1"), "4.2": lambda: runs.mapping_rows("4.2"),
        "4.3": table_4_3, "4.4": table_4_4, "5.1": runs.summary_rows,
    }
    return {_key(table): build[table]() for table in TABLES if table in tables}


def progress_steps(tables: Iterable[str]) -> int:
    """How many times `reproduce(tables)` calls its progress callback: every thesis-mode
    timestep, and every move of the default runs (a run of t timesteps moves t - 1 times)."""
    mapping = {"4.1", "4.2"} & set(tables) | ({"4.1", "4.2"} if "5.1" in tables else set())
    return len(mapping) * (max(TIMESTEPS) + sum(t - 1 for t in TIMESTEPS))


def _key(table: str) -> str:
    return "table_" + table.replace(".", "_")


def write_reproduction(out: Path, tables: Sequence[str] = TABLES,
                       progress: Callable[[int], None] | None = None) -> dict[str, list[dict[str, Any]]]:
    """Compute the tables and write OUT/reproduce.json and OUT/figure_4_16.png (whole or not
    at all, by the rule of `evaluation.output`)."""
    from evaluation.figures import plot_peak_fits
    from evaluation.thesis_tables import figure_4_16_fits

    check_tables(tables)  # before the output directory is touched
    with output_directory(out, "reproduce") as staging:
        rows = reproduce(tables, progress)
        try:
            (staging / "reproduce.json").write_text(json.dumps(rows, indent=2))
            plot_peak_fits(staging / "figure_4_16.png", *figure_4_16_fits())
        except OSError as exc:
            raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return rows


def _cell(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if abs(value) >= 10 ** -digits or value == 0 else f"{value:.1e}"
    return str(value)


TITLES = {
    "table_4_1": "Table 4.1: map error, ideal RIR (avg = sqrt(sum e^2) / N, the thesis's formula; rms = the true RMS)",
    "table_4_2": "Table 4.2: map error, RIR reconstructed from an MLS",
    "table_4_3": "Table 4.3: peak timing error (samples), ideal RIR",
    "table_4_4": "Table 4.4: peak timing error (samples), MLS-15 RIR",
    "table_5_1": "Table 5.1: MLS minus ideal average error (m), MLS / ideal reflector samples",
}
COLUMNS = {
    "table_4_1": [("timesteps", "steps"), ("thesis_avg_error_m", "thesis avg"), ("thesis_samples", "n"),
                  ("thesis_mode_avg_error_m", "thesis-mode avg"), ("thesis_mode_rms_m", "rms"), ("thesis_mode_samples", "n"),
                  ("default_avg_error_m", "default avg"), ("default_rms_m", "rms"), ("default_samples", "n")],
    "table_4_3": [("n", "n"), ("method", "method"), ("thesis_samples", "thesis"), ("ours_samples", "this project"),
                  ("peaks_scored", "peaks")],
    "table_5_1": [("timesteps", "steps"), ("thesis_diff_m", "thesis diff"), ("thesis_ratio", "ratio"),
                  ("thesis_mode_diff_m", "thesis-mode diff"), ("thesis_mode_ratio", "ratio"),
                  ("default_diff_m", "default diff"), ("default_ratio", "ratio")],
}
COLUMNS["table_4_2"] = COLUMNS["table_4_1"]
COLUMNS["table_4_4"] = COLUMNS["table_4_3"]


def format_tables(rows: dict[str, list[dict[str, Any]]], markdown: bool = False) -> str:
    """The tables as aligned plain text (or Markdown), one after the other."""
    blocks = []
    for key, table in rows.items():
        header = [title for _, title in COLUMNS[key]]
        body = [[_cell(row[field], 3 if "ratio" in field else 4) for field, _ in COLUMNS[key]] for row in table]
        if markdown:
            lines = [f"**{TITLES[key]}**", ""] + ["| " + " | ".join(r) + " |" for r in [header, ["---"] * len(header), *body]]
        else:
            widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
            lines = [TITLES[key]] + ["  ".join(cell.rjust(w) for cell, w in zip(r, widths)) for r in [header, *body]]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)
