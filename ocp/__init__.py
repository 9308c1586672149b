"""Problem (P), defined once: scenario, physics, plans, the evaluator, the whole-horizon OCP and its
certified lower bound."""

from .bound import Bound, lower_bound
from .evaluate import CONSTRAINTS, Metrics, evaluate
from .plan import Plan, SolveInfo, static_plan
from .realisation import Realisation, draw_realisation
from .scenario import Scenario, ScenarioError, load_scenario

__all__ = ["CONSTRAINTS", "Bound", "Metrics", "Plan", "Realisation", "Scenario", "ScenarioError", "SolveInfo",
           "draw_realisation", "evaluate", "load_scenario", "lower_bound", "static_plan"]
