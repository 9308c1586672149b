"""`compare.progress.Progress` on a scripted backend and clock: what it shows (tasks done of all, running,
elapsed, ETA, the last task), on a terminal (one line redrawn in place, cut to the terminal's width) and piped (a
line when the work starts and one per finished task, each with its newline); quiet, nothing."""

import io
import time

import pytest

from compare import executors, progress
from compare.progress import Progress


class Scripted(executors.Backend):
    def __init__(self, submitted=0, done=0, running=0, workers=1):
        super().__init__()
        self.submitted, self.done, self._running, self.workers = submitted, done, running, workers

    def running(self):
        if isinstance(self._running, Exception):
            raise self._running
        return self._running


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


class Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def clock(monkeypatch):
    c = Clock(100.0)
    monkeypatch.setattr(progress.time, "perf_counter", c)
    return c


def test_the_status_counts_tasks_and_estimates_the_rest(clock):
    p = Progress(10, 2, "run", lambda r: f"run {r}", stream=io.StringIO())
    assert p.status() == "2/10 runs"
    b = Scripted(submitted=8, done=0, running=2)
    p.begin(b)
    clock.t = 112.4
    assert p.status() == "2/10 runs, 2 running, 12 s, ETA ?"
    b.done = 3                                                   # 5 of 10; 12.4 s / 3 x 5 left = 20.7 s
    assert p.status() == "5/10 runs, 2 running, 12 s, ETA 21 s"
    b._running = ConnectionError("gone")                         # a cluster that does not answer: '?'
    assert ", ? running," in p.status()
    b.done = 8
    assert p.status().startswith("10/10 runs") and p.status().endswith("ETA 0 s")


@pytest.mark.parametrize("width", [20, 40, 79, 200])
def test_the_terminal_line_fits_its_width(clock, width):
    p = Progress(1000, 0, "task", lambda r: f"point {r}, run {r} " + "x" * 300, stream=io.StringIO())
    p.begin(Scripted(submitted=1000, done=10, running=2))
    p.finished(7)
    line = p.line(width)
    assert len(line) <= width and "\n" not in line
    assert (p.status() in line) == (width >= 79)


def test_piped_it_prints_a_line_as_the_work_starts_and_one_per_finished_task(clock):
    stream = io.StringIO()
    p = Progress(3, 1, "run", lambda r: f"run {r}", stream=stream, prog="compare")
    b = Scripted(submitted=2, workers=2)
    p.begin(b)
    assert stream.getvalue() == "compare: 2 runs to run (1 already finished) on 2 workers\n"   # before any result
    b.done = 1
    p.finished(4)
    lines = stream.getvalue().splitlines(keepends=True)
    assert len(lines) == 2 and lines[1].startswith("compare: run 4 finished: 2/3 runs") and lines[1].endswith("\n")
    p.stop()
    assert "\r" not in stream.getvalue() and stream.getvalue().count("\n") == 2    # nothing more, no bar


def test_on_a_terminal_one_line_is_redrawn_in_place_and_closed():
    stream = Tty()
    p = Progress(1, 0, "run", str, stream=stream, interval=0.01)
    p.begin(Scripted(submitted=1))
    deadline = time.monotonic() + 5
    while stream.getvalue().count("\r") < 3 and time.monotonic() < deadline:   # redrawn before any task ends
        time.sleep(0.01)
    p.finished("a")
    p.stop()
    text = stream.getvalue()
    assert text.count("\r") >= 3 and text.count("\n") == 1 and text.endswith("\033[K\n")
    assert "last a" in text.split("\r")[-1]


def test_quiet_shows_nothing():
    for stream in (io.StringIO(), Tty()):
        p = Progress(2, 0, "run", lambda r: f"done {r}", quiet=True, stream=stream)
        p.begin(Scripted())
        p.finished("a")
        p.stop()
        assert stream.getvalue() == ""


def test_it_writes_to_stderr_by_default(capsys):
    p = Progress(1, 0, "run", str)
    p.begin(Scripted())
    p.stop()
    assert capsys.readouterr().err == "compare: 1 run to run on 1 worker\n"


def test_a_stream_without_isatty_is_piped():
    class Bare:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    stream = Bare()
    p = Progress(1, 0, "run", str, stream=stream)
    p.begin(Scripted())
    p.stop()
    assert stream.text == "compare: 1 run to run on 1 worker\n"
