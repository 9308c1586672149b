"""The comparison: RHAO, its variants, B1-B4 and the whole-horizon reference on common realisations.

``run_comparison(...)`` returns a `Comparison` (tables as DataFrames, figures, report, ``write``);
the command line `compare` (also `rhao-bench`, ``python -m compare``) is built on it.  The names are
imported on first use, so that the command (`compare.__main__`) starts before its heavy imports and a
Ctrl-C during them is one line.
"""

import importlib

__all__ = ["Comparison", "UsageError", "run_comparison"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module(".api", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
