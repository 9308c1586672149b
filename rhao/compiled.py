"""Block 2's per-iteration work as CasADi Functions, built once per scenario and evaluated numerically.

`CompiledPhysics` is the physics of `rhao.blocks.ArrayPhysics` -- delta* (eq. delta_opt), rho_t = tr(J^-1) with
J = J_p + sum_n J_Mn (eqs. fim_single, pcrb_metric) and the sensing gradient w = -grad_q rho_t at fixed delta
(eq. sensing_grad) -- written with the same `ocp.model` functions as the whole-horizon OCP, on CasADi SX symbols:
the gradient is the chain rule d tr(J^-1) = -tr(Psi dJ Psi) through CasADi's derivative of
`model.measurement_fim`, not a second formula.  `CompiledTrajectorySOCP`
and `CompiledProximalSOCP` are `rhao.blocks.ClarabelTrajectorySOCP` and `rhao.prox.ProximalSOCP` with their
per-solve data (the exact shortcut, the normalised collision rows, A's values in CSC order, b, the scaled objective)
computed by one such Function.

Each Function is evaluated through CasADi's buffer interface (`Function.buffer`): its inputs and outputs are
numpy arrays allocated once, so a call costs about a microsecond of overhead plus CasADi's virtual machine, instead
of the ~100 numpy calls of the array path.  The two paths compute the same quantities in another order of
operations (CasADi's symbolic 6x6 inverse instead of LAPACK's pivoted LU, the chain rule instead of the closed form
of `rhao.blocks.sensing_gradient`): they agree to rounding amplified by the conditioning of J
(`tests/test_rhao_reference.py` states and tests by how much).
"""

from __future__ import annotations

import casadi as ca
import clarabel
import numpy as np
from scipy import sparse

from ocp import model
from ocp.scenario import Scenario

from .blocks import clarabel_settings, move_constraints


class _Evaluator:
    """A CasADi Function with numpy arrays bound to its inputs and outputs (`Function.buffer`).  `arrays` are
    written in place before `__call__`; outputs are read from `outputs` after it (overwritten by the next call)."""

    def __init__(self, fn: ca.Function, inputs: list[np.ndarray], outputs: list[np.ndarray]):
        self.buffer, self._trigger = fn.buffer()
        self.inputs, self.outputs = inputs, outputs            # kept alive: the buffer points into them
        for k, a in enumerate(inputs):
            self.buffer.set_arg(k, memoryview(a))
        for k, a in enumerate(outputs):
            self.buffer.set_res(k, memoryview(a))

    def __call__(self) -> None:
        self._trigger()


class CompiledPhysics:
    """delta*, rho_t and the sensing gradient of a swarm of `sc.n` MUAVs as CasADi Functions of `ocp.model`.

    ``bind(j_pred, xi, delta=None)`` returns the callables ``at(q) -> (delta, rho, w)`` and
    ``gradient(q, delta, w) -> w`` that `rhao.blocks.sca_trajectory` and `rhao.prox.sca_proximal` run on, as
    `ArrayPhysics.bind` does: delta = delta*(q), or the given fixed split.  `at` evaluates the gradient with rho
    (one Function call), so `gradient` hands back what `at` computed.
    """

    def __init__(self, sc: Scenario):
        n = self.n = sc.n
        q = ca.SX.sym("q", 3, n)                  # column n: MUAV n's position (numpy: row n of an (N, 3) array)
        d = ca.SX.sym("delta", n)
        xi = ca.SX.sym("xi", 3)
        jp = ca.SX.sym("j_pred", 6, 6)
        qs = [q[:, k] for k in range(n)]
        j = jp + model.measurement_fim(qs, xi, [d[k] for k in range(n)], sc.radio)
        psi = model.inv(j)
        rho = model.trace(psi)                                   # model.rho(j), sharing Psi with the gradient
        # w = -grad_q rho_t at fixed delta (eq. sensing_grad) by the chain rule through J: d tr(J^-1) =
        # -<Psi^T Psi^T, dJ>, with dJ CasADi's derivative of model.measurement_fim (cheaper than differentiating
        # the symbolic inverse: 1146 instead of 2040 operations at N = 3)
        weight = ca.SX.sym("weight", 6, 6)
        through_j = ca.gradient(ca.dot(ca.vec(j), ca.vec(weight)), ca.vec(q))
        w = ca.reshape(ca.substitute(through_j, ca.vec(weight), ca.vec((psi @ psi).T)), 3, n)
        star = ca.vertcat(*[model.delta_opt(qk, sc.radio) for qk in qs])
        fixed = ca.Function("rhao_fixed", [q, d, xi, jp], [rho, w], {"cse": True})
        rho_star, w_star = fixed(q, star, xi, jp)               # the same expressions at delta = delta*(q)
        self._q, self._delta, self._xi, self._jp = np.zeros((n, 3)), np.zeros(n), np.zeros(3), np.zeros((6, 6))
        self._rho, self._w, self._star = np.zeros(1), np.zeros((n, 3)), np.zeros(n)
        self._at_fixed = _Evaluator(fixed, [self._q, self._delta, self._xi, self._jp], [self._rho, self._w])
        self._at_star = _Evaluator(ca.Function("rhao_star", [q, xi, jp], [star, rho_star, w_star], {"cse": True}),
                                   [self._q, self._xi, self._jp], [self._star, self._rho, self._w])

    def bind(self, j_pred: np.ndarray, xi: np.ndarray, delta: np.ndarray | None = None):
        """The callables (at, gradient) of one slot: prediction FIM `j_pred`, predicted target `xi`."""
        self._jp[:] = j_pred.T                   # CasADi reads matrices column by column
        self._xi[:] = xi
        qbuf, rho, w = self._q, self._rho, self._w
        if delta is None:
            evaluate, split = self._at_star, self._star

            def at(q):
                qbuf[:] = q
                evaluate()
                return split.copy(), float(rho[0]), w.copy()
        else:
            fixed = np.array(delta, dtype=float)
            self._delta[:] = fixed
            evaluate = self._at_fixed

            def at(q):
                qbuf[:] = q
                evaluate()
                return fixed, float(rho[0]), w.copy()

        def gradient(q, delta, aux):
            return aux

        return at, gradient


