"""Problem (P), defined once: scenario, physics, plans, the evaluator and the whole-horizon OCP."""

from .evaluate import CONSTRAINTS, Metrics, evaluate
from .plan import Plan, SolveInfo, static_plan
from .realisation import Realisation, draw_realisation
from .scenario import Scenario, ScenarioError, load_scenario

__all__ = ["CONSTRAINTS", "Metrics", "Plan", "Realisation", "Scenario", "ScenarioError", "SolveInfo",
           "draw_realisation", "evaluate", "load_scenario", "static_plan"]
