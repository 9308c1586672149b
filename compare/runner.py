"""One run loop for `compare` and `compare sweep`: tasks -> executor -> checkpoint store -> outputs.

A command describes itself as a `Job` (its tasks, how a task is checkpointed and reused, how the
outputs are written); `run_job` does the rest the same way for both: reuse the finished tasks of a
resumed store, run the others on the executor (`compare.executors.open_executor`, or
`compare.cluster.open_cluster` with a scheduler), checkpoint each as it finishes (showing
`compare.progress.Progress`), write the outputs into a fresh marked folder with the executor's record,
move it into place, remove the partial folder.
Every fault ends in one message and one exit status (0 done, 1 failed, 2 refused, 130 stopped by a
signal), with the finished tasks kept for ``--resume`` whenever there are any.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Hashable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import checkpoint, cluster
from .errors import UsageError
from .executors import InProcess, execute, open_executor
from .outputs import OutputFolder
from .progress import Progress
from .signals import Signals, Terminated


@dataclass
class Job:
    """What a command runs and how; the callables are the command's, the policy is `run_job`'s."""
    prog: str                                        # "compare" or "compare sweep", in messages
    unit: str                                        # what a task is called: "run", "task"
    out: Path                                        # the resolved output folder
    tasks: list                                      # in output order
    key: Callable[[Any], Hashable]                   # a task's or a result's identity
    function: Callable[[], Callable]                 # -> fn(task) -> result (looked up when the run starts)
    create: Callable[[], checkpoint.Store]           # the store of a fresh run
    save: Callable[[checkpoint.Store, Any, Any, float], None]          # (store, task, result, elapsed)
    load: Callable[[checkpoint.Store, list], tuple[dict, float, dict]]  # -> done, elapsed, {key: why}
    write: Callable[[Path, list, float, dict], Any]  # (folder, results in task order, wall s, executor) -> summary
    describe: Callable[[Any], str]                   # a finished result, for the progress bar
    name: Callable[[Hashable], str]                  # a key in a warning, e.g. "run 3"
    jobs: int = 1
    scheduler: str | None = None
    worker_timeout: float = 120.0                    # s a cluster may take to offer its first worker
    quiet: bool = False


def run_job(job: Job, store: checkpoint.Store | None, signals: Signals) -> tuple[int, Any]:
    """Run `job` (resuming `store` if given); the exit status and, on success, what `job.write` returned."""
    out, prog, unit = job.out, job.prog, job.unit
    partial = checkpoint.partial_folder(out)
    created = store is None
    done: dict = {}
    total = len(job.tasks)
    output = None                                    # the new output folder, written aside (OutputFolder)
    written = None
    resume = f"'{prog} --resume {out}'"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        before = 0.0
        if store is not None:
            done, before, rejected = job.load(store, job.tasks)
            for key, why in rejected.items():
                print(f"{prog}: warning: the checkpoint of {job.name(key)} in {partial} is {why}; recomputing it",
                      file=sys.stderr)
            if not job.quiet:
                print(f"{prog}: resuming {out}: {len(done)} of {total} {unit}s already finished", file=sys.stderr)
        todo = [t for t in job.tasks if job.key(t) not in done]
        by_key = {job.key(t): t for t in todo}
        progress = Progress(total, len(done), unit, job.describe, quiet=job.quiet, prog=prog)
        clock = time.perf_counter()
        opened = (cluster.open_cluster(job.scheduler, job.worker_timeout, prog) if job.scheduler else
                  open_executor(job.jobs, len(todo)))
        with opened as backend:
            signals.in_process = isinstance(backend, InProcess)
            if store is None:
                store = job.create()
            progress.begin(backend)
            try:
                for res in execute(job.function(), todo, backend):
                    signals.raise_if_signalled()   # a task interrupted inside Ipopt is not finished
                    key = job.key(res)
                    job.save(store, by_key[key], res, before + time.perf_counter() - clock)
                    done[key] = res
                    progress.finished(res)
            finally:
                progress.stop()
            executor = backend.record()
        results = [done[job.key(t)] for t in job.tasks]
        output = OutputFolder(out)
        written = job.write(output.folder, results, before + time.perf_counter() - clock, executor)
        output.commit()
        store.remove()
    except KeyboardInterrupt as exc:
        signals.stop_nudging()
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        if output is not None and output.in_place:   # the signal came after the swap: the results are complete
            store.remove()
            print(f"\n{prog}: {what} after the results were complete: {out} holds the new results of all {total} "
                  f"{unit}s", file=sys.stderr)
        elif partial.is_dir() and (done or not created):
            print(f"\n{prog}: {what} after {len(done)} of {total} {unit}s; {out} was left as it was. The finished "
                  f"{unit}s are kept in {partial}: complete them with {resume}", file=sys.stderr)
        else:
            if created and store is not None:
                store.remove()
            print(f"\n{prog}: {what} before any {unit} finished; {out} was left as it was and nothing was kept",
                  file=sys.stderr)
        return 130, None
    except UsageError as exc:               # a refused folder or an unreachable scheduler
        print(f"{prog}: error: {exc}{_kept(partial, done, unit, resume)}", file=sys.stderr)
        return 2, None
    except cluster.SchedulerLost as exc:
        kept = _kept(partial, done, unit, resume)
        again = f" once the scheduler and its workers run again ({cluster.GUIDE})" if kept else ""
        print(f"\n{prog}: error: {exc} after {len(done)} of {total} {unit}s; {out} was left as it was{kept}{again}",
              file=sys.stderr)
        return 1, None
    except BrokenProcessPool:
        print(f"\n{prog}: error: a worker process died (killed, or out of memory) after {len(done)} of {total} "
              f"{unit}s; {out} was left as it was{_kept(partial, done, unit, resume)}", file=sys.stderr)
        return 1, None
    except OSError as exc:
        if created and not done and store is not None:
            store.remove()
        print(f"{prog}: error: cannot write the results: {exc}{_kept(partial, done, unit, resume)}", file=sys.stderr)
        return 1, None
    except Exception as exc:  # noqa: BLE001 - a task that failed: keep the finished ones, say how to continue
        text = " ".join(str(exc).split())[:300]
        print(f"\n{prog}: error: a {unit} failed ({type(exc).__name__}: {text}) after {len(done)} of {total} "
              f"{unit}s{_kept(partial, done, unit, resume)}", file=sys.stderr)
        return 1, None
    finally:
        if output is not None:
            output.discard()
        if store is not None:
            store.close()
    return 0, written


def _kept(partial: Path, done: dict, unit: str, resume: str) -> str:
    return f". The finished {unit}s are kept in {partial}: complete them with {resume}" \
        if partial.is_dir() and done else ""
