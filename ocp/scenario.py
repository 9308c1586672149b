"""The scenario of problem (P): every parameter, its unit, its source and its allowed range.

A `Scenario` is a frozen tree of small dataclasses.  Every field carries metadata
(`unit`, `doc`, `source`, allowed range) that drives three things from one place:
validation (`Scenario.__post_init__`), the table of defaults in docs/model.md
(`defaults_table()`), and TOML round-trips (`load_scenario`, `scenario_to_dict`).

Values given by the paper (Section IV-A) carry ``source="paper"``; everything else is a
documented default that a TOML file may override.  All values are SI (m, s, W, J, bit/s).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import stat
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

PAPER = "paper, Sec. IV-A"
# Upper bounds that only guard against typos that would exhaust memory or time (a horizon of 10^9
# slots, a fleet of 10^6 UAVs); far above anything the paper or the benchmarks use.
MAX_HORIZON = 100_000
MAX_RUNS = 100_000
MAX_FLEET = 1_000
MAX_CONFIG_BYTES = 1 << 20        # a scenario file is a few hundred bytes; never read a device or a huge file

# Limits that follow from the physics and from float64 (docs/scenario.md).  Inside them every FIM, rate,
# power and charge of (P) is a finite float64 for any plan within its speed limits; outside them some value
# overflows (1e200^2), underflows to zero (a prior J0 = 1/std^2 = 0 is singular) or loses every digit.
MAX_LENGTH = 1e6                  # m: positions, radii, separations.  The FIM divides by d^6: (1e7 m)^6 = 1e42
MAX_TARGET_SPEED = 1e4            # m/s: its path over T tau stays far below the lengths float64 can square thrice
MAX_UAV_SPEED = 1e3               # m/s: the induced power is sqrt(sqrt(1 + a^2) - a), a = v^2 / (2 v_h^2),
V0_RANGE = (1.0, 1e3)             # m/s: whose two terms cancel; a <= 5e5 keeps a^2 << 2^53, the difference > 0
MAX_POWER = 1e6                   # W: rotor, WPT and harvest powers; times tau and T far below 1e308
MAX_ENERGY = 1e12                 # J: battery capacities
TAU_RANGE = (1e-3, 3600.0)        # s: speeds are steps / tau (tau^2 must not underflow); Q grows like tau^3
MAX_SIGMA_Q = 1e3                 # m/s^2: Q = sigma_q^2 [[tau^3/3, ...]] next to the FIMs
PRIOR_STD_RANGE = (1e-3, 1e6)     # m, m/s: J0 = 1/std^2 must be finite and invertible beside the measurement
#                                   FIMs; std = 1e200 gives J0 = 0 (singular), 1e-200 overflows
KAPPA_RANGE = (1e-20, 1e3)        # m^-2 W: with P_tx, the range information delta P_tx / (kappa_s d^4) and
P_TX_RANGE = (1e-9, 1e4)          # W: the uplink SNR P_tx beta0 / (d^2 sigma^2) stay finite and the FIM
BETA0_RANGE = (1e-20, 1e3)        # -: invertible (p_tx = 1e300 gives an infinite FIM)
NOISE_RANGE = (1e-30, 1e3)        # W: sigma^2 = 0 or 1e-300 makes the SNR infinite
MAX_RATE = 1e15                   # bit/s, Hz: bandwidth and R_th
ZENG = "Zeng et al. 2019 (rotary-wing model)"


class ScenarioError(ValueError):
    """A scenario field has a bad value; the message names the field and the allowed range."""


def param(default, unit: str, doc: str, source: str = PAPER, lo=None, hi=None,
          lo_open: bool = False, hi_open: bool = False, length: int | None = None):
    """A scenario field with its metadata.  `lo`/`hi` bound every element of the value."""
    return field(default=default, metadata=dict(unit=unit, doc=doc, source=source, lo=lo, hi=hi,
                                                lo_open=lo_open, hi_open=hi_open, length=length))


def _range_text(meta: dict) -> str:
    lo, hi = meta["lo"], meta["hi"]
    left = "" if lo is None else f"{lo:g} {'<' if meta['lo_open'] else '<='} "
    right = "" if hi is None else f" {'<' if meta['hi_open'] else '<='} {hi:g}"
    if not left and not right:
        return "any finite value"
    return f"{left}value{right}"


def _check_number(path: str, value, meta: dict, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer)):
        what = "an integer" if kind is int else "a number"
        raise ScenarioError(f"{path} = {value!r}: expected {what}, allowed {_range_text(meta)}")
    if kind is int and not isinstance(value, (int, np.integer)):
        # a count is written as one (5, not 5.0 or 1e3): a float here is a typo or a unit mix-up
        raise ScenarioError(f"{path} = {value!r}: expected an integer (no decimal point or exponent), "
                            f"allowed {_range_text(meta)}")
    if not math.isfinite(value):
        raise ScenarioError(f"{path} = {value!r}: must be finite, allowed {_range_text(meta)}")
    lo, hi = meta["lo"], meta["hi"]
    bad_lo = lo is not None and (value <= lo if meta["lo_open"] else value < lo)
    bad_hi = hi is not None and (value >= hi if meta["hi_open"] else value > hi)
    if bad_lo or bad_hi:
        raise ScenarioError(f"{path} = {value!r}: out of range, allowed {_range_text(meta)}")
    return int(value) if kind is int else float(value)


def _coerce(path: str, value, f: dataclasses.Field):
    """Check and normalise one field value against its declared type and metadata."""
    meta = f.metadata
    t = f.type if isinstance(f.type, str) else f.type.__name__
    if t == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{path} = {value!r}: expected true or false")
        return value
    if t == "str":
        choices = meta["lo"]  # for strings, `lo` holds the tuple of allowed choices
        if not isinstance(value, str) or value not in choices:
            raise ScenarioError(f"{path} = {value!r}: allowed one of {', '.join(choices)}")
        return value
    if t == "int":
        return _check_number(path, value, meta, int)
    if t == "float":
        return _check_number(path, value, meta, float)
    if t.startswith("tuple[float"):
        if not isinstance(value, (list, tuple)) or len(value) != meta["length"]:
            raise ScenarioError(f"{path} = {value!r}: expected a list of {meta['length']} numbers")
        return tuple(_check_number(f"{path}[{i}]", v, meta, float) for i, v in enumerate(value))
    if t.startswith("tuple[tuple"):
        if value == () or value is None:
            return ()
        if not isinstance(value, (list, tuple)) or not all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
            raise ScenarioError(f"{path} = {value!r}: expected a list of [x, y] pairs (m), "
                                "or [] for the default layout")
        return tuple(tuple(_check_number(f"{path}[{i}]", v, meta, float) for v in p) for i, p in enumerate(value))
    raise TypeError(f"unsupported field type {t} for {path}")  # pragma: no cover - programming error


class _Section:
    """Mixin: validate and normalise every field on construction."""

    _section = ""

    def __post_init__(self):
        for f in fields(self):
            value = _coerce(f"{self._section}.{f.name}" if self._section else f.name, getattr(self, f.name), f)
            object.__setattr__(self, f.name, value)


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Target(_Section):
    """The aerial target: near-constant-velocity motion (eq. state_evo) and the estimator's prior."""
    _section = "target"
    initial_position: tuple[float, float, float] = param(
        (300.0, 300.0, 50.0), "m", "true target position at slot 0 (x, y, z)", length=3,
        lo=-MAX_LENGTH, hi=MAX_LENGTH)
    initial_velocity: tuple[float, float, float] = param(
        (7.0, 4.0, 0.0), "m/s", "true target velocity at slot 0; the vertical component is our default (0)",
        length=3, lo=-MAX_TARGET_SPEED, hi=MAX_TARGET_SPEED)
    sigma_q: float = param(0.5, "m/s^2", "process-noise intensity: Q = sigma_q^2 [[tau^3/3, tau^2/2], "
                           "[tau^2/2, tau]] per noisy axis (continuous white-noise acceleration)", lo=0.0,
                           hi=MAX_SIGMA_Q)
    vertical_noise: bool = param(
        False, "-", "whether the vertical axis carries process noise.  Default off: with noise on z the "
        "'target at 50 m' drifts by ~130 m (1 sigma) over 60 s and would hit the ground or climb above the UAVs",
        source="our default")
    prior_position_std: float = param(
        10.0, "m", "std of the prior on each position component: J0 = diag(I/pos_std^2, I/vel_std^2). "
        "10 m is our choice; prior_velocity_std is then fitted so that rho_1 = 80.3 m^2 for the static "
        "initial formation on the nominal path, as the paper reports (rho_1 ~ 80 m^2)",
        source="our default, fitted to the paper's rho_1", lo=PRIOR_STD_RANGE[0],
        hi=PRIOR_STD_RANGE[1])
    prior_velocity_std: float = param(
        5.25, "m/s", "std of the prior on each velocity component (see prior_position_std)",
        source="our default, fitted to the paper's rho_1", lo=PRIOR_STD_RANGE[0],
        hi=PRIOR_STD_RANGE[1])