def _collision_rows(pairs, d_safe: float, radius: float, start, iterate, move):
    """The linearised collision rows of Block 2's SOCPs on CasADi symbols (`move_constraints`'s layout): per pair,
    the slack 2 d^T (m_i - m_j) - rhs of the displacement `move` (2 x N, m; >= 0 where the row holds), A's four
    values (-u, u) with u = d / ||d|| and b = -rhs / (2 r ||d||), d = iterate_i - iterate_j and rhs =
    d_safe^2 + ||d||^2 - 2 d^T (start_i - start_j)."""
    slack, values, b = [], [], []
    for i, j in pairs:
        d = iterate[:, i] - iterate[:, j]
        dd = ca.dot(d, d)
        rhs = d_safe ** 2 + dd - 2 * ca.dot(d, start[:, i] - start[:, j])
        slack.append(2 * ca.dot(d, move[:, i] - move[:, j]) - rhs)
        nd = ca.sqrt(dd)
        u = d / nd
        values += [-u[0], -u[1], u[0], u[1]]
        b.append(-rhs / (2 * radius * nd))
    return slack, values, b


class _CompiledSOCP:
    """The part `CompiledTrajectorySOCP` and `CompiledProximalSOCP` share: symbols for the gradient, the speed-ball
    centres and the iterate, the data Function (the shortcut's positions, how many rows it breaks, A's values in CSC
    order, b's pair rows, the scaled objective: `outputs`), and the Clarabel solver updated from its outputs."""

    def __init__(self, sc: Scenario, extra: int, hessian: bool, equilibrate: bool):
        n = self.n = sc.n
        self.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.radius = sc.fleet.v_max_muav * sc.tau
        A, self._perm, self._values, self._b_full, cones = move_constraints(n, self.pairs)
        self._sym = dict(w=ca.SX.sym("w", 2, n), start=ca.SX.sym("start", 2, n),
                         iterate=ca.SX.sym("iterate", 2, n), extra=ca.SX.sym("extra", extra))
        P = sparse.identity(2 * n, format="csc") if hessian else sparse.csc_matrix((2 * n, 2 * n))
        self.solver = clarabel.DefaultSolver(P, np.zeros(2 * n), A, self._b_full, cones,
                                             clarabel_settings(equilibrate=equilibrate, iterative_refinement=False))

    def _compile(self, sc: Scenario, shortcut_move, objective, hessian=None) -> None:
        """Build the data Function from the shortcut's displacement (2 x N, m), the scaled linear objective (2N)
        and the scaled diagonal Hessian (2N, or None)."""
        sym, K = self._sym, len(self.pairs)
        slack, values, b = _collision_rows(self.pairs, sc.fleet.d_safe, self.radius, sym["start"], sym["iterate"],
                                           shortcut_move)
        entries = values + [ca.SX(v) for v in self._values[4 * K:]]    # the position list of `move_constraints`
        outputs = [sym["start"] + shortcut_move, ca.SX(sum(s < 0 for s in slack)),
                   ca.vertcat(*[entries[p] for p in self._perm]), ca.vertcat(*b) if K else ca.DM.zeros(0),
                   objective] + ([] if hessian is None else [hessian])
        inputs = [sym["w"], sym["start"], sym["iterate"]] + ([sym["extra"]] if sym["extra"].numel() else [])
        n = self.n
        self._in = [np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))] + \
            ([np.zeros(sym["extra"].numel())] if sym["extra"].numel() else [])
        self._out = [np.zeros((n, 2)), np.zeros(1), np.zeros(len(self._perm)), np.zeros(K), np.zeros(2 * n)] + \
            ([] if hessian is None else [np.zeros(2 * n)])
        self._assemble = _Evaluator(ca.Function("rhao_socp_data", inputs, outputs), self._in, self._out)

    def _solve(self, inputs, start: np.ndarray, shortcut: bool) -> tuple[np.ndarray | None, str]:
        for buffer, value in zip(self._in, inputs, strict=True):
            buffer[:] = value
        self._assemble()
        positions, broken, a_data, b_pairs, q, *hessian = self._out
        if shortcut and broken[0] == 0:
            return positions.copy(), "optimal"
        b = self._b_full
        b[: len(b_pairs)] = b_pairs
        if hessian:
            self.solver.update(P=hessian[0], q=q, A=a_data, b=b)
        else:
            self.solver.update(q=q, A=a_data, b=b)
        sol = self.solver.solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status
        return start + self.radius * np.array(sol.x).reshape(self.n, 2), \
            "optimal" if status == "Solved" else "optimal_inaccurate"


