"""Every test runs with its own NLP cache folder (`ocp.solver_cache`), never the user's; `stuck` is a file
that cannot be deleted, for the tests of what is kept when a removal fails."""

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_solver_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg-cache")))
        yield


@pytest.fixture
def stuck(monkeypatch):
    """A file named ``stuck.csv`` cannot be deleted (as if its folder were read-only to a non-root user; the
    tests run as root, for whom permissions never block a deletion)."""
    real = os.unlink

    def unlink(path, *a, **kw):
        if os.path.basename(path) == "stuck.csv":
            raise PermissionError(13, "Permission denied", path)
        return real(path, *a, **kw)

    monkeypatch.setattr(os, "unlink", unlink)
