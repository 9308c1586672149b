"""Every test runs with its own NLP cache folder (`ocp.solver_cache`), never the user's."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_solver_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg-cache")))
        yield
