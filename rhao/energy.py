"""Energy-aware variants of RHAO (ours, not the paper's): what a reader would try after RHAO runs MUAVs dry.

RHAO runs MUAVs dry on most runs of the default scenario (docs/paper.md): Block 2 has no energy term, so its
steps land on the edge of the speed ball (~250 W against 127 W at the minimum-power speed), and Blocks 1
and 3 react late.  Each variant changes Block 1 or Block 3 only; Blocks 2 and 4 are RHAO's.

- ``rhao-early``: Block 1 admits a MUAV from B_n < 1.5 B_trig (9 kJ at the default) instead of B_trig.
- ``rhao-crit``: Block 1's Hungarian cost is criticality-weighted, cost_nm = d_nm / (v_max^c tau)
  + B_n / ((P(0) + P_tx) tau): slots for the CUAV to get there plus slots of hovering left in the battery.
  A per-MUAV term leaves the matching unchanged when every candidate gets a CUAV; when there are more
  candidates than CUAVs it keeps the most critical ones instead of the nearest.
- ``rhao-follow``: Block 3 lets unassigned CUAVs follow the formation instead of hovering where they are:
  each flies (at most v_max^c tau per slot) toward the point on its own bearing from the MUAVs' centroid at
  the formation's radius (the largest MUAV distance from the centroid), and holds when it is already within
  that radius.  A follower that would come within d_safe of another CUAV holds instead (it has the lowest
  priority of the paper's rule), so C7b is kept as in RHAO.
- ``rhao-energy``: all three.
"""

from __future__ import annotations

import numpy as np

from ocp import model

from .blocks import assign_chargers
from .policy import RHAO, Observation


class RHAOEnergy(RHAO):
    """``rhao-energy``: RHAO with the earlier trigger, the criticality-weighted cost and following CUAVs."""

    name = "rhao-energy"
    trigger_factor = 1.5
    critical = True
    follow = True

    def admission(self, obs: Observation) -> list[tuple[int, int]]:
        sc = self.sc

        def critical(distance, cand):              # slots for the CUAV to get there + slots of hovering left
            hover = (float(model.propulsion_power(0.0, sc.propulsion)) + sc.radio.p_tx) * sc.tau
            return distance / max(sc.fleet.v_max_cuav * sc.tau, 1e-300) + (obs.muav_battery[cand] / hover)[:, None]

        return assign_chargers(obs.muav, obs.cuav, obs.muav_battery, self.trigger_factor * sc.energy.b_trig,
                               critical if self.critical else None)

    def cuav_flight(self, obs: Observation, muav_now: np.ndarray, pairs) -> np.ndarray:
        new = super().cuav_flight(obs, muav_now, pairs)            # RHAO's Block 3: conflict-free
        if not self.follow:
            return new
        sc = self.sc
        centre = muav_now.mean(axis=0)
        radius = float(np.max(np.linalg.norm(muav_now - centre, axis=1)))
        step = sc.fleet.v_max_cuav * sc.tau
        assigned = {m for _, m in pairs}
        followers = []
        for m in range(len(new)):
            if m in assigned:
                continue
            away = obs.cuav[m] - centre
            dist = float(np.linalg.norm(away[:2]))
            if dist <= radius:
                continue
            goal = centre + away * (radius / dist)
            gap = goal - obs.cuav[m]
            gap[2] = 0.0
            length = float(np.linalg.norm(gap))
            new[m] = obs.cuav[m] + min(step, length) * gap / length
            followers.append(m)
        while True:                                                # followers yield to every other CUAV
            clash = [(i, j) for i in range(len(new)) for j in range(i + 1, len(new))
                     if np.linalg.norm(new[i] - new[j]) < sc.fleet.d_safe and (i in followers or j in followers)]
            if not clash:
                return new
            i, j = clash[0]
            hold = i if i in followers else j
            new[hold] = obs.cuav[hold]
            followers.remove(hold)


class RHAOEarly(RHAOEnergy):
    """``rhao-early``: RHAO with Block 1 triggered at 1.5 B_trig."""
    name = "rhao-early"
    critical = False
    follow = False


class RHAOCritical(RHAOEnergy):
    """``rhao-crit``: RHAO with the criticality-weighted assignment cost."""
    name = "rhao-crit"
    trigger_factor = 1.0
    follow = False


class RHAOFollow(RHAOEnergy):
    """``rhao-follow``: RHAO whose unassigned CUAVs follow the formation."""
    name = "rhao-follow"
    trigger_factor = 1.0
    critical = False
