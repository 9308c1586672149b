"""The policy interface every closed-loop method implements, and RHAO (paper Algorithm 1)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ocp.scenario import Scenario

from .blocks import (
    ArrayPhysics,
    ClarabelTrajectorySOCP,
    LineSearch,
    SCAResult,
    TrajectorySOCP,
    assign_chargers,
    rendezvous,
    sca_trajectory,
    wpt_power,
)
from .compiled import CompiledPhysics, CompiledTrajectorySOCP


@dataclass(frozen=True)
class Observation:
    """What a swarm knows when it decides slot t: never the true target.

    Attributes
    ----------
    t : int
        The slot being decided, 1..T.
    muav, cuav : ndarray (N, 3), (M, 3)
        Positions at the end of slot t-1, m.
    muav_battery, cuav_battery : ndarray (N,), (M,)
        Charge at the end of slot t-1, J.
    state_pred : ndarray (6,)
        EKF prediction F zeta_hat[t-1]; its first three entries are xi_hat[t].
    j_pred : ndarray (6, 6)
        The EKF's prediction FIM J_p[t] = (F P[t-1] F^T + Q)^{-1}.
    """
    t: int
    muav: np.ndarray
    cuav: np.ndarray
    muav_battery: np.ndarray
    cuav_battery: np.ndarray
    state_pred: np.ndarray
    j_pred: np.ndarray

    @property
    def xi_pred(self) -> np.ndarray:
        return self.state_pred[:3]


@dataclass
class Decision:
    """A policy's decisions for slot t: the rows t of a `Plan`, plus a per-slot log."""
    muav: np.ndarray
    delta: np.ndarray
    cuav: np.ndarray
    admission: np.ndarray
    wpt_power: np.ndarray
    log: dict = field(default_factory=dict)