@dataclass(frozen=True)
class Radio(_Section):
    """Radar ranging (eq. range_crb) and the uplink to the base station (eq. a2g_channel, eq. rate)."""
    _section = "radio"
    kappa_s: float = param(5e-9, "m^-2 W", "radar constant: sigma_n^2 = kappa_s d^4 / (delta P_tx)",
                           lo=KAPPA_RANGE[0], hi=KAPPA_RANGE[1])
    p_tx: float = param(1.0, "W", "MUAV transmit power, radar and uplink phases alike",
                       lo=P_TX_RANGE[0], hi=P_TX_RANGE[1])
    bandwidth: float = param(10e6, "Hz", "uplink bandwidth B", lo=0.0, lo_open=True, hi=MAX_RATE)
    beta0: float = param(1e-4, "-", "channel gain at 1 m (LoS)", lo=BETA0_RANGE[0], hi=BETA0_RANGE[1])
    noise_power: float = param(4e-13, "W", "receiver noise power sigma^2", lo=NOISE_RANGE[0],
                              hi=NOISE_RANGE[1])
    rate_min: float = param(1e6, "bit/s", "minimum uplink rate R_th (C1)", lo=0.0, hi=MAX_RATE)
    bs_position: tuple[float, float, float] = param((0.0, 0.0, 0.0), "m", "ground base station position",
                                                     length=3, lo=-MAX_LENGTH, hi=MAX_LENGTH)


