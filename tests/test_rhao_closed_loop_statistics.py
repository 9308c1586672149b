"""The compiled Block 2 against the array oracle in closed loop, judged statistically (slow).

Faithful RHAO's closed loop is chaotic: two replicas of one realisation (an initial estimate perturbed by a
relative 1e-12) differ in mean rho by 1.4 % (standard deviation of the per-trajectory difference, measured on 10
realisations x 4 replicas of the default scenario), so old and new are compared as two samples of that chaos: the
paired difference in mean rho, with the two-stage bootstrap interval of `compare.statistics.mean_ci` (runs, then
replicas), must lie inside +-0.5 % of the old mean, with a half-width of at most 0.25 %.  On 60 realisations x 3
replicas the half-width was 0.30 % (the interval -0.22 % to +0.39 %), so this test uses 60 x 6: about 0.30 % *
sqrt(180 / 360) = 0.21 %.  The feasibility rates' exact intervals must overlap.  rhao-mm and rhao-prox are not
chaotic: old and new agree per run to 1e-6 relative (measured: 2.3e-9 and 2.2e-16 on these 60 runs).  Measured:
+0.040 % [-0.184 %, +0.272 %], feasible 56 (old) and 51 (new) of 360; 5 min 40 s wall, 4 min CPU, with other work
on the 2 cores.
"""

import numpy as np
import pytest

from compare.statistics import mean_ci, rate_ci
from ocp import Scenario, draw_realisation, evaluate
from rhao import RHAOSettings, run
from rhao.policy import RHAO, RHAOMonotone
from rhao.prox import RHAOProximal

SC = Scenario()                      # N = 3, M = 2, T = 60
RUNS = range(60)
REPLICAS = range(6)


def _score(policy, real, replica):
    m = evaluate(run(SC, real, policy, replica=replica), real.target_positions, SC)
    return m.mean_rho, m.feasible


@pytest.mark.slow
def test_compiled_rhao_matches_the_oracle_in_distribution_and_the_non_chaotic_variants_per_run():
    old, new = RHAO(SC, RHAOSettings(kernel="array")), RHAO(SC)
    rho = {"old": [], "new": []}
    feasible = {"old": 0, "new": 0}
    runs = []
    for r in RUNS:
        real = draw_realisation(SC, 0, r)
        for k in REPLICAS:
            for name, policy in (("old", old), ("new", new)):
                value, ok = _score(policy, real, k)
                rho[name].append(value)
                feasible[name] += ok
            runs.append(r)
    old_rho, new_rho = np.array(rho["old"]), np.array(rho["new"])
    mean, lo, hi = mean_ci(new_rho - old_rho, runs)
    scale = old_rho.mean()
    print(f"paired difference {mean / scale:+.3%} [{lo / scale:+.3%}, {hi / scale:+.3%}], feasible {feasible} "
          f"of {len(runs)}")
    assert -0.005 * scale < lo <= mean <= hi < 0.005 * scale, (mean / scale, lo / scale, hi / scale)
    assert (hi - lo) / 2 <= 0.0025 * scale, (hi - lo) / 2 / scale
    trials = len(runs)
    _, old_lo, old_hi = rate_ci(feasible["old"], trials)
    _, new_lo, new_hi = rate_ci(feasible["new"], trials)
    assert old_lo <= new_hi and new_lo <= old_hi, (feasible, trials)
    for cls in (RHAOMonotone, RHAOProximal):
        a, b = cls(SC, RHAOSettings(kernel="array")), cls(SC)
        worst = 0.0
        for r in RUNS:
            real = draw_realisation(SC, 0, r)
            old_value, new_value = _score(a, real, 0)[0], _score(b, real, 0)[0]
            worst = max(worst, abs(new_value / old_value - 1))
            assert new_value == pytest.approx(old_value, rel=1e-6), (cls.name, r)
        print(f"{cls.name}: largest relative difference per run {worst:.1e}")
