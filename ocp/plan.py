"""`Plan`: what every method produces, in one shape, with a lossless CSV round trip.

Slot convention (docs/model.md): row 0 of every array is slot 0, the initial state.
For t = 1..T the UAVs fly from row t-1 to row t during slot t, MUAV n senses at q[t] with split
delta[t, n], and CUAV m sends wpt_power[t, n, m] watts to MUAV n during slot t when
admission[t, n, m] = 1.  Row 0 of the decision arrays is unused: delta[0] is NaN, admission[0]
and wpt_power[0] are zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import model
from .scenario import Scenario


@dataclass
class SolveInfo:
    """How a plan was obtained: solver status, iterations, wall time, per-slot records and, for a
    whole-horizon reference, the evaluated mean rho of each solve of its multi-start (NaN: infeasible)."""
    status: str = "ok"
    iterations: int = 0
    wall_time: float = 0.0
    slots: list[dict] = field(default_factory=list)
    local_optima: tuple[float, ...] = ()


@dataclass
class Plan:
    """Per-slot decisions of every UAV over slots 0..T.

    Attributes
    ----------
    method : str
        Name of the method that made the plan.
    muav : ndarray, shape (T + 1, N, 3)
        MUAV positions q_n[t], m.
    cuav : ndarray, shape (T + 1, M, 3)
        CUAV positions u_m[t], m.
    delta : ndarray, shape (T + 1, N)
        Sensing time split delta_n[t] (row 0 NaN).
    admission : ndarray, shape (T + 1, N, M)
        Charging admission a_{n,m}[t]; binary except for a relaxed OCP.
    wpt_power : ndarray, shape (T + 1, N, M)
        WPT transmit power p_{n,m}[t], W, before efficiency.
    info : SolveInfo
        Not part of the CSV.
    """
    method: str
    muav: np.ndarray
    cuav: np.ndarray
    delta: np.ndarray
    admission: np.ndarray
    wpt_power: np.ndarray
    info: SolveInfo = field(default_factory=SolveInfo)

    def __post_init__(self):
        T1, N = self.delta.shape
        M = self.cuav.shape[1]
        expect = {"muav": (T1, N, 3), "cuav": (T1, M, 3), "admission": (T1, N, M), "wpt_power": (T1, N, M)}
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"Plan.{name} has shape {getattr(self, name).shape}, expected {shape}")

    @property
    def horizon(self) -> int:
        return self.delta.shape[0] - 1

    @classmethod
    def empty(cls, method: str, sc: Scenario, horizon: int | None = None) -> Plan:
        """A plan with every UAV at its start, delta NaN and no WPT, to be filled slot by slot."""
        T = sc.horizon if horizon is None else horizon
        return cls(method=method,
                   muav=np.repeat(sc.muav_initial[None], T + 1, axis=0),
                   cuav=np.repeat(sc.cuav_initial[None], T + 1, axis=0),
                   delta=np.full((T + 1, sc.n), np.nan),
                   admission=np.zeros((T + 1, sc.n, sc.m)),
                   wpt_power=np.zeros((T + 1, sc.n, sc.m)))

    # -- CSV ----------------------------------------------------------------------------------
    def to_frame(self) -> pd.DataFrame:
        """Long table, one row per (slot, kind, index); MUAV rows carry delta and, per CUAV m,
        ``admission_m{m}`` and ``wpt_power_m{m}``."""
        T1, N, M = self.admission.shape
        rows = []
        for t in range(T1):
            for n in range(N):
                row = {"slot": t, "kind": "muav", "index": n, "x": self.muav[t, n, 0], "y": self.muav[t, n, 1],
                       "z": self.muav[t, n, 2], "delta": self.delta[t, n]}
                for m in range(M):
                    row[f"admission_m{m}"] = self.admission[t, n, m]
                    row[f"wpt_power_m{m}"] = self.wpt_power[t, n, m]
                rows.append(row)
            for m in range(M):
                rows.append({"slot": t, "kind": "cuav", "index": m, "x": self.cuav[t, m, 0],
                             "y": self.cuav[t, m, 1], "z": self.cuav[t, m, 2]})
        cols = ["slot", "kind", "index", "x", "y", "z", "delta"] + \
            [c for m in range(M) for c in (f"admission_m{m}", f"wpt_power_m{m}")]
        return pd.DataFrame(rows, columns=cols)

    def to_csv(self, path: str | Path) -> None:
        """Write the plan; floats in shortest round-trip form, so `from_csv` restores it bit for bit."""
        self.to_frame().to_csv(path, index=False, float_format="%.17g")

    @classmethod
    def from_frame(cls, df: pd.DataFrame, method: str = "") -> Plan:
        mu = df[df["kind"] == "muav"].sort_values(["slot", "index"])
        cu = df[df["kind"] == "cuav"].sort_values(["slot", "index"])
        T1 = int(df["slot"].max()) + 1
        N = int(mu["index"].max()) + 1 if len(mu) else 0
        M = sum(c.startswith("admission_m") for c in df.columns)
        xyz = ["x", "y", "z"]
        admission = np.stack([mu[f"admission_m{m}"].to_numpy(float) for m in range(M)], axis=-1) \
            if M else np.zeros((T1 * N, 0))
        power = np.stack([mu[f"wpt_power_m{m}"].to_numpy(float) for m in range(M)], axis=-1) \
            if M else np.zeros((T1 * N, 0))
        return cls(method=method,
                   muav=mu[xyz].to_numpy(float).reshape(T1, N, 3),
                   cuav=cu[xyz].to_numpy(float).reshape(T1, M, 3),
                   delta=mu["delta"].to_numpy(float).reshape(T1, N),
                   admission=admission.reshape(T1, N, M),
                   wpt_power=power.reshape(T1, N, M))

    @classmethod
    def from_csv(cls, path: str | Path, method: str = "") -> Plan:
        return cls.from_frame(pd.read_csv(path), method=method)

    # -- a JSON record: exact (floats as their repr), data only --------------------------------
    ARRAYS = ("muav", "cuav", "delta", "admission", "wpt_power")

    def to_record(self) -> dict:
        """The arrays as nested lists, and of the info what a comparison reads: status, iterations, wall time
        and each slot's SOCP failures (`from_record` restores them exactly)."""
        info = self.info
        # the shapes too: nested lists lose an empty axis (no CUAVs: cuav (T + 1, 0, 3) reads back as (T + 1, 0))
        return {**{name: getattr(self, name).tolist() for name in self.ARRAYS},
                "shapes": {name: list(getattr(self, name).shape) for name in self.ARRAYS}, "status": str(info.status),
                "iterations": int(info.iterations), "wall_time": float(info.wall_time),
                "socp_failures": [int(s.get("socp_failures", 0)) for s in info.slots]}

    @classmethod
    def from_record(cls, record: dict, method: str) -> Plan:
        """The plan of a `to_record` record; ValueError with a one-line reason for anything else."""
        if not isinstance(record, dict) or not set(cls.ARRAYS) <= set(record):
            raise ValueError("not a plan record")
        status, iterations, wall, fails = (record.get(k) for k in ("status", "iterations", "wall_time",
                                                                    "socp_failures"))
        counts = isinstance(fails, list) and all(type(n) is int and n >= 0 for n in fails)
        if not (isinstance(status, str) and type(iterations) is int and iterations >= 0 and counts
                and isinstance(wall, float | int) and 0 <= wall < np.inf):
            raise ValueError("the plan record's status, iterations, wall_time or socp_failures are malformed")
        shapes = record.get("shapes")
        if not (isinstance(shapes, dict) and set(shapes) == set(cls.ARRAYS) and all(
                isinstance(v, list) and all(type(n) is int and n >= 0 for n in v) for v in shapes.values())):
            raise ValueError("the plan record's shapes are malformed")
        try:
            arrays = {name: np.array(record[name], dtype=float).reshape(shapes[name]) for name in cls.ARRAYS}
            plan = cls(method, **arrays)
        except (TypeError, ValueError, IndexError, OverflowError) as exc:
            raise ValueError(f"the plan record's arrays are malformed ({' '.join(str(exc).split())[:100]})") from None
        plan.info = SolveInfo(" ".join(status.split())[:300], iterations, float(wall),
                              [{"slot": t, "socp_failures": n} for t, n in enumerate(fails, 1)])
        return plan


