"""The comparison: RHAO, its variants, B1-B4 and the whole-horizon reference on common realisations.

``run_comparison(...)`` returns a `Comparison` (tables as DataFrames, figures, report, ``write``);
the command line `compare` (also `rhao-bench`, ``python -m compare``) is built on it.
"""

from .api import Comparison, UsageError, run_comparison

__all__ = ["Comparison", "UsageError", "run_comparison"]
