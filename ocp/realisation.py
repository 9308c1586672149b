"""Seeded random realisations: the true target path and the noise every method must face.

Common random numbers: a realisation is a pure function of (scenario, seed, run).  Each source of
randomness has its own stream, spawned from ``SeedSequence([seed, run])``:

* ``target``  – process noise of the true target path;
* ``prior``   – the estimator's initial error (the EKF starts at zeta[0] + e0, e0 ~ N(0, J0^{-1}));
* ``range/n`` – standard-normal range-measurement draws of MUAV n, one stream per MUAV, so MUAV n
  sees the same draws whatever N is;
* ``policy``  – a method's own randomness (B4), never shared with the truth;
* ``replica`` – the perturbations of the initial estimate that make replicas (`Realisation.initial_estimate`).

The draws are made slot by slot, so a longer horizon extends a shorter one's realisation.

Replicas.  Some closed loops are chaotic: a change in the last bit of one number (another CPU's BLAS kernel, a
reordered sum) grows to metres within a horizon.  Replica k of a realisation is the same realisation with the
estimator's initial mean perturbed by a relative `REPLICA_PERTURBATION` (replica 0 is unperturbed).  The
perturbation is far below anything physical, so the spread across replicas measures how much of a method's
trajectory is chance, the part another CPU would draw differently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import model
from .scenario import Scenario

STREAMS = ("target", "prior", "range", "policy", "replica")
# replica k >= 1 multiplies each entry of the initial estimate by (1 + REPLICA_PERTURBATION g), g ~ N(0, 1)
REPLICA_PERTURBATION = 1e-12


def psd_sqrt(a: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive semi-definite matrix (unique, so draws do not depend on
    how the eigen-solver orders degenerate eigenvectors)."""
    w, v = np.linalg.eigh((a + a.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


@dataclass(frozen=True)
class Realisation:
    """One Monte-Carlo realisation.

    Attributes
    ----------
    seed, run : int
        The experiment seed and run index it was drawn from.
    target : ndarray, shape (T + 1, 6)
        True target state zeta[t] = [position (m); velocity (m/s)], slot 0 = the scenario's initial state.
    prior_error : ndarray, shape (6,)
        e0: the estimator starts at zeta[0] + e0.
    range_noise : ndarray, shape (T + 1, N)
        Standard-normal draws for the range measurement of MUAV n in slot t (row 0 unused, NaN).
    """
    seed: int
    run: int
    target: np.ndarray
    prior_error: np.ndarray
    range_noise: np.ndarray

    @property
    def horizon(self) -> int:
        return self.target.shape[0] - 1

    @property
    def target_positions(self) -> np.ndarray:
        """True target positions xi[t], shape (T + 1, 3), m."""
        return self.target[:, :3]

    def initial_estimate(self, replica: int = 0) -> np.ndarray:
        """The EKF's initial mean zeta[0] + e0 of replica `replica` (shape (6,)).

        Replica 0 is unperturbed; replica k >= 1 multiplies each entry by (1 + REPLICA_PERTURBATION g_i), g drawn
        from the k-th child of the realisation's ``replica`` stream (the same for every method, so replicas are
        common random numbers too).
        """
        mean = self.target[0] + self.prior_error
        if replica == 0:
            return mean
        if not (isinstance(replica, int | np.integer) and replica > 0):
            raise ValueError(f"replica = {replica!r}: allowed a whole number >= 0")
        parent = _streams(self.seed, self.run)["replica"]
        child = np.random.SeedSequence(parent.entropy, spawn_key=(*parent.spawn_key, int(replica)))
        return mean * (1 + REPLICA_PERTURBATION * np.random.default_rng(child).standard_normal(6))

    def policy_rng(self) -> np.random.Generator:
        """A generator for a method's own randomness, independent of every truth stream."""
        return np.random.default_rng(_streams(self.seed, self.run)["policy"])


def _streams(seed: int, run: int) -> dict[str, np.random.SeedSequence]:
    return dict(zip(STREAMS, np.random.SeedSequence([seed, run]).spawn(len(STREAMS)), strict=True))


def draw_realisation(sc: Scenario, seed: int, run: int, horizon: int | None = None) -> Realisation:
    """Draw the realisation of (`seed`, `run`) for scenario `sc` over `horizon` slots (default sc.horizon)."""
    T = sc.horizon if horizon is None else int(horizon)
    F, Q, J0 = model.dynamics(sc)
    streams = _streams(seed, run)

    rng = np.random.default_rng(streams["target"])
    sq = psd_sqrt(Q)
    states = np.empty((T + 1, 6))
    states[0] = sc.target_initial_state
    for t in range(1, T + 1):
        states[t] = F @ states[t - 1] + sq @ rng.standard_normal(6)

    prior_error = psd_sqrt(np.linalg.inv(J0)) @ np.random.default_rng(streams["prior"]).standard_normal(6)

    noise = np.full((T + 1, sc.n), np.nan)
    for n, ss in enumerate(streams["range"].spawn(sc.n)):
        noise[1:, n] = np.random.default_rng(ss).standard_normal(T)
    return Realisation(seed=seed, run=run, target=states, prior_error=prior_error, range_noise=noise)
