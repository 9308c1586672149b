"""``rhao-prox`` (ours): Block 2 as a majorisation-minimisation with a proximal term from a Lipschitz bound.

RHAO's Block 2 minimises the linear surrogate rho_t(q^(l)) + grad^T (q - q^(l)) over the speed balls.  A
linear function is not an upper bound of the non-convex rho_t, so nothing makes rho_t decrease (the paper's
convergence remark does not apply; docs/paper.md measures it).  Adding the proximal term (L/2)||q - q^(l)||^2
with L an upper bound of the curvature of rho_t over the speed balls makes the surrogate a majoriser:

    rho_t(q) <= rho_t(q^(l)) + grad^T (q - q^(l)) + (L/2) ||q - q^(l)||^2     for all q in the speed balls,

(the descent lemma: the second derivative of rho_t along any segment inside the convex product of speed
balls is at most L).  The SOCP minimises this convex quadratic over the speed balls and the linearised
collision constraints, a convex inner approximation of C6a and C7a that contains q^(l).  So
rho_t(q^(l+1)) <= surrogate(q^(l+1)) <= surrogate(q^(l)) = rho_t(q^(l)): the objective never increases, and
the surrogate, bounded below by rho_t >= 0, converges.  This is the form in which the paper's remark holds.

What is held fixed.  As in eq. P2 ("with delta* fixed, Block 2 reduces to min rho_t"), the time split is
delta* at q[t-1] over the slot's SCA iterations; the decision returns delta* at the returned positions (C1),
whose rho_t differs from the fixed-delta one by the change of delta* over one step (~1e-5 of rho here).
The log's ``rho_path`` is the fixed-delta objective (the monotone one) and ``rho_returned`` is rho_t with
delta* at the returned positions.

The bound (`lipschitz_bound`).  With S = J_p + sum_n c_n G(e_n), G(e) = e e^T / ||e||^6, Psi = S^-1 and a unit
direction u = (u_1, ..., u_N) of horizontal moves, the second derivative of rho_t = tr(Psi) is

    2 tr(Psi S' Psi S' Psi) - tr(Psi^2 S'')  <=  2 p^3 ||S'||_F^2 + sqrt(3) p^2 ||S''||_F,

p = lambda_max(J_p^-1) >= ||Psi|| (every J_Mn is PSD), and S', S'' live in the position block, where the
3x3 block of Psi^2 has eigenvalues <= p^2.  Along a unit vector v, with c = cos(e, v),
||D G[v]||_F = sqrt(14 c^2 + 2) / r^5 <= 4 / r^5 and
||D^2 G[v, v]||_F = sqrt((26 c^2 - 6)^2 + 200 c^2 (1 - c^2) + 4 (1 - c^2)^2) / r^6 <= 20 / r^6 (convex in c^2,
largest at c = 1), so by Cauchy-Schwarz

    L = 32 p^3 sum_n c_n^2 / r_n^10 + 20 sqrt(3) p^2 max_n c_n / r_n^6,

c_n = delta_n P_tx / kappa_s and r_n the smallest distance from the predicted target to a point of MUAV n's
speed ball (at the altitude H, so r_n >= |H - z|).  It is valid on the whole product of speed balls, hence
for every SCA iterate of the slot; `tests/test_rhao_prox.py` checks it against finite differences.
"""

from __future__ import annotations

import time

import clarabel
import numpy as np
from scipy import sparse

from ocp.scenario import Scenario

from .blocks import ArrayPhysics, SCAResult, delta_star, move_constraints, slot_rho
from .compiled import CompiledProximalSOCP
from .policy import RHAO, Observation, RHAOSettings

K1 = 4.0        # max over directions of ||D G[v]||_F r^5
K2 = 20.0       # max over directions of ||D^2 G[v, v]||_F r^6


def lipschitz_bound(j_pred: np.ndarray, xi_hat: np.ndarray, start: np.ndarray, deltas: np.ndarray,
                    sc: Scenario) -> float:
    """An upper bound L of the second derivative of rho_t (delta fixed) along any horizontal segment inside
    the speed balls around `start` (N, 3), sensing the target at `xi_hat` (module docstring), m^2 / m^2."""
    p = float(np.max(np.linalg.eigvalsh(np.linalg.inv(j_pred))))
    horizontal = np.linalg.norm(start[:, :2] - xi_hat[:2], axis=1)
    reach = sc.fleet.v_max_muav * sc.tau
    r2 = np.maximum(horizontal - reach, 0.0) ** 2 + (start[:, 2] - xi_hat[2]) ** 2
    c = np.asarray(deltas, float) * sc.radio.p_tx / sc.radio.kappa_s
    with np.errstate(divide="ignore"):
        first = np.sum(np.where(c > 0, c ** 2 / r2 ** 5, 0.0))
        second = np.max(np.where(c > 0, c / r2 ** 3, 0.0))
    return float(2 * K1 ** 2 * p ** 3 * first + np.sqrt(3) * K2 * p ** 2 * second)


