"""Problem (P), defined once: scenario, physics, plans, the evaluator, the whole-horizon OCP and its
certified lower bound.

The names are imported on first use (`__getattr__`), so that a light submodule (`ocp.modes`, whose choices the
command line's parser reads) imports neither CasADi nor CVXPY nor pandas."""

import importlib
import sys
import types

_HOMES = {"Bound": "bound", "lower_bound": "bound", "CONSTRAINTS": "evaluate", "Metrics": "evaluate",
          "evaluate": "evaluate", "Plan": "plan", "SolveInfo": "plan", "static_plan": "plan",
          "Realisation": "realisation", "draw_realisation": "realisation", "Scenario": "scenario",
          "ScenarioError": "scenario", "load_scenario": "scenario"}

__all__ = ["CONSTRAINTS", "Bound", "Metrics", "Plan", "Realisation", "Scenario", "ScenarioError", "SolveInfo",
           "draw_realisation", "evaluate", "load_scenario", "lower_bound", "static_plan"]


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
    globals()[name] = value
    return value


class _Package(types.ModuleType):
    """The import system binds every loaded submodule as an attribute of its package: not over a name of
    `__all__` (``ocp.evaluate`` is the function, as ``from ocp import evaluate`` gives it)."""

    def __setattr__(self, name, value):
        if not (name in _HOMES and isinstance(value, types.ModuleType)):
            super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
