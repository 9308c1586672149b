"""The progress of a running command on stderr (`Progress`).

On a terminal it is one line, redrawn in place every `interval` seconds and as each task ends, and cut to the
terminal's width, so it never wraps.  Piped (a log file, ``| tee``, a batch queue) it is one line when the work
starts and one line per finished task, each ending with a newline, so a reader of the pipe sees the progress as
it happens and not only at the end.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from .executors import Backend

BAR = 20                                           # characters of the bar on a terminal


class Progress:
    """Tasks done out of all, running, the elapsed time and an ETA (the remaining tasks times the mean wall time
    per task finished in this invocation), and the last task finished (`describe` of its result)."""

    def __init__(self, total: int, before: int, unit: str, describe: Callable[[Any], str], quiet: bool = False,
                 stream=None, interval: float = 1.0, prog: str = "compare"):
        self.total, self.before, self.unit, self.describe = total, before, unit, describe
        self.quiet, self.prog = quiet, prog
        self.stream = sys.stderr if stream is None else stream
        self.interval = interval
        self.backend: Backend | None = None
        self.last = ""
        self.start = time.perf_counter()
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty is not None and isatty())
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def begin(self, backend: Backend) -> None:
        """Start showing the progress of the tasks on `backend`."""
        self.backend = backend
        self.start = time.perf_counter()
        if self.quiet:
            return
        if not self.terminal:
            todo = self.total - self.before
            already = f" ({self.before} already finished)" if self.before else ""
            workers = f"{backend.workers} worker{'s' * (backend.workers != 1)}"
            self._write(f"{self.prog}: {todo} {self.unit}{'s' * (todo != 1)} to run{already} on {workers}\n")
            return
        self._draw()
        self._thread = threading.Thread(target=self._tick, daemon=True, name="progress")
        self._thread.start()

    def done(self) -> int:
        """Tasks finished, those of an earlier invocation included."""
        return self.before + (self.backend.done if self.backend else 0)

    def status(self) -> str:
        """``3/10 runs, 2 running, 41 s, ETA 95 s``: the counts and times, without the bar."""
        b, done = self.backend, self.done()
        text = f"{done}/{self.total} {self.unit}s"
        if b is not None:
            try:
                running = b.running()
            except Exception:  # noqa: BLE001 - a display: a cluster that does not answer shows '?'
                running = "?"
            elapsed = time.perf_counter() - self.start
            eta = "?" if not b.done else f"{elapsed / b.done * (self.total - done):.0f} s"
            text += f", {running} running, {elapsed:.0f} s, ETA {eta}"
        return text

    def line(self, width: int | None = None) -> str:
        """The terminal's line (without the carriage return), at most `width` characters (default: the
        terminal's width less one)."""
        width = shutil.get_terminal_size().columns - 1 if width is None else width
        fill = BAR * self.done() // self.total if self.total else BAR
        text = f"[{'#' * fill}{'.' * (BAR - fill)}] {self.status()}" + (f" | last {self.last}" if self.last else "")
        return text if len(text) <= width else text[: max(width - 3, 0)] + "..."

    def finished(self, res) -> None:
        """A task finished (its result `res` was checkpointed)."""
        self.last = self.describe(res)
        if self.quiet:
            return
        if self.terminal:
            self._draw()
        else:
            self._write(f"{self.prog}: {self.last} finished: {self.status()}\n")

    def stop(self) -> None:
        """End the display (a terminal's line is closed with a newline)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if not self.quiet and self.terminal and self.backend is not None:
            self._write("\n")
        self.backend = None

    def _write(self, text: str) -> None:
        with self._lock:
            print(text, end="", file=self.stream, flush=True)

    def _draw(self) -> None:
        self._write(f"\r{self.line()}\033[K")

    def _tick(self) -> None:
        while not self._stop.wait(self.interval):
            self._draw()