class ProximalSOCP:
    """min_x  (L/2) ||q - q^(l)||^2 - w^T q  over the speed balls and the linearised collision constraints.

    The same constraint rows as `rhao.blocks.ClarabelTrajectorySOCP` (displacements x_n = (q_n - q_n[t-1]) / r
    in units of the speed-ball radius r; one normalised row per pair; one 3-D cone per MUAV), with the diagonal
    quadratic term; the pattern is fixed, each solve updates P, q, A and b.  Exact shortcut: without the
    collision rows the optimum is each MUAV's unconstrained minimiser projected onto its ball; when that point
    keeps every linearised collision row it is the optimum, and the interior-point solve is skipped.
    """

    def __init__(self, sc: Scenario):
        N = self.n = sc.n
        self.pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
        self.radius = sc.fleet.v_max_muav * sc.tau
        self.d_safe = sc.fleet.d_safe
        A, self.perm, self.values, self.b, cones = move_constraints(N, self.pairs)
        self.n_pair_nz = 4 * len(self.pairs)
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        settings.input_sparse_dropzeros = False
        self.solver = clarabel.DefaultSolver(sparse.identity(2 * N, format="csc"), np.zeros(2 * N), A, self.b,
                                             cones, settings)

    def solve(self, w: np.ndarray, lipschitz: float, start: np.ndarray, iterate: np.ndarray
              ) -> tuple[np.ndarray | None, str]:
        """Gradient `w` = -grad rho_t (N, 2), bound L, speed-ball centres `start` and iterate q^(l) (N, 2)."""
        r = self.radius
        curv = lipschitz * r * r                               # (L r^2 / 2) ||x - x^(l)||^2 - r w^T x
        xl = (iterate - start) / r
        lin = r * w + curv * xl                                # minimise (curv/2) ||x||^2 - lin^T x
        x = lin / curv
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        x = np.where(norm > 1, x / np.maximum(norm, 1e-300), x)
        i, j = np.array(self.pairs, dtype=int).reshape(-1, 2).T
        d = iterate[i] - iterate[j]
        rhs = self.d_safe ** 2 + np.sum(d * d, axis=1) - 2 * np.sum(d * (start[i] - start[j]), axis=1)
        if np.all(2 * r * np.sum(d * (x[i] - x[j]), axis=1) >= rhs):
            return start + r * x, "optimal"
        unit = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.values[: self.n_pair_nz] = np.column_stack([-unit, unit]).ravel()
        self.b[: len(rhs)] = -rhs / (2 * r * np.linalg.norm(d, axis=1))
        scale = max(curv, float(np.abs(lin).max()))
        self.solver.update(P=np.full(2 * self.n, curv / scale), q=-np.ravel(lin) / scale, A=self.values[self.perm],
                           b=self.b)
        sol = self.solver.solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status
        return start + r * np.array(sol.x).reshape(self.n, 2), "optimal" if status == "Solved" else "optimal_inaccurate"


