"""The PCRB recursion against independent computations: Kalman covariance, batch information, Stone Soup."""

import datetime

import numpy as np
import pytest

from ocp import Scenario, model
from ocp.evaluate import pcrb_trajectory

SC = Scenario().replace(**{"target.vertical_noise": True})       # Q positive definite (batch form needs Q^-1)


def _case(T=12, seed=3):
    rng = np.random.default_rng(seed)
    F, Q, J0 = model.dynamics(SC)
    path = np.empty((T + 1, 6))
    path[0] = SC.target_initial_state
    for t in range(1, T + 1):
        path[t] = F @ path[t - 1]
    muav = np.repeat(SC.muav_initial[None], T + 1, axis=0) + rng.uniform(-20, 20, (T + 1, SC.n, 3)) * [1, 1, 0]
    delta = rng.uniform(0.3, 1.0, (T + 1, SC.n))
    return F, Q, J0, path, muav, delta


def _measurement_rows(muav_t, xi_t, delta_t):
    """H (rows h_n) and R = diag(sigma_n^2) of the linearised range measurements."""
    H = np.zeros((len(muav_t), 6))
    Rm = np.zeros(len(muav_t))
    for n, (q, d) in enumerate(zip(muav_t, delta_t, strict=True)):
        e = q - xi_t
        H[n, :3] = e / np.linalg.norm(e)
        Rm[n] = model.range_variance(e @ e, d, SC.radio)
    return H, np.diag(Rm)


def test_recursion_equals_kalman_joseph_covariance():
    F, Q, J0, path, muav, delta = _case()
    J = pcrb_trajectory(SC, muav, delta, path[:, :3])
    P = np.linalg.inv(J0)
    for t in range(1, len(path)):
        Pp = F @ P @ F.T + Q
        H, Rm = _measurement_rows(muav[t], path[t, :3], delta[t])
        K = Pp @ H.T @ np.linalg.inv(H @ Pp @ H.T + Rm)
        IKH = np.eye(6) - K @ H
        P = IKH @ Pp @ IKH.T + K @ Rm @ K.T
        np.testing.assert_allclose(np.linalg.inv(J[t]), P, rtol=1e-9, atol=1e-12 * np.abs(P).max())


def test_recursion_equals_batch_information_inverse():
    F, Q, J0, path, muav, delta = _case(T=8)
    J = pcrb_trajectory(SC, muav, delta, path[:, :3])
    Qi = np.linalg.inv(Q)
    for T in range(1, len(path)):
        L = np.zeros((6 * (T + 1), 6 * (T + 1)))
        L[:6, :6] += J0
        for t in range(1, T + 1):
            A = np.zeros((6, 6 * (T + 1)))                       # w_t = zeta_t - F zeta_{t-1}
            A[:, 6 * (t - 1):6 * t] = -F
            A[:, 6 * t:6 * (t + 1)] = np.eye(6)
            L += A.T @ Qi @ A
            H, Rm = _measurement_rows(muav[t], path[t, :3], delta[t])
            L[6 * t:6 * (t + 1), 6 * t:6 * (t + 1)] += H.T @ np.linalg.inv(Rm) @ H
        marginal = np.linalg.inv(L)[-6:, -6:]
        np.testing.assert_allclose(np.linalg.inv(J[T]), marginal, rtol=1e-9, atol=1e-12 * np.abs(marginal).max())


def test_fims_are_symmetric_positive_definite():
    sc = Scenario()                                                  # default: singular Q (no vertical noise)
    _, _, _, path, muav, delta = _case()
    J = pcrb_trajectory(sc, muav, delta, path[:, :3])
    for j in J:
        np.testing.assert_allclose(j, j.T, rtol=0, atol=1e-10 * np.abs(j).max())
        assert np.linalg.eigvalsh((j + j.T) / 2).min() > 0


def test_stone_soup_pcrb_metric_agrees():
    """Stone Soup's PCRBMetric (static sensors, constant measurement covariance) gives our bound.

    Stone Soup has no range-only model, so its elevation-bearing-range model is used with angle
    variances so large that they carry no information.  We pick delta_n[t] so that our radar
    equation gives the same constant range variance."""
    # stonesoup is in the test extra: missing, this fails (an ImportError), it does not skip
    from stonesoup.metricgenerator.pcrbmetric import PCRBMetric
    from stonesoup.models.measurement.nonlinear import CartesianToElevationBearingRange
    from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, ConstantVelocity
    from stonesoup.types.array import StateVector, StateVectors
    from stonesoup.types.groundtruth import GroundTruthPath, GroundTruthState
    from stonesoup.types.state import GaussianState

    T, var_r = 10, 20.0
    F, Q, J0 = model.dynamics(SC)
    path = np.empty((T + 1, 6))
    path[0] = SC.target_initial_state
    for t in range(1, T + 1):
        path[t] = F @ path[t - 1]
    sensors = SC.muav_initial
    d2 = np.sum((sensors[None] - path[:, None, :3]) ** 2, axis=-1)           # (T+1, N)
    delta = SC.radio.kappa_s * d2 ** 2 / (SC.radio.p_tx * var_r)              # sigma^2 = var_r exactly
    assert np.all(delta[1:] < 1)
    ours = pcrb_trajectory(SC, np.repeat(sensors[None], T + 1, axis=0), delta, path[:, :3])

    perm = [0, 3, 1, 4, 2, 5]                                                 # ours -> interleaved
    t0 = datetime.datetime(2026, 1, 1)
    truth = GroundTruthPath([GroundTruthState(path[t, perm].reshape(-1, 1), timestamp=t0 + datetime.timedelta(
        seconds=t * SC.tau)) for t in range(T + 1)])
    cv = ConstantVelocity(SC.target.sigma_q ** 2)
    transition = CombinedLinearGaussianTransitionModel([cv, cv, cv])
    prior = GaussianState(path[0, perm].reshape(-1, 1), np.linalg.inv(J0)[np.ix_(perm, perm)], timestamp=t0)
    class RangeModel(CartesianToElevationBearingRange):
        # PCRBMetric hands each sensor location over as a flat (3,) slice; the model wants a column
        def __setattr__(self, name, value):
            if name == "translation_offset":
                value = StateVector(np.reshape(np.asarray(value, float), (-1, 1)))
            super().__setattr__(name, value)

    meas = RangeModel(ndim_state=6, mapping=(0, 2, 4),
                                            noise_covar=np.diag([1e16, 1e16, var_r]))
    out = PCRBMetric._compute_pcrb_single(prior, transition, meas, truth, StateVectors(sensors.T), 1.0,
                                          (0, 2, 4), (1, 3, 5))
    back = np.argsort(perm)
    for t in range(1, T + 1):
        theirs = out["inverse_j"][t][np.ix_(back, back)]
        # Stone Soup differentiates the measurement model by finite differences: ~1e-6 relative noise
        np.testing.assert_allclose(np.linalg.inv(ours[t]), theirs, rtol=1e-5, atol=1e-6 * np.abs(theirs).max())
        assert model.position_bound(ours[t]) == pytest.approx(out["position_RMSE"][t], rel=1e-6)
