"""The comparison: RHAO, its variants, B1-B4 and the whole-horizon reference on common realisations.

``run_comparison(...)`` returns a `Comparison` (tables as DataFrames, figures, report, ``write``);
its settings are a `Settings` (`compare.settings`), which the command line `compare` (also `rhao-bench`,
``python -m compare``) builds from its options.  The names are imported on first use, so that the command
(`compare.__main__`) starts before its heavy imports and a Ctrl-C during them is one line.
"""

import importlib

_HOMES = {"Comparison": "api", "run_comparison": "api", "Settings": "settings", "UsageError": "errors"}
__all__ = ["Comparison", "Settings", "UsageError", "run_comparison"]


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
