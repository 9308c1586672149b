"""Every test runs with its own NLP cache folder (`ocp.solver_cache`), never the user's, and with the
signals of a terminal; `stuck` is a file that cannot be deleted, for the tests of what is kept when a
removal fails."""

import os
import signal

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_solver_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg-cache")))
        yield


@pytest.fixture(scope="session", autouse=True)
def _terminal_signals():
    """Ctrl-C, SIGTERM and SIGHUP act as from a terminal even if pytest was started with them ignored (a
    background job of a script, nohup), where `compare.engine.Signals` would rightly leave them ignored."""
    wanted = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL, signal.SIGHUP: signal.SIG_DFL}
    before = {sig: signal.signal(sig, handler) for sig, handler in wanted.items()}
    yield
    for sig, handler in before.items():
        signal.signal(sig, handler)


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
