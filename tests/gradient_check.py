"""The finite-difference check of Block 2's sensing gradient, shared by the tests that use it."""

import numpy as np
import pytest

from rhao.blocks import sensing_gradient, slot_rho


def assert_sensing_gradient_matches_fd(jp, q, xi, delta, sc, axes: int = 3, h: float = 1e-3) -> None:
    """`sensing_gradient` (the descent direction -d rho_t / dq at fixed delta) against central differences of
    `slot_rho` in each MUAV's first `axes` coordinates, to 1e-5 relative."""
    w = sensing_gradient(jp, q, xi, delta, sc)
    for n in range(q.shape[0]):
        for k in range(axes):
            up, dn = q.copy(), q.copy()
            up[n, k] += h
            dn[n, k] -= h
            fd = -(slot_rho(jp, up, xi, delta, sc) - slot_rho(jp, dn, xi, delta, sc)) / (2 * h)
            assert w[n, k] == pytest.approx(fd, rel=1e-5, abs=1e-9 * np.abs(w).max())
