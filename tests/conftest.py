"""Every test runs with its own cache folder (XDG_CACHE_HOME), never the user's, and with the
signals of a terminal; `stuck` is a file that cannot be deleted, for the tests of what is kept when a
removal fails.  ``pytest --replica-offset K`` runs every closed loop as its replica r + K (docs/testing.md): a
test that passes only on the unperturbed trajectories depends on the last bit."""

import os
import signal

import pytest

from rhao.simulate import REPLICA_OFFSET


def pytest_addoption(parser):
    parser.addoption("--replica-offset", type=int, default=0, metavar="K",
                     help="run every closed loop as its replica r + K, perturbed by a relative 1e-12 for K >= 1 "
                          "(docs/testing.md); also in the subprocesses and workers a test starts")


def pytest_configure(config):
    offset = config.getoption("--replica-offset")
    if offset < 0:
        raise pytest.UsageError("--replica-offset: allowed a whole number >= 0")
    if offset:
        os.environ[REPLICA_OFFSET] = str(offset)        # inherited by subprocesses and worker processes


def pytest_report_header(config):
    offset = os.environ.get(REPLICA_OFFSET, "0")
    return f"closed loops run as replica r + {offset} ({REPLICA_OFFSET})" if offset != "0" else None


@pytest.fixture(scope="session", autouse=True)
def _private_cache_folder(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg-cache")))
        yield


@pytest.fixture(scope="session", autouse=True)
def _terminal_signals():
    """Ctrl-C, SIGTERM and SIGHUP act as from a terminal even if pytest was started with them ignored (a
    background job of a script, nohup), where `compare.signals.Signals` would rightly leave them ignored."""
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
