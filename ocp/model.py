"""The physics of problem (P), written once for numpy arrays and CasADi symbols alike.

Every function here is generic: give it numpy values and it returns numpy values; give it
CasADi `SX`/`MX`/`DM` values and it returns a CasADi expression.  The closed-loop simulator,
the evaluator and the whole-horizon NLP all call these same functions, so they cannot drift
apart (`tests/test_model.py` checks both backends agree to 1e-9).

Conventions (also in docs/model.md):

* State ordering: zeta = [xi; xi_dot] (positions first), so F = [[I, tau I], [0, I]].  The paper's
  F = I_3 (x) [[1, tau], [0, 1]] is the same model in interleaved order.
* Vectors are 1-D numpy arrays of length 3, or CasADi 3x1 columns.
* Speeds enter as *squared* speed v2 = ||q[t] - q[t-1]||^2 / tau^2, which keeps every formula smooth
  in the positions.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .scenario import Energy, Propulsion, Radio, Scenario, Target

_SYM = (ca.SX, ca.MX, ca.DM)


# ---------------------------------------------------------------------------------------------
# Backend shim: the handful of operations whose spelling differs between numpy and CasADi
# ---------------------------------------------------------------------------------------------

def is_symbolic(*xs) -> bool:
    """True when any argument is a CasADi matrix (then results are CasADi expressions)."""
    return any(isinstance(x, _SYM) for x in xs)


def sqrt(x):
    return ca.sqrt(x) if is_symbolic(x) else np.sqrt(x)


def log2(x):
    return ca.log(x) / np.log(2.0) if is_symbolic(x) else np.log2(x)


def clip(x, lo, hi):
    return ca.fmin(ca.fmax(x, lo), hi) if is_symbolic(x) else np.clip(x, lo, hi)


def dot(a, b):
    """Inner product of two 3-vectors."""
    return ca.dot(a, b) if is_symbolic(a, b) else np.dot(a, b)


def sumsq(a):
    """Squared Euclidean norm of a vector."""
    return dot(a, a)


def outer(a):
    """a a^T for a 3-vector."""
    return a @ a.T if is_symbolic(a) else np.outer(a, a)


def inv(a):
    return ca.inv(a) if is_symbolic(a) else np.linalg.inv(a)


def trace(a):
    return ca.trace(a) if is_symbolic(a) else np.trace(a)


def _embed_position_block(block):
    """6x6 matrix with `block` (3x3) in the position-position corner and zeros elsewhere."""
    if is_symbolic(block):
        z = type(block).zeros(3, 3)
        return ca.blockcat([[block, z], [z, z]])
    out = np.zeros((6, 6))
    out[:3, :3] = block
    return out


# ---------------------------------------------------------------------------------------------
# Target motion (eq. state_evo) and the prior
# ---------------------------------------------------------------------------------------------

def transition_matrix(tau: float) -> np.ndarray:
    """F = [[I, tau I], [0, I]] for zeta = [position; velocity]."""
    return np.block([[np.eye(3), tau * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])


def process_noise(tau: float, sigma_q: float, vertical: bool) -> np.ndarray:
    """Continuous white-noise-acceleration Q, positions first, sigma_q^2 as the spectral density.

    Per noisy axis the (position, velocity) block is sigma_q^2 [[tau^3/3, tau^2/2], [tau^2/2, tau]];
    the vertical axis is noise-free unless `vertical`.
    """
    axes = np.array([1.0, 1.0, 1.0 if vertical else 0.0])
    s = sigma_q ** 2 * np.diag(axes)
    return np.block([[tau ** 3 / 3 * s, tau ** 2 / 2 * s], [tau ** 2 / 2 * s, tau * s]])


def prior_fim(target: Target) -> np.ndarray:
    """J0 = diag(I / prior_position_std^2, I / prior_velocity_std^2)."""
    return np.diag([target.prior_position_std ** -2.0] * 3 + [target.prior_velocity_std ** -2.0] * 3)


def dynamics(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, Q, J0) of a scenario."""
    return (transition_matrix(sc.tau), process_noise(sc.tau, sc.target.sigma_q, sc.target.vertical_noise),
            prior_fim(sc.target))


# ---------------------------------------------------------------------------------------------
# Radar ranging, FIM and the PCRB recursion (eqs. range_crb, jacobian, fim_single, pcrb_update)
# ---------------------------------------------------------------------------------------------

def range_information(d2, delta, radio: Radio):
    """1 / sigma_n^2 = delta P_tx / (kappa_s d^4), with d2 = d^2; zero when delta = 0 (no sensing)."""
    return delta * radio.p_tx / (radio.kappa_s * d2 ** 2)


def range_variance(d2, delta, radio: Radio):
    """sigma_n^2 = kappa_s d^4 / (delta P_tx) (eq. range_crb), m^2.  Infinite when delta = 0."""
    return radio.kappa_s * d2 ** 2 / (delta * radio.p_tx)


