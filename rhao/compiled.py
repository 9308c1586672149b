"""Block 2's per-iteration work as CasADi Functions, built once per scenario and evaluated numerically.

`CompiledPhysics` is the physics of `rhao.blocks.ArrayPhysics` -- delta* (eq. delta_opt), rho_t = tr(J^-1) with
J = J_p + sum_n J_Mn (eqs. fim_single, pcrb_metric) and the sensing gradient w = -grad_q rho_t at fixed delta
(eq. sensing_grad) -- written with the same `ocp.model` functions as the whole-horizon OCP, on CasADi SX symbols:
the gradient is CasADi's reverse-mode derivative of `model.rho`, not a second formula.  `CompiledTrajectorySOCP`
is `rhao.blocks.ClarabelTrajectorySOCP` with its per-solve data (the exact shortcut, the normalised collision
rows, A's values in CSC order, b and the scaled objective) computed by one such Function.

Each Function is evaluated through CasADi's buffer interface (`Function.buffer`): its inputs and outputs are
numpy arrays allocated once, so a call costs about a microsecond of overhead plus CasADi's virtual machine, instead
of the ~100 numpy calls of the array path.  The two paths compute the same quantities in another order of
operations (CasADi's symbolic 6x6 inverse instead of LAPACK's pivoted LU, the derivative instead of the closed
form): they agree to rounding amplified by the conditioning of J (`tests/test_rhao_reference.py` states and
tests by how much).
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
        rho = model.rho(jp + model.measurement_fim(qs, xi, [d[k] for k in range(n)], sc.radio))
        w = -ca.reshape(ca.gradient(rho, ca.vec(q)), 3, n)      # -grad_q rho_t at fixed delta (eq. sensing_grad)
        star = ca.vertcat(*[model.delta_opt(qk, sc.radio) for qk in qs])
        fixed = ca.Function("rhao_fixed", [q, d, xi, jp], [rho, w])
        rho_star, w_star = fixed(q, star, xi, jp)               # the same expressions at delta = delta*(q)
        self._q, self._delta, self._xi, self._jp = np.zeros((n, 3)), np.zeros(n), np.zeros(3), np.zeros((6, 6))
        self._rho, self._w, self._star = np.zeros(1), np.zeros((n, 3)), np.zeros(n)
        self._at_fixed = _Evaluator(fixed, [self._q, self._delta, self._xi, self._jp], [self._rho, self._w])
        self._at_star = _Evaluator(ca.Function("rhao_star", [q, xi, jp], [star, rho_star, w_star]),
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


class CompiledTrajectorySOCP:
    """`rhao.blocks.ClarabelTrajectorySOCP` with the per-solve assembly in one CasADi Function.

    The same SOCP, the same rows in the same units, the same exact shortcut.  Clarabel's iterative refinement of
    the KKT solves is off: its stopping tests (the same tolerances) are on the residuals of the iterate, not on the
    linear solves, so the answer meets the same accuracy; refinement's extra solves cost 11 % of a solve at N = 3
    and 26 % at N = 20 (`benchmarks/rhao_speed.py`), and the answers moved by at most 2.4e-10 of the objective's
    scale sum |w| r on the SOCPs of a closed loop.
    """

    def __init__(self, sc: Scenario, shortcut: bool = True):
        n = self.n = sc.n
        self.shortcut = shortcut
        self.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        K = len(self.pairs)
        self.radius = r = sc.fleet.v_max_muav * sc.tau
        A, perm, values, self._b_full, cones = move_constraints(n, self.pairs)
        w = ca.SX.sym("w", 2, n)
        start = ca.SX.sym("start", 2, n)
        iterate = ca.SX.sym("iterate", 2, n)
        norms = [ca.norm_2(w[:, k]) for k in range(n)]
        x = ca.horzcat(*[ca.if_else(nk > 0, r * w[:, k] / nk, ca.DM.zeros(2)) for k, nk in enumerate(norms)])
        slack, rows, b = [], [], []
        for i, j in self.pairs:
            dk = iterate[:, i] - iterate[:, j]
            dd = ca.dot(dk, dk)
            rhs = sc.fleet.d_safe ** 2 + dd - 2 * ca.dot(dk, start[:, i] - start[:, j])
            slack.append(2 * ca.dot(dk, x[:, i] - x[:, j]) - rhs)
            nd = ca.sqrt(dd)
            u = dk / nd
            rows += [-u[0], -u[1], u[0], u[1]]
            b.append(-rhs / (2 * r * nd))
        entries = rows + [ca.SX(v) for v in values[4 * K:]]       # the position list of `move_constraints`
        a_data = ca.vertcat(*[entries[p] for p in perm])           # A's values in CSC order
        scale = ca.mmax(ca.fabs(w))
        outputs = [start + x, ca.vertcat(*slack) if K else ca.DM.zeros(0), a_data,
                   ca.vertcat(*b) if K else ca.DM.zeros(0), -ca.vec(w) / scale]
        fn = ca.Function("rhao_socp_data", [w, start, iterate], outputs)
        self._w, self._start, self._iterate = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        self._x, self._slack, self._a = np.zeros((n, 2)), np.zeros(K), np.zeros(len(perm))
        self._b_pairs, self._q = np.zeros(K), np.zeros(2 * n)
        self._assemble = _Evaluator(fn, [self._w, self._start, self._iterate],
                                    [self._x, self._slack, self._a, self._b_pairs, self._q])
        A.data = np.asarray(A.data, dtype=float)
        self.solver = clarabel.DefaultSolver(sparse.csc_matrix((2 * n, 2 * n)), np.zeros(2 * n), A, self._b_full,
                                             cones, clarabel_settings(iterative_refinement=False))

    def solve(self, w: np.ndarray, start: np.ndarray, iterate: np.ndarray) -> tuple[np.ndarray | None, str]:
        """As `rhao.blocks.ClarabelTrajectorySOCP.solve`."""
        self._w[:] = w
        self._start[:] = start
        self._iterate[:] = iterate
        self._assemble()
        if self.shortcut and (self._slack >= 0).all():
            return self._x.copy(), "optimal"
        b = self._b_full
        b[: len(self._b_pairs)] = self._b_pairs
        self.solver.update(q=self._q, A=self._a, b=b)
        sol = self.solver.solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status
        return start + self.radius * np.reshape(sol.x, (self.n, 2)), \
            "optimal" if status == "Solved" else "optimal_inaccurate"
