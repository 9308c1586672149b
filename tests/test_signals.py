"""`compare.signals.Signals`: the handlers installed and restored, an ignored signal left ignored, a signal raised
once and remembered, the nudging timer in this process (the handlers called directly, no signal sent)."""

import signal
import sys
import threading

import pytest

from compare import executors, signals
from compare.signals import Signals, Terminated

# ---------------------------------------------------------------------------------------------
# Signals
# ---------------------------------------------------------------------------------------------


def square(x):
    return x * x


@pytest.fixture
def timers(monkeypatch):
    calls = []
    monkeypatch.setattr(signals.signal, "setitimer", lambda which, *a: calls.append((which, *a)))
    return calls


def test_signals_install_and_restore_their_handlers(timers):
    before = {s: signal.getsignal(s) for s in (*Signals.HANDLED, signal.SIGALRM)}
    assert Signals.HANDLED == (signal.SIGINT, signal.SIGTERM, signal.SIGHUP) and Signals.NUDGE == 0.05
    with Signals(in_process=False) as s:
        for sig in Signals.HANDLED:
            assert signal.getsignal(sig) == s._handle
        assert signal.getsignal(signal.SIGALRM) == s._nudge
        assert set(s.previous) == {*Signals.HANDLED, signal.SIGALRM}
    assert {sig: signal.getsignal(sig) for sig in before} == before
    assert timers == [(signal.ITIMER_REAL, 0)]                    # the timer is cleared on the way out


def test_signals_leave_an_ignored_signal_ignored(timers):
    """nohup, or a background job of a script: what the command was started ignoring stays ignored."""
    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with Signals(in_process=False) as s:
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGINT) == s._handle and signal.getsignal(signal.SIGTERM) == s._handle
            assert set(s.previous) == {signal.SIGINT, signal.SIGTERM, signal.SIGALRM}
            signal.raise_signal(signal.SIGHUP)
            assert s.received == []
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)


def raised(call, *args):
    """The type of what `call(*args)` raised (None if nothing): a KeyboardInterrupt never escapes a test here,
    since pytest (and mutmut) would take it for the user's Ctrl-C."""
    try:
        call(*args)
    except BaseException as exc:  # noqa: BLE001
        return type(exc)
    return None


def test_a_signal_raises_once_and_is_remembered(timers):
    with Signals(in_process=False) as s:
        assert s.word == "interrupted"
        assert raised(s.raise_if_signalled) is None               # nothing received: nothing raised
        assert raised(s._handle, signal.SIGTERM, None) is Terminated
        assert s.received == [signal.SIGTERM] and s.word == "terminated"
        assert raised(s._handle, signal.SIGINT, None) is None     # already stopping: recorded, not raised
        assert raised(s._handle, signal.SIGHUP, None) is None
        assert s.received == [signal.SIGTERM, signal.SIGINT, signal.SIGHUP] and s.word == "terminated"
        assert raised(s.raise_if_signalled) is Terminated         # the first signal decides
    assert timers == [(signal.ITIMER_REAL, 0)]                    # not in process: no nudging timer
    with Signals(in_process=False) as s:
        assert raised(s._handle, signal.SIGINT, None) is KeyboardInterrupt and s.word == "interrupted"
        assert raised(s._handle, signal.SIGTERM, None) is None
        assert raised(s.raise_if_signalled) is KeyboardInterrupt and s.word == "interrupted"
    with Signals(in_process=False) as s:
        assert raised(s._handle, signal.SIGHUP, None) is Terminated and s.word == "terminated"
    assert issubclass(Terminated, KeyboardInterrupt)


def test_in_process_a_signal_starts_the_nudging_timer(timers):
    with Signals(in_process=True) as s:
        assert raised(s._handle, signal.SIGINT, None) is KeyboardInterrupt
        assert timers == [(signal.ITIMER_REAL, 0.05, 0.05)]
        assert raised(s._handle, signal.SIGINT, None) is None     # a second signal starts no second timer
        assert len(timers) == 1
        s.stop_nudging()
        assert timers[-1] == (signal.ITIMER_REAL, 0)
    plain = Signals(in_process=True)                              # not entered: no handlers, no timer
    assert raised(plain._handle, signal.SIGINT, None) is KeyboardInterrupt
    plain.stop_nudging()
    assert len(timers) == 3


def test_the_nudge_raises_only_inside_execute(timers):
    s = Signals(in_process=True)
    s.received.append(signal.SIGTERM)
    assert raised(s._nudge, signal.SIGALRM, sys._getframe()) is None      # outside execute: nothing
    assert raised(s._nudge, signal.SIGALRM, None) is None

    class Nudging(executors.Backend):
        def results(self, fn, tasks):
            s._nudge(signal.SIGALRM, sys._getframe())
            yield 1

    assert raised(lambda: list(executors.execute(square, [1], Nudging()))) is Terminated
    nothing = Signals(in_process=True)                                      # no signal: the nudge is silent
    assert raised(nothing._nudge, signal.SIGALRM, sys._getframe()) is None


def test_signals_off_the_main_thread_leave_the_handlers_alone():
    before = signal.getsignal(signal.SIGINT)
    seen = {}

    def body():
        with Signals(in_process=True) as s:
            seen["previous"] = dict(s.previous)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen["previous"] == {} and signal.getsignal(signal.SIGINT) == before
