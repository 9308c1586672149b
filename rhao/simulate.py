"""The closed loop: true target, noisy range measurements, the EKF, and a policy -> `Plan`.

The simulator owns the truth.  Each slot t it runs the EKF prediction, hands the policy an
`Observation` (estimate, prediction FIM, own positions and batteries -- never the true target),
applies the `Decision`, updates both tiers' batteries with the same physics the evaluator uses,
takes each sensing MUAV's range measurement z_n = d_n + sigma_n eps_n (eq. range_crb at the
*true* range and the slot's delta_n, eps_n from the realisation's common random numbers) and
runs the EKF update.
"""

from __future__ import annotations

import functools
import importlib
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ocp import Plan, Realisation, Scenario, model
from ocp.evaluate import slot_batteries

from .baselines import B1Static, B2Deflect, B2FixedDelta, B3Greedy, B4Random
from .ekf import RangeEKF
from .energy import RHAOCritical, RHAOEarly, RHAOEnergy, RHAOFollow
from .mpc import MPC, parse_window
from .policy import RHAO, Observation, Policy, RHAOMonotone
from .prox import RHAOProximal, RHAOProximalBound

SPEC = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*:[A-Za-z_]\w*")   # an importable ``package.module:Class``


class _Registry(dict):
    """Policy classes by name.  Also holds, without listing them, every ``mpc-W`` (W >= 1): ``"mpc-5" in
    POLICIES`` is true and ``POLICIES["mpc-5"](sc)`` builds `MPC` with W = 5; and every ``module:Class``
    naming an importable `Policy` subclass (`policy_class`), a researcher's own method."""

    def __contains__(self, name) -> bool:
        return super().__contains__(name) or name in ALIASES or (
            isinstance(name, str) and (parse_window(name) is not None or SPEC.fullmatch(name) is not None))

    def __missing__(self, name):
        if name in ALIASES:
            return self[ALIASES[name]]
        if isinstance(name, str) and SPEC.fullmatch(name):
            return policy_class(name)
        window = parse_window(name) if isinstance(name, str) else None
        if window is None:
            raise KeyError(name)
        return functools.partial(MPC, window=window)


# former names, accepted for one release (CHANGELOG.md): a method given by one runs, and its rows carry, the new name
ALIASES = {"rhao-mm": "rhao-ls"}
POLICIES: dict[str, type[Policy]] = _Registry({cls.name: cls for cls in (
    RHAO, RHAOMonotone, RHAOProximal, RHAOProximalBound, RHAOEarly, RHAOCritical, RHAOFollow, RHAOEnergy,
    B1Static, B2FixedDelta, B2Deflect, B3Greedy, B4Random)})
METHOD_NAMES = ", ".join(POLICIES) + ", mpc-<W>, module:Class"
RESERVED = ("ocp-", "lower-bound")          # row names of the reference and the bound


def policy_class(spec: str) -> type[Policy]:
    """The `Policy` subclass named by ``package.module:Class`` (imported here; in a worker process too).

    Its class attribute `name` is the method's name in every table, so it must be set, unique among the
    built-in methods and not start with ``ocp-``.  Raises ValueError with a one-line reason.
    """
    module, _, attr = spec.partition(":")
    try:
        found = getattr(importlib.import_module(module), attr)
    except ModuleNotFoundError as exc:
        raise ValueError(f"'{spec}': cannot import module '{exc.name}'") from None
    except AttributeError:
        raise ValueError(f"'{spec}': module '{module}' has no attribute '{attr}'") from None
    except (Exception, SystemExit) as exc:          # a module that calls sys.exit on import is a bad method too
        raise ValueError(f"'{spec}': importing '{module}' raised {type(exc).__name__}: {exc}") from None
    if not (isinstance(found, type) and issubclass(found, Policy)):
        raise ValueError(f"'{spec}' is not a subclass of rhao.Policy")
    name = found.name
    if not isinstance(name, str) or name == Policy.name or not name.strip():
        raise ValueError(f"'{spec}': set the class attribute `name` (the method's name in the tables)")
    if (dict.__contains__(POLICIES, name) or name in ALIASES or parse_window(name) is not None
            or name.startswith(RESERVED)):
        raise ValueError(f"'{spec}': its name '{name}' is taken by a built-in method; choose another `name`")
    return found


def method_name(method: str) -> str:
    """The name a method's rows carry: its own for built-ins and ``mpc-W`` (the new one for a former name in
    `ALIASES`), the class's `name` for ``module:Class``.  Raises ValueError (with the reason) for a method that
    is not in `POLICIES`."""
    method = ALIASES.get(method, method)
    if SPEC.fullmatch(method):
        return policy_class(method).name
    if method not in POLICIES:
        raise ValueError(f"unknown method '{method}'")
    return method


def make_policy(name: str, sc: Scenario) -> Policy:
    """Build the named policy for a scenario (once; reuse it across realisations); ``mpc-W`` is `MPC`."""
    try:
        return POLICIES[name](sc)
    except KeyError:
        raise ValueError(f"unknown method '{name}': allowed {METHOD_NAMES}") from None


