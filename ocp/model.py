"""The physics of problem (P), written once for numpy arrays and CasADi symbols alike.

Every function here is generic: give it numpy values and it returns numpy values; give it
CasADi `SX`/`MX`/`DM` values and it returns a CasADi expression.  The closed-loop simulator,
the evaluator and the whole-horizon NLP all call these same functions, so they cannot drift
apart (`tests/test_model.py` checks both backends agree to 1e-9).

Conventions (also in docs/model.md):

* State ordering: zeta = [xi; xi_dot] (positions first), so F = [[I, tau I], [0, I]].  The paper's
  F = I_3 (x) [[1, tau], [0, 1]] is the same model in interleaved order.
* Vectors are 1-D numpy arrays of length 3, or CasADi 3x1 columns.  On numpy the per-vector formulas
  also take stacks: an (N, 3) array is N vectors (one per row), and scalars that go with them are (N,)
  arrays, so the closed loop evaluates a whole swarm in one call of the same formula.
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
    for x in xs:
        if isinstance(x, _SYM):
            return True
    return False


def sqrt(x):
    return ca.sqrt(x) if isinstance(x, _SYM) else np.sqrt(x)


def log2(x):
    return ca.log(x) / np.log(2.0) if isinstance(x, _SYM) else np.log2(x)


def clip(x, lo, hi):
    return ca.fmin(ca.fmax(x, lo), hi) if isinstance(x, _SYM) else np.minimum(np.maximum(x, lo), hi)


def dot(a, b):
    """Inner product of two 3-vectors; on numpy, of each row pair of (..., 3) stacks (shape (...))."""
    if is_symbolic(a, b):
        return ca.dot(a, b)
    # one BLAS dot product per row (for a single vector the same number as np.dot)
    return (np.asarray(a)[..., None, :] @ np.asarray(b)[..., :, None])[..., 0, 0][()]


def sumsq(a):
    """Squared Euclidean norm of a vector (on numpy: of each row of a (..., 3) stack)."""
    return dot(a, a)


def outer(a):
    """a a^T for a 3-vector (on numpy: one 3x3 per row of a (..., 3) stack)."""
    return a @ a.T if isinstance(a, _SYM) else a[..., :, None] * a[..., None, :]


def scale(c, m):
    """c m for a scalar c and a matrix m; on numpy also a stack: c (...,) times m (..., r, k)."""
    return c * m if is_symbolic(c, m) else np.asarray(c)[..., None, None] * m


def power(x, k):
    """x ** k.  On numpy through C pow() for scalars and arrays alike: numpy squares an array by x * x but a
    scalar by pow(), which differ in the last bit now and then, and a stack of MUAVs must give the same
    numbers as one MUAV at a time."""
    return x ** k if isinstance(x, _SYM) else np.float_power(x, k)


def inv(a):
    return ca.inv(a) if isinstance(a, _SYM) else np.linalg.inv(a)


def trace(a):
    return ca.trace(a) if isinstance(a, _SYM) else np.trace(a)


def _embed_position_block(block):
    """6x6 matrix with `block` (3x3) in the position-position corner and zeros elsewhere (numpy: per
    leading index of a (..., 3, 3) stack)."""
    if isinstance(block, _SYM):
        z = type(block).zeros(3, 3)
        return ca.blockcat([[block, z], [z, z]])
    out = np.zeros(block.shape[:-2] + (6, 6))
    out[..., :3, :3] = block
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
    return delta * radio.p_tx / (radio.kappa_s * power(d2, 2))


def range_variance(d2, delta, radio: Radio):
    """sigma_n^2 = kappa_s d^4 / (delta P_tx) (eq. range_crb), m^2.  Infinite when delta = 0."""
    return radio.kappa_s * d2 ** 2 / (delta * radio.p_tx)


def range_jacobian(q, xi):
    """Position part of h_n (eq. jacobian): (q - xi)^T / ||q - xi||; the velocity part is zero."""
    e = q - xi
    return e / sqrt(sumsq(e))


def _fim_position_block(q, xi, delta, radio: Radio):
    """The position block of J_{M,n}: delta P/(kappa d^6) e e^T, e = q - xi (on numpy: per row of a stack
    `q` (N, 3) with `delta` (N,), shape (N, 3, 3))."""
    e = q - xi
    d2 = sumsq(e)
    return scale(range_information(d2, delta, radio) / d2, outer(e))


def fim_single(q, xi, delta, radio: Radio):
    """J_{M,n} = h^T h / sigma^2 (eq. fim_single) = delta P/(kappa d^6) blockdiag(e e^T, 0), e = q - xi."""
    return _embed_position_block(_fim_position_block(q, xi, delta, radio))


def measurement_fim(qs, xi, deltas, radio: Radio):
    """Sum of J_{M,n} over the MUAVs; `qs` and `deltas` are sequences (one entry per MUAV), on numpy
    also an (N, 3) and an (N,) array.

    On numpy the N blocks are formed in one call of the same formula as `fim_single` and summed in MUAV order
    (the same additions, in the same order, as the symbolic sum below).
    """
    numeric = isinstance(qs, np.ndarray) and isinstance(deltas, np.ndarray) and not isinstance(xi, _SYM)
    if not numeric and is_symbolic(xi, *qs, *deltas):
        total = fim_single(qs[0], xi, deltas[0], radio)
        for q, d in zip(qs[1:], deltas[1:], strict=True):
            total = total + fim_single(q, xi, d, radio)
        return total
    qs, deltas = np.asarray(qs, dtype=float), np.asarray(deltas, dtype=float)
    if qs.ndim != 2 or qs.shape != deltas.shape + (3,) or len(qs) == 0:
        raise ValueError(f"measurement_fim: positions of shape {qs.shape} with splits of shape {deltas.shape}: "
                         "allowed (N, 3) and (N,), N >= 1")
    blocks = _fim_position_block(qs, np.asarray(xi, dtype=float), deltas, radio)
    return _embed_position_block(np.add.reduce(blocks, axis=0))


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