@dataclass(frozen=True)
class Propulsion(_Section):
    """Rotary-wing propulsion power (eq. prop_power), shared by both tiers."""
    _section = "propulsion"
    p0: float = param(79.8563, "W", "blade profile power in hover", source=ZENG, lo=0.0, hi=MAX_POWER)
    p1: float = param(88.6279, "W", "induced power in hover", source=ZENG, lo=0.0, hi=MAX_POWER)
    u_tip: float = param(120.0, "m/s", "rotor blade tip speed", source=ZENG, lo=1.0, hi=MAX_UAV_SPEED)
    v0: float = param(4.03, "m/s", "mean rotor induced velocity in hover (v_h)", source=ZENG, lo=V0_RANGE[0],
                      hi=V0_RANGE[1])
    d0: float = param(0.6, "-", "fuselage drag ratio", source=ZENG, lo=0.0, hi=1e3)
    rho_air: float = param(1.225, "kg/m^3", "air density", source=ZENG, lo=0.0, hi=1e3)
    solidity: float = param(0.05, "-", "rotor solidity s", source=ZENG, lo=0.0, hi=1.0)
    rotor_area: float = param(0.503, "m^2", "rotor disc area A", source=ZENG, lo=0.0, hi=1e3)


@dataclass(frozen=True)
class Energy(_Section):
    """Batteries, solar harvest and UAV-to-UAV wireless power transfer (eqs. muav_battery, cuav_battery)."""
    _section = "energy"
    muav_battery_init: float = param(12e3, "J", "MUAV initial charge B_n[0]", lo=0.0, hi=MAX_ENERGY)
    muav_battery_max: float = param(20e3, "J", "MUAV capacity B_n^max (C2)", lo=0.0, lo_open=True,
                              hi=MAX_ENERGY)
    cuav_battery_init: float = param(60e3, "J", "CUAV initial charge B_m^c[0]", lo=0.0, hi=MAX_ENERGY)
    cuav_battery_max: float = param(80e3, "J", "CUAV capacity B_m^c,max (C3)", lo=0.0, lo_open=True,
                              hi=MAX_ENERGY)
    harvest_power: float = param(200.0, "W", "CUAV solar harvest e_m[t], constant", lo=0.0,
                          hi=MAX_POWER)
    d_wpt: float = param(50.0, "m", "WPT proximity radius (C5b)", lo=0.0, lo_open=True, hi=MAX_LENGTH)
    p_wpt_max: float = param(500.0, "W", "maximum WPT transmit power (C5a)", lo=0.0, hi=MAX_POWER)
    wpt_efficiency: float = param(0.8, "-", "end-to-end WPT efficiency zeta", lo=0.0, hi=1.0, lo_open=True)
    b_trig: float = param(6e3, "J", "energy-critical trigger B_n^trig (Block 1 candidate set)",
                          lo=0.0, lo_open=True)
    depleted: str = param(
        "sense", "-", "what a MUAV does from the first slot its charge ends below zero: 'sense' (it keeps "
        "sensing; running dry shows only as a C2 violation) or 'stop' (it contributes no measurement and no "
        "FIM from that slot on).  Plans that keep C2 score the same either way", source="our default",
        lo=("sense", "stop"))