@dataclass
class Trace:
    """A closed-loop run: the plan plus what the estimator did.

    Attributes
    ----------
    plan : Plan
        The decisions; `plan.info.slots[t - 1]` is the policy's log of slot t.
    estimates : ndarray (T + 1, 6)
        EKF posterior mean zeta_hat[t] (row 0: the prior mean).
    covariances : ndarray (T + 1, 6, 6)
        EKF posterior covariance.
    ranges : ndarray (T + 1, N)
        Measured ranges, m (NaN where a MUAV did not sense; row 0 NaN).
    """
    plan: Plan
    estimates: np.ndarray
    covariances: np.ndarray
    ranges: np.ndarray


REPLICA_OFFSET = "RHAO_BENCH_REPLICA_OFFSET"


def replica_offset() -> int:
    """K from the environment variable RHAO_BENCH_REPLICA_OFFSET (default 0): every closed loop then runs
    replica r + K where it is asked for replica r, so that a whole comparison, or the test suite
    (``pytest --replica-offset K``, docs/testing.md), runs on perturbed replicas.  Raises ValueError with a
    one-line reason for anything but a whole number >= 0."""
    text = os.environ.get(REPLICA_OFFSET, "0").strip() or "0"
    if not text.isdigit():
        raise ValueError(f"{REPLICA_OFFSET}={text!r}: allowed a whole number >= 0")
    return int(text)


def simulate(sc: Scenario, realisation: Realisation, policy: Policy | str, horizon: int | None = None,
             replica: int = 0, on_slot: Callable[[int], None] | None = None) -> Trace:
    """Run `policy` in closed loop on `realisation` for `horizon` slots (default: the scenario's).

    `replica` k starts the EKF at `Realisation.initial_estimate(k)` (0: unperturbed; k >= 1: perturbed by a
    relative 1e-12), shifted by `replica_offset`.  `on_slot(t)`, if given, is called just before the policy
    decides slot t (`compare.isolation` times each slot's decision with it).
    """
    policy = make_policy(policy, sc) if isinstance(policy, str) else policy
    T = sc.horizon if horizon is None else int(horizon)
    if realisation.horizon < T:
        raise ValueError(f"realisation covers {realisation.horizon} slots, {T} requested")
    F, Q, J0 = model.dynamics(sc)
    ekf = RangeEKF(realisation.initial_estimate(replica + replica_offset()), np.linalg.inv(J0))
    policy.reset(realisation.policy_rng())
    plan = Plan.empty(policy.name, sc, T)
    est = np.empty((T + 1, 6))
    cov = np.empty((T + 1, 6, 6))
    ranges = np.full((T + 1, sc.n), np.nan)
    est[0], cov[0] = ekf.mean, ekf.cov
    bm = np.full(sc.n, sc.energy.muav_battery_init)
    bc = np.full(sc.m, sc.energy.cuav_battery_init)
    stop, dry = sc.energy.depleted == "stop", np.zeros(sc.n, dtype=bool)
    wall = 0.0
    for t in range(1, T + 1):
        ekf.predict(F, Q)
        obs = Observation(t, plan.muav[t - 1].copy(), plan.cuav[t - 1].copy(), bm.copy(), bc.copy(),
                          ekf.mean.copy(), ekf.information)
        if on_slot is not None:
            on_slot(t)
        t0 = time.perf_counter()
        dec = policy.step(obs)
        dt = time.perf_counter() - t0
        wall += dt
        plan.muav[t], plan.cuav[t], plan.delta[t] = dec.muav, dec.cuav, dec.delta
        plan.admission[t], plan.wpt_power[t] = dec.admission, dec.wpt_power
        plan.info.slots.append({"slot": t, "step_time": dt, **dec.log})
        bm, bc = slot_batteries(sc, plan.muav[t - 1], plan.muav[t], plan.cuav[t - 1], plan.cuav[t],
                                dec.admission, dec.wpt_power, bm, bc)
        # radar ranging at the true target position (energy.depleted = "stop": not by a MUAV that ran dry)
        dry |= (bm < 0) & stop
        sensed = (dec.delta > 0) & ~dry
        d = np.linalg.norm(dec.muav - realisation.target[t, :3], axis=1)
        sigma = np.sqrt(model.range_variance(d[sensed] ** 2, np.minimum(dec.delta[sensed], 1.0), sc.radio))
        ranges[t, sensed] = d[sensed] + sigma * realisation.range_noise[t, sensed]
        ekf.update(ranges[t], dec.muav, np.where(dry, 0.0, dec.delta), sc.radio)
        est[t], cov[t] = ekf.mean, ekf.cov
    statuses = {s.get("status", "ok") for s in plan.info.slots}
    plan.info.status = "ok" if statuses <= {"ok", "optimal"} else ",".join(sorted(statuses - {"ok", "optimal"}))
    plan.info.iterations = int(sum(s.get("sca_iterations", 0) for s in plan.info.slots))
    plan.info.wall_time = wall
    return Trace(plan, est, cov, ranges)


def run(sc: Scenario, realisation: Realisation, method: Policy | str, horizon: int | None = None,
        replica: int = 0, on_slot: Callable[[int], None] | None = None) -> Plan:
    """The plan of `method` in closed loop on `realisation`, replica `replica` (see `simulate`)."""
    return simulate(sc, realisation, method, horizon, replica, on_slot).plan
