"""The one error of bad input: `UsageError`, reported in one line with exit status 2."""

from __future__ import annotations


class UsageError(ValueError):
    """Bad command-line input (or `run_comparison` option) or a refused folder: reported in one line with exit
    status 2."""
