"""Plug-in policies (``misbehaving:Class``) that misbehave in slot 2 of every trajectory, for tests/test_isolation.py.

Each flies B1 (hold the start, delta*) in slot 1, so a plan is under way when it misbehaves.  `PIDS`, if set in the
environment, names a file each appends its process ID to before it misbehaves.
"""

import os
import signal
import sys
import time

import numpy as np

from rhao.baselines import B1Static


class _Misbehaving(B1Static):
    def step(self, obs):
        if obs.t == 2:
            if os.environ.get("PIDS"):
                with open(os.environ["PIDS"], "a") as f:
                    f.write(f"{os.getpid()}\n")
            return self.misbehave(super().step(obs))
        return super().step(obs)

    def misbehave(self, decision):
        raise NotImplementedError


class ExitZero(_Misbehaving):
    name = "exit-zero"

    def misbehave(self, decision):
        sys.exit(0)


class ExitThree(_Misbehaving):
    name = "exit-three"

    def misbehave(self, decision):
        sys.exit(3)


class HardExit(_Misbehaving):
    name = "hard-exit"

    def misbehave(self, decision):
        os._exit(0)


class Interrupts(_Misbehaving):
    name = "interrupts"

    def misbehave(self, decision):
        raise KeyboardInterrupt


class RaisesBase(_Misbehaving):
    name = "raises-base"

    def misbehave(self, decision):
        raise BaseException("not an Exception")


class KillsItself(_Misbehaving):
    name = "kills-itself"

    def misbehave(self, decision):
        os.kill(os.getpid(), signal.SIGKILL)


class TerminatesItself(_Misbehaving):
    name = "terminates-itself"

    def misbehave(self, decision):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(60)


class Sleeps(_Misbehaving):
    name = "sleeps"

    def misbehave(self, decision):
        time.sleep(3600)


class Spins(_Misbehaving):
    name = "spins"

    def misbehave(self, decision):
        while True:
            pass


class Hogs(_Misbehaving):
    """Allocates (and touches) 64 MB at a time, without end."""
    name = "hogs"

    def misbehave(self, decision):
        kept = []
        while True:
            kept.append(np.ones(8 * 2 ** 20))


class NaNPositions(_Misbehaving):
    name = "nan-positions"

    def misbehave(self, decision):
        decision.muav = np.full_like(decision.muav, np.nan)
        return decision


class InfPosition(_Misbehaving):
    name = "inf-position"

    def misbehave(self, decision):
        decision.muav = decision.muav.copy()
        decision.muav[0, 0] = np.inf
        return decision


class HugePosition(_Misbehaving):
    name = "huge-position"

    def misbehave(self, decision):
        decision.muav = decision.muav.copy()
        decision.muav[1, 1] = -1.7e308
        return decision


class NaNLog(_Misbehaving):
    """A finite plan whose per-slot log claims NaN SOCP failures."""
    name = "nan-log"

    def misbehave(self, decision):
        decision.log = {**decision.log, "socp_failures": float("nan")}
        return decision
