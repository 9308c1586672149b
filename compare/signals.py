"""`Signals` turns SIGINT, SIGTERM and SIGHUP into `KeyboardInterrupt` once (unless the command was started with
them ignored, as by nohup), and re-raises it inside `compare.executors.execute` where CasADi swallowed it during an
Ipopt solve; `signals_held` defers them across a step that must not be cut in two."""

from __future__ import annotations

import contextlib
import signal
import sys

from .executors import execute


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, handled like Ctrl-C."""


class _DropInterruptWarnings:
    """`sys.stderr` once a signal stops the command: CasADi's line 'CasADi - ... WARNING("KeyboardInterruptException")'
    for each solve it stops is dropped (our message says it all); everything else is written as it comes."""

    PREFIX = "CasADi - "

    def __init__(self, stream):
        self.stream = stream
        self.held = ""

    def write(self, text: str) -> int:
        if not self.held and not text.startswith(self.PREFIX[: len(text)]):
            return self.stream.write(text)
        self.held += text
        if not self.held.startswith(self.PREFIX[: len(self.held)]):         # not CasADi's after all
            self.flush()
        while "\n" in self.held:
            line, self.held = self.held.split("\n", 1)
            if "KeyboardInterrupt" not in line:
                self.stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        if self.held:
            self.stream.write(self.held)
            self.held = ""
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


class Signals:
    """SIGINT, SIGTERM and SIGHUP handlers that raise once and *remember* the signal.

    CasADi catches a KeyboardInterrupt raised while Ipopt runs, stops that solve and returns its last
    iterate as if it had merely stopped early, so the exception never reaches us, and the run would go
    on with its remaining solves.  Hence, with ``in_process`` (the tasks run in this process), a received
    signal also starts a 50 ms SIGALRM timer whose handler raises again while the stack is inside
    `execute`: every later solve stops at once and the exception finally surfaces in Python code.
    Outside `execute` (clean-up, messages) the timer does nothing, and a second signal only adds to
    the record, so clean-up is never cut short by a traceback.  An interrupted task must not be
    checkpointed as finished: `raise_if_signalled` is called before each checkpoint.

    A signal the command was started with ignored stays ignored: ``nohup compare ...`` survives a
    hang-up, and a background job of a script keeps running when the script gets Ctrl-C.
    """

    NUDGE = 0.05                                   # s
    HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, in_process: bool):
        self.in_process = in_process
        self.received: list[int] = []
        self.previous: dict[int, object] = {}

    def __enter__(self):
        try:
            for sig in self.HANDLED:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self.previous[sig] = signal.signal(sig, self._handle)
            self.previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, self._nudge)
        except ValueError:                         # not the main thread: leave the signals alone
            pass
        return self

    def __exit__(self, *exc):
        if signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, 0)
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        if isinstance(sys.stderr, _DropInterruptWarnings):
            sys.stderr.flush()
            sys.stderr = sys.stderr.stream

    def _handle(self, signum, frame):
        self.received.append(signum)
        if len(self.received) > 1:                 # already stopping
            return
        if self.in_process and signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, self.NUDGE, self.NUDGE)
            if not isinstance(sys.stderr, _DropInterruptWarnings):
                sys.stderr = _DropInterruptWarnings(sys.stderr)
        self.raise_if_signalled()

    def _nudge(self, signum, frame):
        while frame is not None:
            if frame.f_code is execute.__code__:
                self.raise_if_signalled()
            frame = frame.f_back

    def stop_nudging(self) -> None:
        """End the re-raise timer (the command is cleaning up)."""
        if signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, 0)

    @property
    def word(self) -> str:
        """How the command was stopped: ``interrupted`` (Ctrl-C) or ``terminated`` (SIGTERM, SIGHUP)."""
        return "interrupted" if not self.received or self.received[0] == signal.SIGINT else "terminated"

    def raise_if_signalled(self):
        if self.received:
            raise KeyboardInterrupt() if self.received[0] == signal.SIGINT else Terminated()


@contextlib.contextmanager
def signals_held():
    """SIGINT, SIGTERM and SIGHUP wait until the block ends, then go to their handlers.  Python runs a handler
    in the main thread whichever thread the system delivers the signal to, so blocking it in one thread would
    not do: the handlers are swapped for a recorder instead (in the main thread; elsewhere nothing changes)."""
    got: list[int] = []
    previous = {}
    try:
        for sig in Signals.HANDLED:
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):
                previous[sig] = signal.signal(sig, lambda signum, frame: got.append(signum))
    except ValueError:                             # not the main thread
        pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in got:
            handler = previous[sig]
            if callable(handler):
                handler(sig, None)
            else:
                signal.raise_signal(sig)
