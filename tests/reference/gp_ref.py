"""Slow, obvious numpy references for the GP code: loops for kernels, dense solves for regression.

Written from Rasmussen & Williams (2006), eq. 2.25-2.30 and 5.8, independently of gpdm_jax.
"""

from __future__ import annotations

import numpy as np


def rbf_ref(X: np.ndarray, X2: np.ndarray, lengthscale: float, variance: float) -> np.ndarray:
    """Double loop: variance * exp(-|x - x'|^2 / (2 lengthscale^2))."""
    K = np.empty((X.shape[0], X2.shape[0]))
    for i in range(X.shape[0]):
        for j in range(X2.shape[0]):
            r2 = float(np.sum((X[i] - X2[j]) ** 2))
            K[i, j] = variance * np.exp(-0.5 * r2 / lengthscale**2)
    return K


def linear_ref(X: np.ndarray, X2: np.ndarray, variance: float) -> np.ndarray:
    K = np.empty((X.shape[0], X2.shape[0]))
    for i in range(X.shape[0]):
        for j in range(X2.shape[0]):
            K[i, j] = variance * float(np.dot(X[i], X2[j]))
    return K


def gp_predict_ref(
    K: np.ndarray, Ks: np.ndarray, kss: np.ndarray, Y: np.ndarray, y_mean: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form GP posterior with dense solves.

    K (n, n) training covariance (noise included), Ks (m, n) test-train covariance, kss (m,)
    prior variance at the test points (noise excluded). Returns mean (m, p) and var (m,).
    """
    A = np.linalg.solve(K, Y - y_mean)
    mean = Ks @ A + y_mean
    var = kss - np.einsum("mn,nm->m", Ks, np.linalg.solve(K, Ks.T))
    return mean, var


def nlml_ref(K: np.ndarray, Y: np.ndarray) -> float:
    """-log N(Y | 0, K) summed over the columns of Y (dense slogdet and solve)."""
    n, p = Y.shape
    sign, logdet = np.linalg.slogdet(K)
    assert sign > 0
    quad = float(np.sum(Y * np.linalg.solve(K, Y)))
    return 0.5 * p * logdet + 0.5 * quad + 0.5 * n * p * np.log(2.0 * np.pi)
