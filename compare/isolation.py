"""A child process for code that must not end, hang or poison the comparison: each closed-loop method's run.

`run_isolated(body, time_limit)` forks a child that runs ``body(channel)`` and returns what the body sent
(`Channel.send`: JSON values) and, if the child ended before the body returned, one line saying why.  The
comparison's process only ever reads JSON from the child, so nothing the child does is executed there.
The child

* has a process group of its own and Ctrl-C, SIGTERM, SIGHUP and SIGALRM at their defaults: a Ctrl-C at the
  terminal reaches the comparison's process (which then ends the child), not the child; a signal the body
  sends itself ends only the child;
* dies with the process that forked it (``PR_SET_PDEATHSIG`` on Linux), as the workers do;
* may grow its address space by at most `memory_limit` MB (``RLIMIT_AS``; environment variable
  ``RHAO_BENCH_METHOD_MEMORY_MB``, default 4096, 0 for none): beyond it an allocation fails with MemoryError;
* hands the warnings it shows to the parent, which shows them as its own (a built-in category by name, any
  other as UserWarning), so they pass the parent's filters as if the body had run there;
* gets at most `time_limit` seconds (``--method-time-limit``, 0 for none) between two messages: the parent times
  it, and kills the child's process group when the limit passes.  `Channel.tick` marks where the body is (e.g.
  "slot 3 of replica 0") for that message.

Any exit (`sys.exit`, `os._exit`, an exception the body lets through), a signal, a malformed message or the time
limit is such a reason; `fault` is the one-line status of an exception the body catches itself.
"""

from __future__ import annotations

import builtins
import contextlib
import ctypes
import json
import os
import resource
import select
import signal
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

# --method-time-limit: s a closed-loop method may take to start, and to decide each slot.  The slowest shipped
# method's worst slot, mpc-60 at N = 6 and T = 60 (a window NLP built cold, its Ipopt solve capped at 30 s, the
# starts evaluated), took 63 s on a shared 2-core machine; mpc-5 1.3 s, rhao 0.02 s: ten times the worst
DEFAULT_TIME_LIMIT = 600.0
MEMORY_ENV = "RHAO_BENCH_METHOD_MEMORY_MB"
DEFAULT_MEMORY_MB = 4096        # MB a method's process may add to its address space; no shipped method needs 1/10
MAX_MESSAGE = 64 * 2 ** 20      # bytes of one message: a plan of T = 1000 slots and 50 UAVs takes a few MB
REAP_GRACE = 5.0                # s a child that closed its pipe may take to end before it is killed
PR_SET_PDEATHSIG = 1
_SHOWN: dict = {}               # the registry of the children's warnings shown here ("default": once per place)


def memory_limit() -> int:
    """MB from RHAO_BENCH_METHOD_MEMORY_MB (default 4096; 0: no limit); ValueError with a one-line reason for
    anything but a whole number."""
    text = os.environ.get(MEMORY_ENV, "").strip() or str(DEFAULT_MEMORY_MB)
    if not text.isdigit():
        raise ValueError(f"{MEMORY_ENV}={text!r}: allowed a whole number of MB >= 0 (0: no limit)")
    return int(text)


def fault(exc: BaseException) -> str:
    """One-line status of code that raised: ``error: <type>: <message>`` (SystemExit says the exit code)."""
    if isinstance(exc, SystemExit):
        text = f"called sys.exit({exc.code!r})"
    else:
        text = " ".join(str(exc).split())
    return f"error: {type(exc).__name__}" + (f": {text[:200]}" if text else "")


class Channel:
    """The child's end of the pipe: one JSON value per line."""

    def __init__(self, fd: int):
        self.fd = fd

    def send(self, value: Any) -> None:
        """Send `value` (JSON: NaN and inf allowed, floats exact) to the parent."""
        self._write({"value": value})

    def tick(self, where: str) -> None:
        """The body starts `where` (e.g. "slot 3 of replica 0"): the time limit counts from now."""
        self._write({"tick": where})

    def warn(self, message, category, filename, lineno, file=None, line=None) -> None:
        """`warnings.showwarning` in the child: the warning goes to the parent."""
        self._write({"warning": [str(message), category.__name__, str(filename), int(lineno)]})

    def _write(self, message: dict) -> None:
        data = (json.dumps(message) + "\n").encode()
        while data:
            data = data[os.write(self.fd, data):]