def static_plan(sc: Scenario, horizon: int | None = None, method: str = "static") -> Plan:
    """The paper's static initial plan: every UAV holds its start, delta = delta* each slot, no WPT."""
    plan = Plan.empty(method, sc, horizon)
    plan.delta[1:] = [[float(model.delta_opt(q, sc.radio)) for q in sc.muav_initial]] * plan.horizon
    return plan


# No entry of a plan (m, W or a fraction) comes near this: beyond it the plan is a method's bug, and its squared and
# cubed differences (ranges, speeds, propulsion power) would no longer be numbers worth scoring or drawing.
MAX_MAGNITUDE = 1e9


def check_plan(plan: Plan, sc: Scenario, horizon: int | None = None) -> None:
    """ValueError, with a one-line reason, unless `plan` is a `Plan` of `sc`'s fleet over `horizon` slots
    (default: the scenario's) of float arrays whose entries are finite and at most `MAX_MAGNITUDE` in size
    (delta from slot 1 on: row 0 is unused).  `compare` checks every plan so before anything reads it."""
    if not isinstance(plan, Plan):
        raise ValueError(f"not a Plan but a {type(plan).__name__}")
    T1, N, M = (sc.horizon if horizon is None else horizon) + 1, sc.n, sc.m
    expect = {"muav": (T1, N, 3), "cuav": (T1, M, 3), "delta": (T1, N), "admission": (T1, N, M),
              "wpt_power": (T1, N, M)}
    for name, shape in expect.items():
        values = getattr(plan, name)
        if not isinstance(values, np.ndarray) or values.dtype != np.float64 or values.shape != shape:
            found = f"{values.dtype} array of shape {values.shape}" if isinstance(values, np.ndarray) else \
                type(values).__name__
            raise ValueError(f"plan '{plan.method}': {name} is a {found}, expected float64 of shape {shape}")
        rows = values[1:] if name == "delta" else values
        bad = ~np.isfinite(rows) | (np.abs(rows) > MAX_MAGNITUDE)
        if bad.any():
            where = np.argwhere(bad)[0]
            slot = int(where[0]) + (name == "delta")
            value = float(rows[tuple(where)])
            what = "is not finite" if not np.isfinite(value) else f"exceeds {MAX_MAGNITUDE:g} in size"
            raise ValueError(f"plan '{plan.method}': {name} {what} ({value:g} in slot {slot})")