@dataclass(frozen=True)
class Fleet(_Section):
    """Both tiers' size, kinematics and initial layout, at the fixed altitude H."""
    _section = "fleet"
    n_muav: int = param(3, "-", "number of mission UAVs N", lo=1, hi=MAX_FLEET)
    n_cuav: int = param(2, "-", "number of charging UAVs M", lo=0, hi=MAX_FLEET)
    altitude: float = param(100.0, "m", "fixed flight altitude H of both tiers", lo=0.0,
                            hi=MAX_LENGTH)
    v_max_muav: float = param(25.0, "m/s", "MUAV speed limit (C6a)", lo=0.0, hi=MAX_UAV_SPEED)
    v_max_cuav: float = param(20.0, "m/s", "CUAV speed limit (C6b)", lo=0.0, hi=MAX_UAV_SPEED)
    d_safe: float = param(20.0, "m", "minimum intra-tier separation (C7a, C7b)", lo=0.0,
                     hi=MAX_LENGTH)
    formation_radius: float = param(150.0, "m", "MUAVs start on a regular N-gon of this radius centred on "
                                    "the target's start (an equilateral triangle for N = 3)",
                                    lo=0.0, lo_open=True, hi=MAX_LENGTH)
    formation_phase_deg: float = param(90.0, "deg", "bearing of MUAV 0 on that N-gon (90 = due +y)",
                                       source="our default")
    cuav_ring_radius: float = param(250.0, "m", "CUAVs start on a regular M-gon of this radius centred on "
                                    "the target's start", source="our default", lo=0.0,
                                    hi=MAX_LENGTH)
    cuav_ring_phase_deg: float = param(225.0, "deg", "bearing of CUAV 0 on that M-gon (225 = toward the BS)",
                                       source="our default")
    muav_initial_xy: tuple[tuple[float, float], ...] = param(
        (), "m", "explicit MUAV start (x, y) per UAV; empty = the N-gon above", source="our default",
        lo=-MAX_LENGTH, hi=MAX_LENGTH)
    cuav_initial_xy: tuple[tuple[float, float], ...] = param(
        (), "m", "explicit CUAV start (x, y) per UAV; empty = the M-gon above", source="our default",
        lo=-MAX_LENGTH, hi=MAX_LENGTH)


