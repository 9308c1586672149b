"""Study 1d: the compiled Block 2 against today's array implementation (the oracle), interleaved in one run.

For N = 3 and N = 20 (M = ceil(N/2), T = 60, run 0 of seed 0) and each of rhao, rhao-mm and rhao-prox, the
closed loop runs alternately with ``RHAOSettings(kernel="array")`` (old) and the default compiled kernel (new),
`rounds` times each; the CPU time per slot (the process's, over the closed loop; the policy is built before) is
the median over the rounds.  The targets are issue 32's, scaled by the old faithful RHAO's time on this machine:
1.5 ms * (old / 4.1 ms) at N = 3 and 15 ms * (old / 18.2 ms) at N = 20, for all three methods.
"""

from __future__ import annotations

import math
import statistics
import time

import pandas as pd

from ocp import draw_realisation
from rhao import RHAOSettings, run
from rhao.policy import RHAO, RHAOMonotone
from rhao.prox import RHAOProximal

from .common import show, swarm, write

METHODS = {"rhao": RHAO, "rhao-mm": RHAOMonotone, "rhao-prox": RHAOProximal}
TARGETS = {3: (1.5, 4.1), 20: (15.0, 18.2)}     # N: (target ms, old faithful RHAO's ms where it was set)


def _cpu_per_slot(policy, sc, real) -> float:
    c0 = time.process_time()
    run(sc, real, policy)
    return 1e3 * (time.process_time() - c0) / sc.horizon


def study(sizes=(3, 20), horizon: int = 60, rounds: int = 3) -> pd.DataFrame:
    rows = []
    for n in sizes:
        sc = swarm(n, horizon)
        real = draw_realisation(sc, 0, 0)
        times = {}
        for name, cls in METHODS.items():
            policies = {"old": cls(sc, RHAOSettings(kernel="array"))}
            c0 = time.process_time()
            policies["new"] = cls(sc)                     # builds the CasADi Functions
            build = 1e3 * (time.process_time() - c0)
            samples = {"old": [], "new": []}
            for _ in range(rounds):                       # interleaved: old, new, old, new, ...
                for kernel in ("old", "new"):
                    samples[kernel].append(_cpu_per_slot(policies[kernel], sc, real))
            times[name] = {k: statistics.median(v) for k, v in samples.items()}
            times[name]["build"] = build
        target_ms, where = TARGETS.get(n, (math.nan, math.nan))
        target = target_ms * times["rhao"]["old"] / where
        for name, t in times.items():
            rows.append({"N": n, "M": math.ceil(n / 2), "method": name, "old_cpu_ms_per_slot": t["old"],
                         "new_cpu_ms_per_slot": t["new"], "speed_up": t["old"] / t["new"],
                         "target_ms": target, "target_met": bool(t["new"] <= target),
                         "new_build_ms": t["build"], "rounds": rounds})
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    df = study(sizes=(3, 20), horizon=10 if quick else 60, rounds=1 if quick else 3)
    write("rhao_speed", df)
    show("compiled Block 2 (new) against the array oracle (old), interleaved: CPU ms per slot, median of the "
         "rounds; target = issue 32's scaled by the old faithful RHAO's time here", df)
    return df
