"""A helper the resume tests share: count (and optionally interrupt) the runs a comparison computes."""

import compare.experiment as experiment


def counting_runs(monkeypatch, interrupt_at=None):
    """Record the runs `compare.experiment.run_task` computes; raise KeyboardInterrupt when asked for call
    number `interrupt_at`.  Returns the list of run numbers, filled as the runs are computed."""
    calls = []
    real = experiment.run_task

    def run_task(task):
        calls.append(task.run)
        if len(calls) == interrupt_at:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(experiment, "run_task", run_task)
    return calls
