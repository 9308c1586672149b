"""Extended Kalman filter on the MUAVs' radar range measurements.

State zeta = [position; velocity] (positions first, as everywhere).  The measurement of MUAV n is
z_n = ||q_n - xi|| + noise, so its Jacobian with respect to the target state is
[(xi - q_n)^T / d_n, 0].  The paper's eq. jacobian writes (q_n - xi)^T / d_n: the sign does not
matter for the FIM (an outer product) but it does for the filter update, so the filter uses the
true derivative.  The filter does not know the true range; its noise variance uses the predicted
range ||q_n - xi_hat|| in eq. range_crb.
"""

from __future__ import annotations

import numpy as np

from ocp import model
from ocp.scenario import Radio


class RangeEKF:
    """EKF with a near-constant-velocity motion model and range-only measurements.

    Parameters
    ----------
    mean : ndarray (6,)
        Initial estimate zeta_hat[0].
    cov : ndarray (6, 6)
        Initial covariance, J0^{-1}.
    """

    def __init__(self, mean: np.ndarray, cov: np.ndarray):
        self.mean = np.array(mean, dtype=float)
        self.cov = np.array(cov, dtype=float)

    def predict(self, f: np.ndarray, q: np.ndarray) -> None:
        """zeta_hat <- F zeta_hat; P <- F P F^T + Q."""
        self.mean = f @ self.mean
        self.cov = f @ self.cov @ f.T + q

    @property
    def information(self) -> np.ndarray:
        """The current information matrix P^{-1} (after `predict`, the prediction FIM J_p[t])."""
        return np.linalg.inv(self.cov)

    def update(self, ranges: np.ndarray, positions: np.ndarray, deltas: np.ndarray, radio: Radio) -> None:
        """Joseph-form update with the ranges of every MUAV that sensed (delta_n > 0).

        Parameters
        ----------
        ranges : ndarray (N,)
            Measured ranges z_n, m (ignored where delta_n <= 0).
        positions : ndarray (N, 3)
            MUAV positions q_n[t], m.
        deltas : ndarray (N,)
            Sensing time splits; a MUAV with delta_n <= 0 took no measurement.
        radio : Radio
        """
        use = np.asarray(deltas) > 0
        if not np.any(use):
            return
        q = np.asarray(positions)[use]
        diff = self.mean[:3] - q                                  # (k, 3): xi_hat - q_n
        d_hat = np.linalg.norm(diff, axis=1)
        H = np.zeros((len(q), 6))
        H[:, :3] = diff / d_hat[:, None]
        R = np.diag(model.range_variance(d_hat ** 2, np.minimum(np.asarray(deltas)[use], 1.0), radio))
        S = H @ self.cov @ H.T + R
        K = np.linalg.solve(S, H @ self.cov).T                    # P H^T S^{-1} (S symmetric)
        self.mean = self.mean + K @ (np.asarray(ranges)[use] - d_hat)
        IKH = np.eye(6) - K @ H
        self.cov = IKH @ self.cov @ IKH.T + K @ R @ K.T