def run_isolated(body: Callable[[Channel], None], time_limit: float = 0.0,
                 memory_mb: int | None = None) -> tuple[list, str | None]:
    """Run ``body(channel)`` in a forked child; the values it sent and why it ended early (None: it returned).

    `time_limit` s (0: none) between two messages (`Channel.send`, `Channel.tick`); `memory_mb` MB of address
    space the child may add (default `memory_limit()`; 0: none).  A Ctrl-C or any exception here ends the child
    before it propagates."""
    memory_mb = memory_limit() if memory_mb is None else memory_mb
    for stream in (sys.stdout, sys.stderr):        # nothing buffered here is written twice by the child
        with contextlib.suppress(Exception):
            stream.flush()
    parent = os.getpid()
    r, w = os.pipe()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)      # Python >= 3.12: a fork of a process with threads
        pid = os.fork()
    if pid == 0:                                                  # the child: never returns
        try:
            os.close(r)
            _detach(parent, memory_mb)
            warnings.showwarning = Channel(w).warn
            try:
                body(Channel(w))
            except BaseException as exc:   # noqa: BLE001 - whatever the body let through is the child's end
                Channel(w)._write({"raised": fault(exc)})
            else:
                Channel(w)._write({"done": True})
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(BaseException):
                    stream.flush()
            os._exit(0)
    os.close(w)
    with contextlib.suppress(OSError):
        os.setpgid(pid, pid)                                      # also here: no race with the child's own call
    try:
        values, ended, where = _listen(r, pid, time_limit)
        if ended == "ended":
            ended = f"{_why(pid)} during {where}"
        return values, ended
    finally:
        os.close(r)
        for kill, target in ((os.killpg, pid), (os.kill, pid)):   # the child and anything it started; the child
            with contextlib.suppress(OSError):                    # itself if its group could not be made
                kill(target, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)


def _detach(parent: int, memory_mb: int) -> None:
    """The child's set-up: its own process group, default signals, the parent-death signal, the memory limit."""
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    with contextlib.suppress(ValueError, OSError):
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGALRM):
            signal.signal(sig, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:                                    # the parent ended before the signal was set
        os._exit(1)
    if memory_mb:
        with contextlib.suppress(OSError, ValueError):
            with open("/proc/self/statm") as f:
                size = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            soft, hard = resource.getrlimit(resource.RLIMIT_AS)
            limit = size + memory_mb * 2 ** 20
            if hard != resource.RLIM_INFINITY:
                limit = min(limit, hard)
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _listen(r: int, pid: int, time_limit: float) -> tuple[list, str | None, str]:
    """Read the child's messages until it is done (values, None), its pipe closes or it ends (values, "ended"), or
    it breaks the time limit or the format (values, the reason); and where the child last said it was."""
    try:
        pidfd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        pidfd = None
    values: list = []
    where, last, buf = "its start-up", time.monotonic(), b""
    try:
        while True:
            wait = None
            if time_limit:
                wait = last + time_limit - time.monotonic()
                if wait <= 0:
                    return values, f"time limit: {where} took more than {time_limit:g} s (--method-time-limit)", where
            ready = select.select([r] if pidfd is None else [r, pidfd], [], [], wait)[0]
            if not ready:
                continue
            if r not in ready:                                    # the child ended: what it wrote is in the pipe
                os.set_blocking(r, False)
            try:
                chunk = os.read(r, 1 << 16)
            except BlockingIOError:
                chunk = b""
            if not chunk:
                return values, "ended", where
            *lines, buf = (buf + chunk).split(b"\n")
            if len(buf) > MAX_MESSAGE:
                return values, f"the process sent a message of more than {MAX_MESSAGE} bytes", where
            for line in lines:
                try:
                    message = json.loads(line)
                except ValueError:
                    return values, "the process sent a message that is not JSON", where
                last = time.monotonic()
                if not isinstance(message, dict):
                    return values, "the process sent a message that is not an object", where
                if message.get("done") is True:
                    return values, None, where
                if "raised" in message:
                    return values, " ".join(str(message["raised"]).split())[:300], where
                if "tick" in message:
                    where = " ".join(str(message["tick"]).split())[:100]
                elif "warning" in message:
                    _warn(message["warning"])
                elif "value" in message:
                    values.append(message["value"])
                else:
                    return values, "the process sent a message of unknown kind", where
    finally:
        if pidfd is not None:
            os.close(pidfd)


def _warn(warning) -> None:
    """Show a warning the child showed, here (its category by name: a built-in one, else UserWarning)."""
    with contextlib.suppress(TypeError, ValueError):
        text, name, filename, lineno = warning
        category = getattr(builtins, str(name), None)
        if not (isinstance(category, type) and issubclass(category, Warning)):
            category = UserWarning
        warnings.warn_explicit(str(text)[:1000], category, str(filename), int(lineno), registry=_SHOWN)


def _why(pid: int) -> str:
    """How a child that closed its pipe before it was done ended (without reaping it: its process group stays
    valid to kill)."""
    deadline = time.monotonic() + REAP_GRACE
    while (res := os.waitid(os.P_PID, pid, os.WEXITED | os.WNOWAIT | os.WNOHANG)) is None:
        if time.monotonic() > deadline:
            return "the process closed its pipe and did not end"
        time.sleep(0.002)
    if res.si_code == os.CLD_EXITED:
        return f"the process ended with exit status {res.si_status}"
    name = signal.Signals(res.si_status).name if res.si_status in signal.valid_signals() else str(res.si_status)
    return f"the process was killed by {name}" + (" (out of memory?)" if res.si_status == signal.SIGKILL else "")
