"""The range EKF (`rhao.ekf.RangeEKF`) against the Kalman update written here in information form, and a
one-MUAV update on a line worked by hand."""

import numpy as np
import pytest

from ocp import Scenario, model
from rhao.ekf import RangeEKF

SC = Scenario()
RADIO = SC.radio
F, Q, J0 = model.dynamics(SC)


def _variance(d, delta):
    """eq. range_crb written out: sigma^2 = kappa_s d^4 / (delta P_tx)."""
    return RADIO.kappa_s * d ** 4 / (delta * RADIO.p_tx)


def _information_update(mean, cov, ranges, positions, deltas):
    """The EKF update in information form, P+ = (P^-1 + H^T R^-1 H)^-1, K = P+ H^T R^-1, over the MUAVs with
    delta > 0 (delta above 1 counts as 1); H_n = [(xi_hat - q_n)^T / d_n, 0], d_n = ||xi_hat - q_n||."""
    rows, var, innov = [], [], []
    for z, q, delta in zip(ranges, positions, deltas, strict=True):
        if delta <= 0:
            continue
        diff = mean[:3] - q
        d = np.sqrt(diff @ diff)
        rows.append(np.concatenate([diff / d, np.zeros(3)]))
        var.append(_variance(d, min(delta, 1.0)))
        innov.append(z - d)
    if not rows:
        return mean, cov
    H, R_inv = np.array(rows), np.diag(1 / np.array(var))
    post = np.linalg.inv(np.linalg.inv(cov) + H.T @ R_inv @ H)
    return mean + post @ H.T @ R_inv @ np.array(innov), post


def _random_state(rng):
    A = rng.standard_normal((6, 6))
    cov = A @ A.T + np.diag(rng.uniform(0.5, 20, 6))
    mean = np.concatenate([rng.uniform(0, 600, 2), [rng.uniform(20, 80)], rng.uniform(-5, 5, 3)])
    return mean, cov


def test_predict_is_f_mean_and_f_p_ft_plus_q():
    rng = np.random.default_rng(0)
    mean, cov = _random_state(rng)
    ekf = RangeEKF(mean, cov)
    ekf.predict(F, Q)
    np.testing.assert_allclose(ekf.mean, np.concatenate([mean[:3] + SC.tau * mean[3:], mean[3:]]), rtol=1e-14)
    np.testing.assert_allclose(ekf.cov, F @ cov @ F.T + Q, rtol=1e-13)
    np.testing.assert_allclose(ekf.information @ ekf.cov, np.eye(6), atol=1e-9)
    # the filter copies its inputs: the caller's arrays are not changed
    assert np.array_equal(mean, _random_state(np.random.default_rng(0))[0])


@pytest.mark.parametrize("seed", range(12))
def test_update_matches_the_information_form(seed):
    rng = np.random.default_rng(seed)
    mean, cov = _random_state(rng)
    n = int(rng.integers(1, 5))
    positions = np.column_stack([mean[:2] + rng.uniform(-300, 300, (n, 2)), np.full(n, 100.0)])
    deltas = rng.choice([0.0, 0.2, 0.7, 1.0, 1.3], n)     # 0: no measurement; 1.3: clipped to 1
    ranges = np.linalg.norm(positions - mean[:3], axis=1) + rng.normal(0, 3, n)
    ekf = RangeEKF(mean, cov)
    ekf.update(ranges, positions, deltas, RADIO)
    want_mean, want_cov = _information_update(mean, cov, ranges, positions, deltas)
    np.testing.assert_allclose(ekf.mean, want_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ekf.cov, want_cov, rtol=1e-7, atol=1e-9 * np.abs(want_cov).max())
    np.testing.assert_allclose(ekf.cov, ekf.cov.T, atol=1e-12 * np.abs(want_cov).max())     # Joseph: symmetric


def test_one_muav_on_a_line_by_hand():
    """Target estimate at the origin, one MUAV at (200, 0, 0), delta = 0.5, P = diag(4, 9, 9, 1, 1, 1).
    H = (-1, 0, 0, 0, 0, 0), R = kappa 200^4 / (0.5 P_tx) = 16 m^2, so the gain on x is 4 / (4 + 16) = 0.2
    (on the position) and the measured range 210 m moves x_hat by -0.2 * 10 = -2 m; P_xx becomes 4*16/20."""
    mean, cov = np.zeros(6), np.diag([4.0, 9, 9, 1, 1, 1])
    ekf = RangeEKF(mean, cov)
    R = _variance(200.0, 0.5)
    assert R == pytest.approx(16.0)
    ekf.update(np.array([210.0]), np.array([[200.0, 0, 0]]), np.array([0.5]), RADIO)
    np.testing.assert_allclose(ekf.mean, [-2.0, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ekf.cov, np.diag([3.2, 9, 9, 1, 1, 1]), atol=1e-12)


def test_muavs_that_did_not_sense_are_ignored():
    rng = np.random.default_rng(3)
    mean, cov = _random_state(rng)
    positions = np.column_stack([mean[:2] + rng.uniform(-300, 300, (3, 2)), np.full(3, 100.0)])
    ranges = np.array([np.nan, 250.0, np.nan])                   # the simulator's NaN for no measurement
    ekf = RangeEKF(mean, cov)
    ekf.update(ranges, positions, np.array([0.0, 0.6, -1.0]), RADIO)
    want_mean, want_cov = _information_update(mean, cov, [250.0], positions[1:2], [0.6])
    np.testing.assert_allclose(ekf.mean, want_mean, rtol=1e-9)
    np.testing.assert_allclose(ekf.cov, want_cov, rtol=1e-7)
    none = RangeEKF(mean, cov)
    none.update(np.full(3, np.nan), positions, np.zeros(3), RADIO)
    np.testing.assert_array_equal(none.mean, mean)
    np.testing.assert_array_equal(none.cov, cov)