class CompiledTrajectorySOCP(_CompiledSOCP):
    """`rhao.blocks.ClarabelTrajectorySOCP` with the per-solve assembly in one CasADi Function.

    The same SOCP, the same rows in the same units, the same exact shortcut.  Clarabel's iterative refinement of
    the KKT solves is off: its stopping tests (the same tolerances) are on the residuals of the iterate, not on the
    linear solves, so the answer meets the same accuracy; refinement's extra solves cost 11 % of a solve at N = 3
    and 26 % at N = 20, and the answers moved by at most 2.4e-10 of the objective's scale sum |w| r on the SOCPs
    of a closed loop (`tests/test_rhao_reference.py` holds them to Clarabel's accuracy).
    """

    def __init__(self, sc: Scenario, shortcut: bool = True):
        super().__init__(sc, extra=0, hessian=False, equilibrate=False)
        self.shortcut = shortcut
        w, r = self._sym["w"], self.radius
        move = ca.horzcat(*[ca.if_else(norm > 0, r * w[:, k] / norm, ca.DM.zeros(2))
                            for k, norm in enumerate(ca.norm_2(w[:, k]) for k in range(self.n))])
        self._compile(sc, move, -ca.vec(w) / ca.mmax(ca.fabs(w)))

    def solve(self, w: np.ndarray, start: np.ndarray, iterate: np.ndarray) -> tuple[np.ndarray | None, str]:
        """As `rhao.blocks.ClarabelTrajectorySOCP.solve`."""
        return self._solve((w, start, iterate), start, self.shortcut)


class CompiledProximalSOCP(_CompiledSOCP):
    """`rhao.prox.ProximalSOCP` with the per-solve assembly in one CasADi Function: the same SOCP, rows, scaling,
    shortcut and Clarabel settings (equilibration on), but iterative refinement off (as `CompiledTrajectorySOCP`)."""

    def __init__(self, sc: Scenario):
        super().__init__(sc, extra=1, hessian=True, equilibrate=True)
        sym, r = self._sym, self.radius
        curv = sym["extra"][0] * r * r                   # (L r^2 / 2) ||x - x^(l)||^2 - r w^T x, x = move / r
        lin = r * sym["w"] + curv * ((sym["iterate"] - sym["start"]) / r)
        x = lin / curv
        x = ca.horzcat(*[ca.if_else(norm > 1, x[:, k] / norm, x[:, k])
                         for k, norm in enumerate(ca.norm_2(x[:, k]) for k in range(self.n))])
        scale = ca.fmax(curv, ca.mmax(ca.fabs(lin)))
        self._compile(sc, r * x, -ca.vec(lin) / scale, ca.repmat(curv / scale, 2 * self.n, 1))

    def solve(self, w: np.ndarray, lipschitz: float, start: np.ndarray, iterate: np.ndarray
              ) -> tuple[np.ndarray | None, str]:
        """As `rhao.prox.ProximalSOCP.solve`."""
        return self._solve((w, start, iterate, lipschitz), start, True)
