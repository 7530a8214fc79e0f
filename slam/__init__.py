"""The robot's mind: factor graph, baselines, data association, planner, the online loop."""

from slam.association import AssociationPolicy, AssociationSettings, PoseEstimate, Sighting, StepAssociation
from slam.backends import Backend, BackendKind, make_backend
from slam.dead_reckoning import DeadReckoningBackend
from slam.ekf import EkfBackend, EkfSettings
from slam.factor_graph import FactorGraphBackend, FactorGraphSettings
from slam.geometry import PlanarMotion
from slam.loop import StepTimings, World, expected_planes, run_online
from slam.planner import PlannerSettings, plan

__all__ = [
    "AssociationPolicy",
    "AssociationSettings",
    "Backend",
    "BackendKind",
    "DeadReckoningBackend",
    "EkfBackend",
    "EkfSettings",
    "FactorGraphBackend",
    "FactorGraphSettings",
    "PlanarMotion",
    "PlannerSettings",
    "PoseEstimate",
    "Sighting",
    "StepAssociation",
    "StepTimings",
    "World",
    "expected_planes",
    "make_backend",
    "plan",
    "run_online",
]
