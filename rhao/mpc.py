"""``mpc-W``: receding-horizon control with the whole-horizon transcription of (P) over W slots.

At slot t the controller solves (P) over the next L = min(W, T - t + 1) slots -- the window
shrinks at the end of the mission, so ``mpc-T`` plans the whole remaining horizon and ``mpc-1`` is
the exact one-slot problem -- with the same CasADi transcription as the whole-horizon reference
(`ocp.whole_horizon.WholeHorizonOCP`, built once per window length L, lazily, and re-solved with
new parameters), applies the first slot and moves on, in the same closed loop as RHAO.

What the window NLP is given (everything causal, from the `Observation`):

* **Start.** The current positions and charges, and the posterior covariance P[t-1] recovered from
  the EKF's prediction FIM: J_p[t]^-1 = F P[t-1] F^T + Q, so P[t-1] = F^-1 (J_p[t]^-1 - Q) F^-T
  (F = [[I, tau I], [0, I]] is invertible).  It is symmetrised and checked positive definite (a
  Cholesky factorisation); if that fails the slot falls back to RHAO's step (status
  ``prior-not-spd``).  The NLP's first prediction F P[t-1] F^T + Q then equals J_p[t]^-1 to
  rounding, so its slot-1 objective is RHAO's rho_t exactly.
* **Target path.** The EKF prediction xi_hat[t + k] = [F^k state_pred]_{1:3}, k = 0..L-1.
* **Admission.** Fixed mode with no admission in the window (a = 0): the NLP plans the MUAVs'
  positions and time splits under C1, C2 (batteries without WPT), C6a, C7a and C8; the CUAVs and
  WPT of the applied slot come from RHAO's Blocks 1, 3 and 4 at the MPC's MUAV positions, exactly as
  for every baseline.  This is the simplest honest choice: a window of a few slots cannot plan a
  rendezvous that takes longer than the window, the default scenario needs no WPT at T = 60
  (`ocp.reference.needs_wpt`), and rho_t does not depend on the CUAVs.  The CUAV positions of the
  window NLP hold still (its motion tie-break); they are discarded.
* **Covariance scale.** ``OCPOptions.cov_scale = "warm-start"``: D_t = sqrt(diag P_t) of the warm
  start's own covariances, a parameter of each solve (P late in the mission is orders of magnitude
  below the build-time nominal scale).

Warm start: the best (by the evaluator on the window, feasible first) of three starts: the previous
window's chosen plan shifted by one slot, its last slot repeated (for W = 1: hold the current
positions with the last split); rhao-mm's step; and RHAO's step (Blocks 1-4 as RHAO), each of the
two steps followed by hovering with the same split.  At t = 1 there is no shift.  Both steps are
computed every slot (RHAO's is also the fallback).  Three, because the one-slot problem has poor
local optima: from a single start an exact one-slot step can move the formation into a worse basin
(e.g. a cluster on the BS side of the target) and every later step stays there; how much each start
matters: docs/methods.md (mpc-W).

Choice of the applied slot ("kept best of"): among the Ipopt solution (only if Ipopt reports
success) and the three starts, each scored by `ocp.evaluate` on the window
(predicted path, from the current state), the feasible one with the lowest window mean rho is
applied.  So a window never does worse on its own exact objective than its warm start or RHAO's
step, and for W = 1 the applied slot's rho_t is never above RHAO's step's from the same
observation (`tests/test_mpc.py`).  A failed Ipopt solve (any status but success) is not used; its
status is logged and the slot falls back to the best feasible start
(RHAO's step when none is feasible on the window: ``choice = "rhao-infeasible"``).  The OCP's
tie-breaks and solver-internal quantities never reach a score: the closed loop's plan is scored
by the evaluator like every method.

Per-slot log: ``status`` ("ok" or Ipopt's failure status, or ``prior-not-spd``), ``ipopt_status``,
``ipopt_iterations``, ``solve_time`` (Ipopt's wall time), ``window``, ``warm_start`` ("warm" = the
shift, "rhao-mm", "rhao"), ``choice`` ("nlp", "warm", "rhao-mm",
"rhao", "rhao-infeasible"), ``window_rho`` (the applied window's mean rho on the predicted path),
``rho_slot`` (its rho_t), ``pairs``.
"""

