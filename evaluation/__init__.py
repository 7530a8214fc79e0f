"""The lab: scenarios, settings, scoring, plots, output rules and the command line."""

from evaluation.explore import explore, run_exploration, write_results
from evaluation.output import output_directory, output_file
from evaluation.result import BackendRun, ExplorationResult, PlannerScores
from evaluation.scoring import BackendScores, WallScore, score_backend
from evaluation.settings import BackendSelection, Excitation, Scenario, Settings, load_settings, to_toml

__all__ = [
    "BackendRun",
    "BackendScores",
    "BackendSelection",
    "Excitation",
    "ExplorationResult",
    "PlannerScores",
    "Scenario",
    "Settings",
    "WallScore",
    "explore",
    "load_settings",
    "output_directory",
    "output_file",
    "run_exploration",
    "score_backend",
    "to_toml",
    "write_results",
]