def sca_proximal(socp: ProximalSOCP, j_pred: np.ndarray, xi_hat: np.ndarray, start: np.ndarray, sc: Scenario,
                 eps: float, max_iter: int, backtrack: bool = True, physics=None) -> tuple[SCAResult, float, float]:
    """Block 2 of ``rhao-prox``: the proximal SCA with delta = delta*(q[t-1]) held fixed (module docstring).

    rho_t and the gradient at an iterate come from ``physics.bind(j_pred, xi_hat, delta)`` (`ArrayPhysics`, the
    default, or `rhao.compiled.CompiledPhysics`), as in `rhao.blocks.sca_trajectory`.

    Without `backtrack` the proximal weight is the bound L of `lipschitz_bound` throughout: the
    majorisation holds by the theorem.  With it, the weight is backtracked below L: after each SOCP the
    majorisation rho_t(q^+) <= surrogate(q^+) is checked, and if it fails the weight doubles and the SOCP is
    solved again; it cannot fail once the weight reaches L, so the loop ends, and every accepted step keeps
    rho_t(q^(l+1)) <= surrogate(q^(l+1)) <= rho_t(q^(l)).  The slot's first SOCP uses the weight
    max_n ||w_n|| / r (r the speed-ball radius): below it the proximal step of the fastest MUAV would leave its
    ball anyway, so the first trial is close to RHAO's own step.  After an accepted step the next one starts
    from half the weight, never below that floor.  Every SOCP solved counts, rejected ones too.

    Stops when |rho~^(l) - rho~^(l-1)| <= eps (Algorithm 1's rule, rho~^(l) the majoriser's value at its
    minimiser, rho~^(0) = rho_t(q^(0))) or after `max_iter` SOCPs.  A failed SOCP ends the slot with the
    last iterate (hovering if it is the first), as in `rhao.blocks.sca_trajectory`.

    Returns
    -------
    (SCAResult, weight, bound, rho_returned)
        ``rho_path`` is the fixed-delta rho_t at q^(0) and each accepted iterate (non-increasing),
        ``surrogate_path`` the majoriser's values; ``steps`` is 1 for an accepted SOCP, 0 for a rejected
        one.  `weight` is the last proximal weight used (the bound L without backtracking), `bound` the
        slot's L (`lipschitz_bound`) and `rho_returned` the rho_t with the returned delta, delta* at the
        returned positions.
    """
    H = sc.fleet.altitude
    fixed = delta_star(start, sc)
    bound = lipschitz_bound(j_pred, xi_hat, start, fixed, sc)
    radius = sc.fleet.v_max_muav * sc.tau

    def floor(w):
        return float(np.max(np.linalg.norm(w[:, :2], axis=1))) / radius

    at, gradient = (physics or ArrayPhysics(sc)).bind(j_pred, xi_hat, fixed)
    q = start.copy()
    _, rho, aux = at(q)
    rho_path, surrogate, steps = [rho], [rho], []
    status, stop, solve_time, it, failures = "optimal", "tolerance", 0.0, 0, 0
    if radius <= 0:                                 # v_max = 0: hovering is the only feasible point
        delta = delta_star(q, sc)
        return (SCAResult(q, delta, 0, rho_path, surrogate, status, 0.0, steps, "stationary"), bound, bound,
                slot_rho(j_pred, q, xi_hat, delta, sc))
    w = gradient(q, fixed, aux)
    weight = min(floor(w), bound) if backtrack else bound
    while it < max_iter:
        if not (np.isfinite(bound) and bound > 0):
            status = stop = "no_bound"              # a MUAV's speed ball reaches the target: no finite L
            break
        t0 = time.perf_counter()
        try:
            new_xy, st = socp.solve(w[:, :2], weight, start[:, :2], q[:, :2])
        except Exception as exc:                    # a solver fault: the safe action
            new_xy, st = None, type(exc).__name__
        solve_time += time.perf_counter() - t0
        it += 1
        if new_xy is None or not np.all(np.isfinite(new_xy)):
            status, stop, failures = f"socp_failed: {st if new_xy is None else 'non-finite solution'}", "socp_failed", 1
            break
        new = np.column_stack([new_xy, np.full(len(q), H)])
        move = new - q
        value = rho - float(np.sum(w * move)) + 0.5 * weight * float(np.sum(move * move))
        _, new_rho, new_aux = at(new)
        if new_rho > value and weight < bound:      # not a majoriser there: a larger weight, same iterate
            steps.append(0.0)
            weight = min(2 * weight, bound)
            continue
        steps.append(1.0)
        surrogate.append(value)
        q, rho, aux = new, new_rho, new_aux
        rho_path.append(rho)
        if abs(surrogate[-1] - surrogate[-2]) <= eps:
            break
        w = gradient(q, fixed, aux)
        if backtrack:
            weight = min(max(weight / 2, floor(w)), bound)
    else:
        status = stop = "max_iter"
    delta = delta_star(q, sc)
    return (SCAResult(q, delta, it, rho_path, surrogate, status, solve_time, steps, stop, socp_failures=failures),
            weight, bound, slot_rho(j_pred, q, xi_hat, delta, sc))


class RHAOProximal(RHAO):
    """``rhao-prox``: RHAO with Block 2 replaced by `sca_proximal` with the backtracked weight (same eps and
    SOCP cap, `RHAOSettings`); Blocks 1, 3 and 4 are RHAO's.  The slot's log gains ``lipschitz`` (the bound L),
    ``weight`` (the last weight) and ``rho_returned``."""

    name = "rhao-prox"
    backtrack = True

    def __init__(self, sc: Scenario, settings: RHAOSettings | None = None):
        super().__init__(sc, settings)
        self.prox = CompiledProximalSOCP(sc) if self.settings.kernel == "compiled" else ProximalSOCP(sc)

    def trajectory(self, obs: Observation) -> tuple[SCAResult, dict]:
        s = self.settings
        sca, weight, bound, returned = sca_proximal(self.prox, obs.j_pred, obs.xi_pred, obs.muav, self.sc, s.eps,
                                                    s.max_iter, self.backtrack, self.physics)
        return sca, {"lipschitz": bound, "weight": weight, "rho_returned": returned}


class RHAOProximalBound(RHAOProximal):
    """``rhao-prox-bound``: `RHAOProximal` with the weight fixed at the bound L (`lipschitz_bound`), no
    backtracking: the majorisation holds by the theorem alone, at the price of the bound's slack."""

    name = "rhao-prox-bound"
    backtrack = False
