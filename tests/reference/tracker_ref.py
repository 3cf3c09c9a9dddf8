"""Slow, obvious references for the tracker: loops in float64, written independently of the code.

- :func:`ref_inverse_cdf`: walk the cumulative sum for every uniform.
- :func:`kalman_filter`: the exact posterior of a linear-Gaussian state-space model (predict, then
  update, like the particle filter's propagate-then-weight step), with the exact log-likelihood.
- :func:`ref_rms_angle`, :func:`ref_geodesic_deg`, :func:`ref_mpjpe_mm`: the metrics as loops,
  the geodesic through ``arccos`` of the trace (the code uses ``atan2``).
- :func:`axis_angle_matrix`: Rodrigues' formula.
"""

from __future__ import annotations

import math

import numpy as np


def ref_inverse_cdf(uniforms, weights) -> np.ndarray:
    """For each u: the first i with ``u * total < W_0 + ... + W_i`` (last positive if none)."""
    w = [float(x) for x in np.asarray(weights, dtype=np.float64)]
    total = sum(w)
    last_positive = max(i for i, x in enumerate(w) if x > 0)
    out = []
    for u in np.asarray(uniforms, dtype=np.float64):
        s = float(u) * total
        acc = 0.0
        chosen = last_positive
        for i, x in enumerate(w):
            acc += x
            if s < acc:
                chosen = i
                break
        out.append(chosen)
    return np.array(out, dtype=np.int64)


def kalman_filter(A, Q, H, R, m0, P0, ys):
    """Exact filtering for ``x_t = A x_{t-1} + N(0, Q)``, ``y_t = H x_t + N(0, R)``.

    ``(m0, P0)`` is the belief before the first frame; frame t predicts then updates.

    Returns
    -------
    means : (T, d), covs : (T, d, d), log_likelihood : float (``log p(y_1..y_T)``)
    """
    A, Q, H, R = (np.asarray(a, dtype=np.float64) for a in (A, Q, H, R))
    m = np.asarray(m0, dtype=np.float64).copy()
    P = np.asarray(P0, dtype=np.float64).copy()
    means, covs, loglik = [], [], 0.0
    for y in np.asarray(ys, dtype=np.float64):
        m = A @ m
        P = A @ P @ A.T + Q
        S = H @ P @ H.T + R
        r = y - H @ m
        loglik += -0.5 * (r @ np.linalg.solve(S, r) + np.log(np.linalg.det(S))
                          + len(r) * math.log(2 * math.pi))
        K = P @ H.T @ np.linalg.inv(S)
        m = m + K @ r
        P = (np.eye(len(m)) - K @ H) @ P
        means.append(m.copy())
        covs.append(P.copy())
    return np.array(means), np.array(covs), loglik


def ref_rms_angle(est_rad, true_rad):
    """Per-frame RMS over channels (degrees, wrapped), and its mean over frames."""
    per_frame = []
    for e_row, t_row in zip(est_rad, true_rad, strict=True):
        sq = 0.0
        for e, t in zip(e_row, t_row, strict=True):
            d = math.degrees(float(e) - float(t))
            while d >= 180.0:
                d -= 360.0
            while d < -180.0:
                d += 360.0
            sq += d * d
        per_frame.append(math.sqrt(sq / len(e_row)))
    return float(np.mean(per_frame)), np.array(per_frame)


def ref_geodesic_deg(R_est, R_true) -> np.ndarray:
    """(n_frames, n_joints) angle of ``R_est^T R_true`` via ``arccos((trace - 1) / 2)``."""
    n_frames, n_joints = np.shape(R_est)[:2]
    out = np.zeros((n_frames, n_joints))
    for f in range(n_frames):
        for j in range(n_joints):
            M = np.asarray(R_est[f][j]).T @ np.asarray(R_true[f][j])
            c = (M[0, 0] + M[1, 1] + M[2, 2] - 1.0) / 2.0
            out[f, j] = math.degrees(math.acos(min(1.0, max(-1.0, c))))
    return out


def ref_mpjpe_mm(est_m, true_m, root: int = 0) -> np.ndarray:
    """(n_frames, n_joints) distance in mm after subtracting each pose's root joint."""
    n_frames, n_joints = np.shape(est_m)[:2]
    out = np.zeros((n_frames, n_joints))
    for f in range(n_frames):
        for j in range(n_joints):
            e = np.asarray(est_m[f][j]) - np.asarray(est_m[f][root])
            t = np.asarray(true_m[f][j]) - np.asarray(true_m[f][root])
            out[f, j] = 1000.0 * math.sqrt(sum((a - b) ** 2 for a, b in zip(e, t, strict=True)))
    return out


def axis_angle_matrix(axis, angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * K @ K
