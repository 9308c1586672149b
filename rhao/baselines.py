"""Baselines B1-B4 (paper Sec. IV-B), each a small `Policy`.

The paper names each baseline's trajectory and time-split rule; for admission and WPT it says
only that B1 uses nearest-neighbour admission and B4 random pairs.  Our reading (docs/methods.md):
B2 and B3 use RHAO's Block 1 (Hungarian admission of energy-critical MUAVs); every baseline then
uses RHAO's Blocks 3 and 4 (rendezvous flight and capped WPT power) for its pairs.  No baseline
is repaired when it breaks a constraint: the evaluator reports the violation.
"""

from __future__ import annotations

import numpy as np

from .blocks import assign_chargers, delta_star
from .policy import Decision, Observation, Policy


def toward(start: np.ndarray, goal_xy: np.ndarray, step: float) -> np.ndarray:
    """Move horizontally from `start` (3,) toward `goal_xy` (2,) by at most `step` metres."""
    gap = np.asarray(goal_xy[:2], float) - start[:2]
    dist = float(np.linalg.norm(gap))
    out = start.copy()
    if dist > 0:
        out[:2] += min(step, dist) * gap / dist
    return out


def nearest_neighbour_pairs(muav: np.ndarray, cuav: np.ndarray, battery: np.ndarray, b_trig: float):
    """Greedy admission: energy-critical MUAVs, most critical first, each take the nearest free CUAV."""
    free = list(range(len(cuav)))
    pairs = []
    for n in np.argsort(battery, kind="stable"):
        if battery[n] >= b_trig or not free:
            continue
        m = min(free, key=lambda k: float(np.linalg.norm(muav[n] - cuav[k])))
        free.remove(m)
        pairs.append((int(n), int(m)))
    return pairs


class B1Static(Policy):
    """B1-Static: MUAVs hold their initial positions; delta* per slot; nearest-neighbour admission."""

    name = "b1-static"

    def step(self, obs: Observation) -> Decision:
        q = obs.muav.copy()
        pairs = nearest_neighbour_pairs(obs.muav, obs.cuav, obs.muav_battery, self.sc.energy.b_trig)
        cuav, a, p = self.charge(obs, q, pairs)
        return Decision(q, delta_star(q, self.sc), cuav, a, p, dict(pairs=pairs))


class B2FixedDelta(Policy):
    """B2-Fixed-delta greedy: every MUAV flies at full speed toward the target estimate; delta = 0.5."""

    name = "b2-fixed-delta"

    def step(self, obs: Observation) -> Decision:
        step = self.sc.fleet.v_max_muav * self.sc.tau
        q = np.array([toward(p, obs.xi_pred, step) for p in obs.muav])
        pairs = assign_chargers(obs.muav, obs.cuav, obs.muav_battery, self.sc.energy.b_trig)
        cuav, a, p = self.charge(obs, q, pairs)
        return Decision(q, np.full(len(q), 0.5), cuav, a, p, dict(pairs=pairs))


class B3Greedy(Policy):
    """B3-Pure greedy: toward the target estimate with delta* and a collision-avoidance deflection,
    decided MUAV by MUAV (index order), without SCA.

    Deflection: if MUAV n's greedy step ends within d_safe of a MUAV already placed this slot, it
    is pushed radially out to d_safe from that MUAV and pulled back into its speed ball; this is
    repeated a few times.  What is left unresolved is reported by the evaluator, not repaired.
    """

    name = "b3-greedy"

    def step(self, obs: Observation) -> Decision:
        sc = self.sc
        step, d_safe = sc.fleet.v_max_muav * sc.tau, sc.fleet.d_safe
        placed: list[np.ndarray] = []
        for start in obs.muav:
            q = toward(start, obs.xi_pred, step)
            for _ in range(10):
                clash = [p for p in placed if np.linalg.norm(q - p) < d_safe]
                if not clash:
                    break
                away = q - clash[0]
                norm = float(np.linalg.norm(away))
                away = away / norm if norm > 0 else np.array([1.0, 0.0, 0.0])
                q = clash[0] + d_safe * (1 + 1e-9) * away
                move = q - start
                if np.linalg.norm(move) > step:
                    q = start + step * move / np.linalg.norm(move)
            placed.append(q)
        q = np.array(placed)
        pairs = assign_chargers(obs.muav, obs.cuav, obs.muav_battery, sc.energy.b_trig)
        cuav, a, p = self.charge(obs, q, pairs)
        return Decision(q, delta_star(q, sc), cuav, a, p, dict(pairs=pairs))


class B4Random(Policy):
    """B4-Random: uniform random heading and speed in [0, v_max], delta ~ U(0, 1), random WPT pairs
    (a uniformly random one-to-one matching of MUAVs to CUAVs each slot), all from the method's own
    random stream."""

    name = "b4-random"

    def step(self, obs: Observation) -> Decision:
        sc, rng = self.sc, self.rng
        N, M = len(obs.muav), len(obs.cuav)
        heading = rng.uniform(0, 2 * np.pi, N)
        speed = rng.uniform(0, sc.fleet.v_max_muav, N)
        q = obs.muav.copy()
        q[:, 0] += speed * sc.tau * np.cos(heading)
        q[:, 1] += speed * sc.tau * np.sin(heading)
        delta = rng.uniform(0, 1, N)
        k = min(N, M)
        pairs = list(zip(rng.permutation(N)[:k].tolist(), rng.permutation(M)[:k].tolist(), strict=True))
        cuav, a, p = self.charge(obs, q, pairs)
        return Decision(q, delta, cuav, a, p, dict(pairs=pairs))
