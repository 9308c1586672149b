"""Baselines B1-B4 (paper Sec. IV-B) and b2-deflect, each a small `Policy`.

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


def deflect(start: np.ndarray, goal: np.ndarray, placed: list[np.ndarray], step: float, d_safe: float
            ) -> tuple[np.ndarray, float]:
    """The point nearest to `goal` in MUAV's speed ball that keeps d_safe from every MUAV already placed.

    Horizontal geometry (every MUAV flies at the same altitude): the feasible set is the disk
    ||x - start|| <= step minus the open disks ||x - p|| < d_safe around each placed p.  Its point nearest
    to `goal` (which lies in the speed disk) is `goal` itself, or the radial projection of `goal` onto one
    of the bounding circles, or a corner where two of the circles cross (the nearest point of a set bounded
    by circular arcs is on an arc's interior only where the distance to `goal` is stationary along that
    circle).  All candidates are enumerated and the nearest feasible one is returned, so the result is
    exact, not iterative.

    Returns
    -------
    (point, gap)
        The placed point (3,) and its smallest distance to the MUAVs in `placed` (inf if none).  If no
        point of the speed disk keeps d_safe from all of them (the disks cover it), the candidate with
        the largest smallest distance is returned and gap < d_safe says by how much C7a is broken.
    """
    origin = np.asarray(start[:2], float)                 # work relative to the start: well conditioned
    pts = np.array([p[:2] for p in placed]).reshape(-1, 2) - origin
    c0, g = np.zeros(2), np.asarray(goal[:2], float) - origin
    ring = d_safe * (1 + 1e-9)                           # a hair outside, so that round-off keeps C7a
    ball = step * (1 - 1e-12)
    circles = [(c0, ball)] + [(p, ring) for p in pts]
    cand = [g, c0]                                       # the greedy step, and hovering
    for c, r in circles:
        v = g - c
        n = float(np.linalg.norm(v))
        dirs = [v / n] if n > 1e-12 else [np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, 2 * np.pi, 16,
                                                                                              endpoint=False)]
        cand += [c + r * u for u in dirs]
    for i in range(len(circles)):
        for j in range(i + 1, len(circles)):
            cand += _circle_crossings(*circles[i], *circles[j])
    cand = np.array(cand)
    gaps = np.min(np.linalg.norm(cand[:, None, :] - pts[None, :, :], axis=-1), axis=1) if len(pts) else \
        np.full(len(cand), np.inf)
    inside = np.linalg.norm(cand - c0, axis=1) <= step * (1 + 1e-9)
    ok = inside & (gaps >= d_safe)
    if ok.any():
        k = np.flatnonzero(ok)[np.argmin(np.linalg.norm(cand[ok] - g, axis=1))]
    else:
        k = np.flatnonzero(inside)[np.argmax(gaps[inside])]
    out = np.asarray(start, float).copy()
    out[:2] = origin + cand[k]
    return out, float(gaps[k])


def _circle_crossings(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> list[np.ndarray]:
    """The (0, 1 or 2) points where two circles in the plane cross."""
    v = c2 - c1
    d = float(np.linalg.norm(v))
    if d == 0 or d > r1 + r2 or d < abs(r1 - r2):
        return []
    a = (r1 ** 2 - r2 ** 2 + d ** 2) / (2 * d)
    h = np.sqrt(max(r1 ** 2 - a ** 2, 0.0))
    mid, perp = c1 + a * v / d, np.array([-v[1], v[0]]) / d
    return [mid + h * perp, mid - h * perp]


class B3Greedy(Policy):
    """B3-Pure greedy: toward the target estimate with delta* and a collision-avoidance deflection,
    decided MUAV by MUAV (index order), without SCA.

    Deflection (`deflect`): MUAV n takes the point of its speed ball nearest to its greedy step that is
    at least d_safe from every MUAV already placed this slot.  Such a point exists unless the placed
    MUAVs' d_safe disks cover the whole speed ball (impossible for N <= 3 when d_safe < v_max tau: two
    disks of radius d_safe cannot cover a disk of a larger radius); then the MUAV takes the point of the
    ball farthest from them, and the slot's log names it (``c7a_unresolved``: (MUAV, gap in m)) while
    the evaluator reports the C7a violation.  Not repaired otherwise.
    """

    name = "b3-greedy"
    fixed_delta: float | None = None              # None: delta* at the new positions

    def step(self, obs: Observation) -> Decision:
        sc = self.sc
        step, d_safe = sc.fleet.v_max_muav * sc.tau, sc.fleet.d_safe
        placed: list[np.ndarray] = []
        unresolved = []
        for n, start in enumerate(obs.muav):
            q, gap = deflect(start, toward(start, obs.xi_pred, step), placed, step, d_safe)
            if gap < d_safe:
                unresolved.append((n, gap))
            placed.append(q)
        q = np.array(placed)
        pairs = assign_chargers(obs.muav, obs.cuav, obs.muav_battery, sc.energy.b_trig)
        cuav, a, p = self.charge(obs, q, pairs)
        delta = delta_star(q, sc) if self.fixed_delta is None else np.full(len(q), self.fixed_delta)
        return Decision(q, delta, cuav, a, p, dict(pairs=pairs, c7a_unresolved=unresolved))


class B2Deflect(B3Greedy):
    """``b2-deflect`` (ours): B3's geometry (greedy pursuit with the deflection) with B2's fixed delta = 0.5.

    Beside B3 it isolates what the paper says B2 isolates, the gain of the time split alone: the two differ
    only in delta.  The literal B2 (`B2FixedDelta`, no deflection) also stacks its MUAVs on the target.
    """

    name = "b2-deflect"
    fixed_delta = 0.5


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