SECTIONS: dict[str, type] = {"target": Target, "radio": Radio, "propulsion": Propulsion,
                             "energy": Energy, "fleet": Fleet}


@dataclass(frozen=True)
class Scenario(_Section):
    """Every parameter of problem (P); see docs/model.md for conventions."""
    horizon: int = param(60, "slots", "mission horizon T", lo=1, hi=MAX_HORIZON)
    tau: float = param(1.0, "s", "slot duration", lo=TAU_RANGE[0], hi=TAU_RANGE[1])
    area: tuple[float, float] = param((1000.0, 1000.0), "m", "mission area (x, y) extent; for plots only, "
                                      "(P) has no area constraint", lo=0.0, lo_open=True, hi=MAX_LENGTH,
                                      length=2)
    runs: int = param(10, "-", "Monte-Carlo realisations of an experiment", lo=1, hi=MAX_RUNS)
    target: Target = field(default_factory=Target)
    radio: Radio = field(default_factory=Radio)
    propulsion: Propulsion = field(default_factory=Propulsion)
    energy: Energy = field(default_factory=Energy)
    fleet: Fleet = field(default_factory=Fleet)

    def __post_init__(self):
        for f in fields(self):
            if f.name in SECTIONS:
                if not isinstance(getattr(self, f.name), SECTIONS[f.name]):
                    raise ScenarioError(f"{f.name}: expected a [{f.name}] table")
                continue
            object.__setattr__(self, f.name, _coerce(f.name, getattr(self, f.name), f))
        self._check_consistency()

    # -- cross-field consistency --------------------------------------------------------------
    def _check_consistency(self):
        e, fl = self.energy, self.fleet
        if e.b_trig >= e.muav_battery_max:
            raise ScenarioError(f"energy.b_trig = {e.b_trig:g}: out of range, allowed "
                                f"0 < value < energy.muav_battery_max ({e.muav_battery_max:g})")
        if e.muav_battery_init > e.muav_battery_max:
            raise ScenarioError(f"energy.muav_battery_init = {e.muav_battery_init:g}: out of range, allowed "
                                f"0 <= value <= energy.muav_battery_max ({e.muav_battery_max:g})")
        if e.cuav_battery_init > e.cuav_battery_max:
            raise ScenarioError(f"energy.cuav_battery_init = {e.cuav_battery_init:g}: out of range, allowed "
                                f"0 <= value <= energy.cuav_battery_max ({e.cuav_battery_max:g})")
        for name, count in (("muav_initial_xy", fl.n_muav), ("cuav_initial_xy", fl.n_cuav)):
            given = getattr(fl, name)
            if given and len(given) != count:
                raise ScenarioError(f"fleet.{name} has {len(given)} points: allowed exactly "
                                    f"{'fleet.n_muav' if name[0] == 'm' else 'fleet.n_cuav'} ({count}) or none")
        for name, pts in (("muav", self.muav_initial), ("cuav", self.cuav_initial)):
            gap, i, j = _closest_pair(pts)
            if gap < fl.d_safe or gap == 0:
                raise ScenarioError(
                    f"fleet: initial {name.upper()}s {i} and {j} are {gap:.3g} m apart: allowed >= fleet.d_safe "
                    f"({fl.d_safe:g} m) and > 0; widen fleet.{'formation' if name == 'muav' else 'cuav_ring'}_radius "
                    f"or set fleet.{name}_initial_xy")
        bs_z = self.radio.bs_position[2]
        if fl.altitude <= bs_z:
            raise ScenarioError(f"fleet.altitude = {fl.altitude:g}: out of range, allowed value > "
                                f"radio.bs_position[2] ({bs_z:g} m): the UAVs fly above the base station")
        target_z = self.target.initial_position[2]
        if fl.altitude == target_z:
            raise ScenarioError(f"fleet.altitude = {fl.altitude:g}: allowed any value but "
                                f"target.initial_position[2] ({target_z:g} m): a MUAV above the target would "
                                "be at zero range")

    # -- derived layout -----------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of MUAVs N."""
        return self.fleet.n_muav

    @property
    def m(self) -> int:
        """Number of CUAVs M."""
        return self.fleet.n_cuav

    @property
    def muav_initial(self) -> np.ndarray:
        """MUAV positions at slot 0, shape (N, 3), m."""
        fl = self.fleet
        return _layout(fl.muav_initial_xy, fl.n_muav, fl.formation_radius, fl.formation_phase_deg,
                       self.target.initial_position, fl.altitude)

    @property
    def cuav_initial(self) -> np.ndarray:
        """CUAV positions at slot 0, shape (M, 3), m."""
        fl = self.fleet
        return _layout(fl.cuav_initial_xy, fl.n_cuav, fl.cuav_ring_radius, fl.cuav_ring_phase_deg,
                       self.target.initial_position, fl.altitude)

    @property
    def target_initial_state(self) -> np.ndarray:
        """True target state zeta[0] = [position; velocity], shape (6,)."""
        return np.array(self.target.initial_position + self.target.initial_velocity, dtype=float)

    def replace(self, **changes) -> Scenario:
        """A copy with fields changed; dotted names reach into sections (``"energy.b_trig"``)."""
        return scenario_from_dict(_merge(scenario_to_dict(self), _undot(changes)))