from __future__ import annotations

import re

import numpy as np

from ocp import Plan, evaluate, model
from ocp.evaluate import InitialState, Metrics
from ocp.scenario import Scenario
from ocp.transcription import OCPOptions, prior_mean_path
from ocp.whole_horizon import WholeHorizonOCP

from .policy import RHAO, Decision, Observation, Policy, RHAOMonotone

NAME = re.compile(r"mpc-([1-9][0-9]*)")


def parse_window(name: str) -> int | None:
    """W of a method name ``mpc-W`` (W >= 1), None for any other name."""
    match = NAME.fullmatch(name)
    return int(match.group(1)) if match else None


def mpc_options(**changes) -> OCPOptions:
    """The window NLP's settings: the warm start's covariance scale, a 200-iteration and 30 s cap per solve
    (a truncated solve falls back, see the module docstring)."""
    return OCPOptions(**({"cov_scale": "warm-start", "max_iter": 200, "max_wall_time": 30.0} | changes))


def prior_covariance(j_pred: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P[t-1] = F^-1 (J_p[t]^-1 - Q) F^-T, symmetrised; raises LinAlgError unless positive definite."""
    F_inv = np.linalg.inv(F)
    P = F_inv @ (np.linalg.inv(j_pred) - Q) @ F_inv.T
    P = (P + P.T) / 2
    np.linalg.cholesky(P)
    return P


def predicted_path(sc: Scenario, state_pred: np.ndarray, length: int) -> np.ndarray:
    """Rows k = 0..L of the window's target path: row k >= 1 is [F^(k-1) state_pred]_{1:3} (slot t+k-1);
    row 0 ([F^-1 state_pred]_{1:3}) is never used by the FIM."""
    F = model.transition_matrix(sc.tau)
    return prior_mean_path(sc, np.linalg.solve(F, state_pred), length)


class MPC(Policy):
    """``mpc-W``: (P) over the next W slots on the EKF's predicted path, first slot applied.

    Parameters
    ----------
    sc : Scenario
        Its ``horizon`` is the mission end T the window shrinks toward.
    window : int
        W >= 1.
    options : OCPOptions, optional
        The window NLP's settings (default `mpc_options()`).
    """

    def __init__(self, sc: Scenario, window: int = 1, options: OCPOptions | None = None):
        super().__init__(sc)
        if int(window) < 1:
            raise ValueError(f"window = {window}: allowed an integer >= 1")
        self.window = int(window)
        self.name = f"mpc-{self.window}"
        self.options = mpc_options() if options is None else options
        self.rhao, self.rhao_mm = RHAO(sc), RHAOMonotone(sc)
        self._ocps: dict[int, WholeHorizonOCP] = {}
        self._F, self._Q, _ = model.dynamics(sc)
        self._prev: Plan | None = None

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self._prev = None

    def ocp(self, length: int) -> WholeHorizonOCP:
        """The window NLP over `length` slots, built on first use."""
        if length not in self._ocps:
            self._ocps[length] = WholeHorizonOCP(self.sc, length, "fixed", self.options)
        return self._ocps[length]

    def prepare(self) -> None:
        """Build every window NLP the mission will use (L = 1..min(W, T)), e.g. before timing slots."""
        for length in range(1, min(self.window, self.sc.horizon) + 1):
            self.ocp(length)

    def window_length(self, t: int) -> int:
        """L = min(W, T - t + 1), at least 1."""
        return max(1, min(self.window, self.sc.horizon - t + 1))

    # -- warm starts ---------------------------------------------------------------------------
    def _window_plan(self, obs: Observation, length: int) -> Plan:
        plan = Plan.empty(self.name, self.sc, length)
        plan.muav[:] = obs.muav
        plan.cuav[:] = obs.cuav
        return plan

    def hold_after(self, obs: Observation, length: int, muav: np.ndarray, delta: np.ndarray) -> Plan:
        """A window plan: slot 1 at `muav` with `delta`, then hovering there with the same split."""
        plan = self._window_plan(obs, length)
        plan.muav[1:] = muav
        plan.delta[1:] = delta
        return plan

    def shifted(self, obs: Observation, length: int) -> Plan | None:
        """The previous window's plan shifted by one slot, its last slot repeated to `length` slots."""
        prev = self._prev
        if prev is None or not np.allclose(prev.muav[1], obs.muav, rtol=0, atol=1e-9):
            return None
        plan = self._window_plan(obs, length)
        rows = np.minimum(np.arange(2, length + 2), prev.horizon)
        plan.muav[1:] = prev.muav[rows]
        plan.delta[1:] = prev.delta[rows]
        return plan

    # -- one slot ------------------------------------------------------------------------------
    def step(self, obs: Observation) -> Decision:
        sc = self.sc
        rhao = self.rhao.step(obs)
        pairs = rhao.log["pairs"]
        length = self.window_length(obs.t)
        log = dict(window=length, pairs=pairs, ipopt_iterations=0, solve_time=0.0, ipopt_status="")
        try:
            P_prev = prior_covariance(obs.j_pred, self._F, self._Q)
        except np.linalg.LinAlgError:
            self._prev = None
            return Decision(rhao.muav, rhao.delta, rhao.cuav, rhao.admission, rhao.wpt_power,
                            log | dict(status="prior-not-spd", choice="rhao-infeasible", window_rho=np.nan,
                                       rho_slot=np.nan))
        initial = InitialState(obs.muav, obs.cuav, obs.muav_battery, obs.cuav_battery, P_prev)
        path = predicted_path(self.sc, obs.state_pred, length)

        rhao_plan = self.hold_after(obs, length, rhao.muav, rhao.delta)
        mm = self.rhao_mm.step(obs)
        mm_plan = self.hold_after(obs, length, mm.muav, mm.delta)
        starts = [("rhao-mm", mm_plan, evaluate(mm_plan, path, sc, initial=initial)),
                  ("rhao", rhao_plan, evaluate(rhao_plan, path, sc, initial=initial))]
        shifted = self.shifted(obs, length)
        if shifted is not None:
            starts.insert(0, ("warm", shifted, evaluate(shifted, path, sc, initial=initial)))
        usable = [c for c in starts if c[2].feasible] or starts
        warm_from, warm, _ = min(usable, key=lambda c: c[2].mean_rho)          # the shift wins ties
        ocp = self.ocp(length)
        sol = ocp.solve(warm, path, path, np.zeros((length + 1, sc.n, sc.m)), method=self.name, initial=initial)
        log |= dict(warm_start=warm_from, ipopt_status=sol.plan.info.status, ipopt_iterations=sol.plan.info.iterations,
                    solve_time=sol.plan.info.wall_time, status="ok" if sol.success else sol.plan.info.status)

        candidates: list[tuple[str, Plan, Metrics]] = [("nlp", sol.plan, sol.metrics)] if sol.success else []
        candidates += starts
        ok = [c for c in candidates if c[2].feasible]
        if ok:
            choice, plan, metrics = min(ok, key=lambda c: c[2].mean_rho)          # first wins ties
        else:
            choice, plan, metrics = "rhao-infeasible", rhao_plan, candidates[-1][2]
        self._prev = plan
        log |= dict(choice=choice, window_rho=metrics.mean_rho, rho_slot=float(metrics.rho[1]))
        if choice in ("rhao", "rhao-infeasible"):
            return Decision(rhao.muav, rhao.delta, rhao.cuav, rhao.admission, rhao.wpt_power, log)
        muav_now, delta = plan.muav[1].copy(), plan.delta[1].copy()
        cuav_now, a, p = self.charge(obs, muav_now, pairs)                  # Blocks 3 and 4 at the MPC's q[t]
        return Decision(muav_now, delta, cuav_now, a, p, log)

