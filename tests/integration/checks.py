"""Checks on the estimates the integration tests receive."""

from __future__ import annotations

import numpy as np

from pidrone.interfaces import state_t


def state_arrays(msg: state_t) -> tuple[np.ndarray, np.ndarray]:
    """(mean, covariance) of a state_t as arrays."""
    return np.asarray(msg.mean, dtype=float), np.asarray(msg.covariance, dtype=float)


def is_finite_state(msg: state_t) -> bool:
    mean, cov = state_arrays(msg)
    return bool(np.all(np.isfinite(mean)) and np.all(np.isfinite(cov)))


def assert_sane_state(msg: state_t, n: int) -> None:
    """Finite mean and covariance of dimension ``n``; covariance symmetric PSD."""
    mean, cov = state_arrays(msg)
    assert msg.n == n and mean.shape == (n,) and cov.shape == (n, n), (msg.n, mean, cov)
    assert is_finite_state(msg), (mean, cov)
    assert np.allclose(cov, cov.T, rtol=0.0, atol=1e-12), cov
    scale = max(1.0, float(np.max(np.abs(cov))))
    assert float(np.min(np.linalg.eigvalsh(cov))) >= -1e-12 * scale, cov