def _layout(explicit, count, radius, phase_deg, centre, altitude) -> np.ndarray:
    if explicit:
        xy = np.array(explicit, dtype=float).reshape(count, 2)
    else:
        ang = np.deg2rad(phase_deg) + 2 * np.pi * np.arange(count) / max(count, 1)
        xy = np.array(centre[:2]) + radius * np.column_stack([np.cos(ang), np.sin(ang)])
        if count == 1:
            xy = xy.reshape(1, 2)
    return np.column_stack([xy, np.full(count, altitude)]) if count else np.zeros((0, 3))


def _closest_pair(pts: np.ndarray) -> tuple[float, int, int]:
    """(distance, i, j) of the closest pair of rows of `pts` (inf, -1, -1 with fewer than two)."""
    if len(pts) < 2:
        return math.inf, -1, -1
    i, j = np.triu_indices(len(pts), k=1)
    gaps = np.linalg.norm(pts[i] - pts[j], axis=1)
    k = int(np.argmin(gaps))                            # first of the closest pairs, in (i, j) order
    return float(gaps[k]), int(i[k]), int(j[k])


# ---------------------------------------------------------------------------------------------
# Dict / TOML round trip
# ---------------------------------------------------------------------------------------------

def _suggest(key: str, allowed) -> str:
    close = difflib.get_close_matches(key, list(allowed), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a validated `Scenario` from nested dicts (as read from TOML); unknown keys are rejected."""
    if not isinstance(data, dict):
        raise ScenarioError("scenario: expected a table of fields")
    top = {f.name for f in fields(Scenario)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in top:
            raise ScenarioError(f"unknown scenario field '{key}'{_suggest(key, top)}; "
                                f"allowed: {', '.join(sorted(top))}")
        if key in SECTIONS:
            cls = SECTIONS[key]
            if not isinstance(value, dict):
                raise ScenarioError(f"{key} = {value!r}: expected a [{key}] table")
            names = {f.name for f in fields(cls)}
            for sub in value:
                if sub not in names:
                    raise ScenarioError(f"unknown scenario field '{key}.{sub}'{_suggest(sub, names)}; "
                                        f"allowed in [{key}]: {', '.join(sorted(names))}")
            kwargs[key] = cls(**value)
        else:
            kwargs[key] = value
    return Scenario(**kwargs)


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Nested plain-Python dict of every field (tuples as lists), the inverse of `scenario_from_dict`."""
    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v
    out: dict[str, Any] = {}
    for f in fields(sc):
        v = getattr(sc, f.name)
        out[f.name] = {g.name: plain(getattr(v, g.name)) for g in fields(v)} if f.name in SECTIONS else plain(v)
    return out


RECORDS = ("derived", "experiment")        # tables of an output's scenario.toml that are records, not fields


def read_config(path: str | Path) -> dict[str, Any]:
    """The TOML document of a config file, read with the checks of `load_scenario` (a regular file of at most
    `MAX_CONFIG_BYTES`, valid TOML); `ScenarioError` (one line) otherwise."""
    p = Path(path)
    try:
        info = p.stat()
        if not stat.S_ISREG(info.st_mode):          # a folder, /dev/zero, a FIFO: never read
            raise ScenarioError(f"config file '{p}' cannot be read: not a regular file")
        if info.st_size > MAX_CONFIG_BYTES:
            raise ScenarioError(f"config file '{p}' cannot be read: {info.st_size} bytes, allowed at most "
                                f"{MAX_CONFIG_BYTES} (a scenario is a few hundred bytes)")
        with p.open("rb") as fh:
            text = fh.read(MAX_CONFIG_BYTES + 1)
        if len(text) > MAX_CONFIG_BYTES:
            raise ScenarioError(f"config file '{p}' cannot be read: more than {MAX_CONFIG_BYTES} bytes")
        return tomllib.loads(text.decode())
    except FileNotFoundError:
        raise ScenarioError(f"config file '{p}' does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"config file '{p}' is not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"config file '{p}' cannot be read: {exc.strerror or exc}") from None


def load_scenario(path: str | Path | None = None, **overrides) -> Scenario:
    """Read a TOML file of overrides (sections as in `SECTIONS`) on top of the defaults.

    A comparison's own ``scenario.toml`` is such a file: its ``[derived]`` and ``[experiment]`` tables, which
    record what the scenario implies and how it was run, are not scenario fields and are skipped.
    """
    data = read_config(path) if path is not None else {}
    data = {k: v for k, v in data.items() if k not in RECORDS}
    return scenario_from_dict(_merge(data, _undot(overrides)))


def _undot(changes: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in changes.items():
        head, _, tail = key.partition(".")
        if tail:
            out.setdefault(head, {})[tail] = value
        else:
            out[head] = value
    return out


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def defaults_table() -> str:
    """Markdown table of every field: name, default, unit, source, meaning (docs/model.md)."""
    rows = ["| field | default | unit | source | meaning |", "|---|---|---|---|---|"]

    def add(prefix, cls):
        for f in fields(cls):
            if f.name in SECTIONS and cls is Scenario:
                continue
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            text = "[]" if default == () else (f"{default:g}" if isinstance(default, float) else str(default))
            if isinstance(default, tuple):
                text = "(" + ", ".join(f"{x:g}" for x in default) + ")" if default else "[]"
            m = f.metadata
            rows.append(f"| `{prefix}{f.name}` | {text} | {m['unit']} | {m['source']} | {m['doc']} |")
    add("", Scenario)
    for name, cls in SECTIONS.items():
        add(f"{name}.", cls)
    return "\n".join(rows)


def ranges_table() -> str:
    """Markdown table of every field's allowed range (docs/scenario.md), from the same metadata as validation."""
    rows = ["| field | unit | allowed |", "|---|---|---|"]

    def add(prefix, cls):
        for f in fields(cls):
            if f.name in SECTIONS and cls is Scenario:
                continue
            m, t = f.metadata, f.type if isinstance(f.type, str) else f.type.__name__
            if t == "bool":
                allowed = "true or false"
            elif t == "str":
                allowed = "one of " + ", ".join(m["lo"])
            else:
                allowed = _range_text(m).replace("value", "each element" if t.startswith("tuple") else "value")
                allowed += ", an integer" if t == "int" else ""
            rows.append(f"| `{prefix}{f.name}` | {m['unit']} | {allowed} |")
    add("", Scenario)
    for name, cls in SECTIONS.items():
        add(f"{name}.", cls)
    return "\n".join(rows)