def range_jacobian(q, xi):
    """Position part of h_n (eq. jacobian): (q - xi)^T / ||q - xi||; the velocity part is zero."""
    e = q - xi
    return e / sqrt(sumsq(e))


def fim_single(q, xi, delta, radio: Radio):
    """J_{M,n} = h^T h / sigma^2 (eq. fim_single) = delta P/(kappa d^6) blockdiag(e e^T, 0), e = q - xi."""
    e = q - xi
    d2 = sumsq(e)
    return _embed_position_block(range_information(d2, delta, radio) / d2 * outer(e))


def measurement_fim(qs, xi, deltas, radio: Radio):
    """Sum of J_{M,n} over the MUAVs; `qs` and `deltas` are sequences (one entry per MUAV)."""
    total = fim_single(qs[0], xi, deltas[0], radio)
    for q, d in zip(qs[1:], deltas[1:], strict=True):
        total = total + fim_single(q, xi, d, radio)
    return total


def predict_fim(j_prev, f, q):
    """Prediction FIM J_p[t] = (F J[t-1]^{-1} F^T + Q)^{-1} (the braced term of eq. pcrb_update)."""
    return inv(f @ inv(j_prev) @ f.T + q)


def pcrb_update(j_prev, f, q, j_meas):
    """J[t] = J_p[t] + sum_n J_{M,n}[t] (eq. pcrb_update)."""
    return predict_fim(j_prev, f, q) + j_meas


def rho(j):
    """rho_t = tr(J[t]^{-1}) (eq. pcrb_metric), mixed units m^2 + (m/s)^2."""
    return trace(inv(j))


def position_bound(j):
    """sqrt(tr([J^{-1}]_{1:3,1:3})), the PCRB position RMSE bound, m."""
    return sqrt(trace(inv(j)[:3, :3]))


# ---------------------------------------------------------------------------------------------
# Uplink (eqs. a2g_channel, rate, delta_opt)
# ---------------------------------------------------------------------------------------------

def channel_gain(q, radio: Radio):
    """h_n = beta0 / ||q - q_bs||^2 (eq. a2g_channel)."""
    return radio.beta0 / sumsq(q - _vec_like(radio.bs_position, q))


def uplink_capacity(q, radio: Radio):
    """B log2(1 + P_tx h / sigma^2): the rate with the whole slot spent on the uplink, bit/s."""
    return radio.bandwidth * log2(1 + radio.p_tx * channel_gain(q, radio) / radio.noise_power)


def uplink_rate(q, delta, radio: Radio):
    """R_n = (1 - delta) B log2(1 + P_tx h / sigma^2) (eq. rate), bit/s."""
    return (1 - delta) * uplink_capacity(q, radio)


def delta_opt(q, radio: Radio):
    """Closed-form time split (eq. delta_opt): [1 - R_th / capacity] projected onto [0, 1]."""
    return clip(1 - radio.rate_min / uplink_capacity(q, radio), 0.0, 1.0)


def _vec_like(v, like):
    return ca.DM(v) if is_symbolic(like) else np.asarray(v, dtype=float)


# ---------------------------------------------------------------------------------------------
# Energy (eqs. prop_power, muav_battery, cuav_battery)
# ---------------------------------------------------------------------------------------------

def propulsion_power(v2, prop: Propulsion):
    """Rotary-wing propulsion power at squared horizontal speed v2 (eq. prop_power), W."""
    blade = prop.p0 * (1 + 3 * v2 / prop.u_tip ** 2)
    induced = prop.p1 * sqrt(sqrt(1 + v2 ** 2 / (4 * prop.v0 ** 4)) - v2 / (2 * prop.v0 ** 2))
    parasite = 0.5 * prop.d0 * prop.rho_air * prop.solidity * prop.rotor_area * v2 ** 1.5
    return blade + induced + parasite


def speed_squared(p_now, p_prev, tau: float):
    """v2 = ||p[t] - p[t-1]||^2 / tau^2 for the flight during slot t."""
    return sumsq(p_now - p_prev) / tau ** 2


def muav_battery_step(b_prev, v2, wpt_in, sc: Scenario):
    """B_n[t] = B_n[t-1] - (P_prop(v) + P_tx) tau + zeta sum_m a p tau (eq. muav_battery), J.

    `wpt_in` is sum_m a_{n,m} p_{n,m}, the power the CUAVs *send* (W, before efficiency).
    """
    e: Energy = sc.energy
    return b_prev - (propulsion_power(v2, sc.propulsion) + sc.radio.p_tx) * sc.tau \
        + e.wpt_efficiency * wpt_in * sc.tau


def cuav_battery_step(b_prev, v2, wpt_out, sc: Scenario):
    """B_m^c[t] = B_m^c[t-1] + e tau - P_prop(v) tau - sum_n a p tau (eq. cuav_battery), J."""
    return b_prev + (sc.energy.harvest_power - propulsion_power(v2, sc.propulsion) - wpt_out) * sc.tau