class Policy:
    """Base class: a per-slot method.  Build once per scenario; `reset` per realisation."""

    name = "policy"

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new realisation; `rng` is the method's own stream (Realisation.policy_rng)."""
        self.rng = rng

    def step(self, obs: Observation) -> Decision:  # pragma: no cover - interface
        raise NotImplementedError

    # -- shared by RHAO and the baselines: Blocks 3 and 4 for given rendezvous pairs ------------
    def charge(self, obs: Observation, muav_now: np.ndarray, pairs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cuav_now = rendezvous(obs.cuav, muav_now, pairs, obs.muav_battery, self.sc)
        a, p = wpt_power(obs.muav, muav_now, obs.cuav, cuav_now, pairs, obs.muav_battery, obs.cuav_battery,
                         self.sc)
        return cuav_now, a, p


@dataclass(frozen=True)
class RHAOSettings:
    """Settings of RHAO that the paper leaves open.

    Attributes
    ----------
    eps : float
        SCA stopping tolerance on |rho~^(l) - rho~^(l-1)|, m^2 (Algorithm 1's epsilon).  With
        `line_search` the same number is a *relative* tolerance on the true decrease,
        (rho^(l-1) - rho^(l)) / rho^(l-1) <= eps.
    max_iter : int
        Maximum SOCPs per slot (the paper reports 5-10 in practice).
    socp : str
        ``"clarabel"`` (our assembly through Clarabel's API, the default: ~10x faster) or ``"cvxpy"``
        (the same SOCP as a cvxpy DPP problem, also solved by Clarabel).
    line_search : bool
        Make Block 2 a descent method (``rhao-mm``): the SOCP solution is a search direction, and an
        Armijo backtracking on the true rho_t picks the step, so rho_t never increases across the SCA
        iterations (`sca_trajectory`).  Off (the default) is RHAO as the paper states it, bit for bit.
    armijo : LineSearch
        The backtracking's parameters (sufficient-decrease fraction, shrink factor, maximum
        backtracks); used only with `line_search`.
    kernel : str
        How Block 2's per-iteration work is computed: ``"compiled"`` (the default: delta*, rho_t, the gradient
        and the SOCP's data by CasADi Functions of `ocp.model`, `rhao.compiled`) or ``"array"`` (numpy on the
        whole swarm, `rhao.blocks.ArrayPhysics` and `ClarabelTrajectorySOCP`: the oracle the compiled path is
        tested against).  The same loop runs on either.
    """
    eps: float = 1e-4
    max_iter: int = 30
    socp: str = "clarabel"
    line_search: bool = False
    armijo: LineSearch = LineSearch()
    kernel: str = "compiled"

    def __post_init__(self):
        if self.socp not in ("clarabel", "cvxpy"):
            raise ValueError(f"RHAOSettings.socp = {self.socp!r}: allowed 'clarabel' or 'cvxpy'")
        if self.kernel not in ("compiled", "array"):
            raise ValueError(f"RHAOSettings.kernel = {self.kernel!r}: allowed 'compiled' or 'array'")


class RHAO(Policy):
    """Receding-horizon alternating optimisation, as paper Algorithm 1 states it.

    Per slot: Block 1 (Hungarian admission), Block 2 (delta* and the SCA/SOCP trajectory step at
    the EKF-predicted target), Block 3 (CUAV rendezvous), Block 4 (WPT power).  The alternation
    over the blocks reaches its fixed point in one pass: no block reads the output of a later
    block of the same slot (Block 1 uses slot t-1 positions and batteries, Block 2 does not see
    the admission), so a second pass would reproduce the first; we run one and log
    ``outer_iterations = 1`` rather than pay for a confirmation pass.
    """

    name = "rhao"

    def __init__(self, sc: Scenario, settings: RHAOSettings | None = None):
        super().__init__(sc)
        self.settings = s = settings or RHAOSettings()
        compiled = s.kernel == "compiled"
        self.physics = CompiledPhysics(sc) if compiled else ArrayPhysics(sc)
        if s.socp == "cvxpy":
            self.socp = TrajectorySOCP(sc)
        else:
            self.socp = CompiledTrajectorySOCP(sc) if compiled else ClarabelTrajectorySOCP(sc)

    def step(self, obs: Observation) -> Decision:
        sc = self.sc
        t0 = time.perf_counter()
        pairs = self.admission(obs)                                                                # Block 1
        t1 = time.perf_counter()
        sca, extra = self.trajectory(obs)                                                          # Block 2
        t2 = time.perf_counter()
        cuav_now = self.cuav_flight(obs, sca.positions, pairs)                                     # Block 3
        t3 = time.perf_counter()
        a, p = wpt_power(obs.muav, sca.positions, obs.cuav, cuav_now, pairs, obs.muav_battery,     # Block 4
                         obs.cuav_battery, sc)
        t4 = time.perf_counter()
        log = dict(sca_iterations=sca.iterations, monotone=sca.monotone, status=sca.status,
                   socp_failures=sca.socp_failures,
                   solve_time=sca.solve_time, rho_path=sca.rho_path, steps=sca.steps, stop=sca.stop,
                   outer_iterations=1, pairs=pairs,
                   block_time=(t1 - t0, t2 - t1, t3 - t2, t4 - t3), **extra)
        return Decision(sca.positions, sca.delta, cuav_now, a, p, log)

    # -- the blocks a variant may replace (rhao-prox: Block 2; the energy-aware variants: Blocks 1, 3) --
    def admission(self, obs: Observation) -> list[tuple[int, int]]:
        """Block 1: the rendezvous pairs of the slot."""
        return assign_chargers(obs.muav, obs.cuav, obs.muav_battery, self.sc.energy.b_trig)

    def trajectory(self, obs: Observation) -> tuple[SCAResult, dict]:
        """Block 2: the SCA result and any extra entries for the slot's log."""
        s = self.settings
        return sca_trajectory(self.socp, obs.j_pred, obs.xi_pred, obs.muav, self.sc, s.eps, s.max_iter,
                              s.armijo if s.line_search else None, self.physics), {}

    def cuav_flight(self, obs: Observation, muav_now: np.ndarray, pairs) -> np.ndarray:
        """Block 3: the CUAV positions u_m[t]."""
        return rendezvous(obs.cuav, muav_now, pairs, obs.muav_battery, self.sc)



class RHAOMonotone(RHAO):
    """``rhao-ls``: RHAO with an Armijo line search in Block 2 (``RHAOSettings.line_search`` on); formerly
    ``rhao-mm``, still accepted for one release (`rhao.simulate.ALIASES`).

    Everything else -- Blocks 1, 3, 4, the SOCP, the gradient, delta* -- is RHAO's; only the step of
    the SCA changes: an Armijo backtracking on the true rho_t along the segment from the iterate to
    the SOCP solution, which keeps rho_t non-increasing across SCA iterations (see `sca_trajectory`).
    """

    name = "rhao-ls"

    def __init__(self, sc: Scenario, settings: RHAOSettings | None = None):
        super().__init__(sc, dataclasses.replace(settings or RHAOSettings(), line_search=True))
