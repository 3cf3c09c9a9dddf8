"""The pose latent space: PCA of joint angles in a representation that survives wrapping.

An angle near +-pi jumps by 2 pi between frames when it wraps, so PCA of raw angles would see a
huge, fake variance. Each angle theta is therefore represented by the point
``(cos theta, sin theta)`` on the unit circle: continuous, with no wrap, and the inverse is
``atan2(sin, cos)`` (defined for any reconstruction that is not exactly at the origin). The 40
channels become 80 features; PCA keeps the smallest number of components whose explained
variance reaches ``variance`` (95% by default; the seed kept 4 of a 54-D pose)::

    pca = PosePCA().fit(angles)            # angles (n_frames, 40) radians
    Z = pca.transform(angles)              # (n_frames, n_components_)
    angles_back = pca.inverse_transform(Z) # (n_frames, 40) radians in (-pi, pi]

A GP (:class:`gpdm_jax.gp.GPRegression`) maps the volume latent X to Z; see
:func:`gpdm_jax.model.fit_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PosePCA", "PosePCAState", "angles_to_features", "features_to_angles"]


def angles_to_features(angles: np.ndarray) -> np.ndarray:
    """``(n, c)`` radians -> ``(n, 2c)`` features ``[cos theta_1..c, sin theta_1..c]``."""
    return np.concatenate([np.cos(angles), np.sin(angles)], axis=-1)


def features_to_angles(features: np.ndarray) -> np.ndarray:
    """``(n, 2c)`` features -> ``(n, c)`` radians in (-pi, pi] (``atan2(sin, cos)``)."""
    c = features.shape[-1] // 2
    return np.arctan2(features[..., c:], features[..., :c])


@dataclass(frozen=True, slots=True)
class PosePCAState:
    """The fitted pose PCA as arrays (what the model file stores).

    Attributes
    ----------
    mean : (2c,) float64
        Mean feature vector.
    components : (k, 2c) float64
        Orthonormal principal directions, rows.
    explained_variance : (min(n, 2c),) float64
        Variance of every principal component (all of them, for the spectrum plot).
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray

    def __post_init__(self) -> None:
        if self.components.ndim != 2 or self.components.shape[1] != self.mean.shape[0]:
            raise ValueError(
                f"components must be (k, {self.mean.shape[0]}), got {self.components.shape}"
            )

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.mean.shape[0] // 2)


class PosePCA:
    """PCA of joint-angle vectors via their (cos, sin) features (scikit-learn contract).

    Parameters
    ----------
    variance : float
        Fraction of the feature variance to keep, in (0, 1]; the smallest number of components
        reaching it is kept.
    max_components : int or None
        Upper bound on the number of components.

    Attributes
    ----------
    state_ : PosePCAState
    n_components_ : int
    explained_variance_ : (min(n, 2c),) float64
    explained_variance_ratio_ : (min(n, 2c),) float64
    """

    def __init__(self, variance: float = 0.95, *, max_components: int | None = None) -> None:
        self.variance = variance
        self.max_components = max_components

    def fit(self, angles: Any) -> PosePCA:
        """Fit to ``angles (n_frames, n_channels)`` radians. Returns self."""
        if not 0.0 < self.variance <= 1.0:
            raise ValueError(f"variance must be in (0, 1], got {self.variance}")
        A = np.asarray(angles, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] < 2:
            raise ValueError(f"angles must be (n_frames >= 2, n_channels), got shape {A.shape}")
        if not np.all(np.isfinite(A)):
            raise ValueError("angles must be finite (found NaN or inf)")
        F = angles_to_features(A)
        mean = F.mean(axis=0)
        _, s, Vt = np.linalg.svd(F - mean, full_matrices=False)
        ev = s**2 / (F.shape[0] - 1)
        total = ev.sum()
        ratio = ev / total if total > 0 else np.zeros_like(ev)
        k = int(np.searchsorted(np.cumsum(ratio), self.variance - 1e-12) + 1) if total > 0 else 1
        k = min(k, ev.size)
        if self.max_components is not None:
            k = min(k, int(self.max_components))
        self.state_ = PosePCAState(mean=mean, components=Vt[:k].copy(), explained_variance=ev)
        self.n_components_ = k
        self.explained_variance_ = ev
        self.explained_variance_ratio_ = ratio
        return self

    @classmethod
    def from_state(cls, state: PosePCAState) -> PosePCA:
        """A fitted PosePCA from stored arrays (used by :meth:`gpdm_jax.model.Model.load`)."""
        obj = cls()
        ev = np.asarray(state.explained_variance)
        obj.state_ = state
        obj.n_components_ = state.n_components
        obj.explained_variance_ = ev
        obj.explained_variance_ratio_ = ev / ev.sum() if ev.sum() > 0 else np.zeros_like(ev)
        return obj

    def _state(self) -> PosePCAState:
        if not hasattr(self, "state_"):
            raise ValueError("this PosePCA is not fitted yet; call fit(angles) first")
        return self.state_

    def transform(self, angles: Any) -> np.ndarray:
        """``(n, c)`` radians -> ``(n, k)`` pose latent."""
        st = self._state()
        A = np.asarray(angles, dtype=np.float64)
        if A.ndim != 2 or A.shape[1] != st.n_channels:
            raise ValueError(f"angles must be (n, {st.n_channels}), got shape {A.shape}")
        return (angles_to_features(A) - st.mean) @ st.components.T

    def inverse_transform(self, Z: Any) -> np.ndarray:
        """``(n, k)`` pose latent -> ``(n, c)`` radians in (-pi, pi]."""
        st = self._state()
        Z = np.asarray(Z, dtype=np.float64)
        if Z.ndim != 2 or Z.shape[1] != st.n_components:
            raise ValueError(f"Z must be (n, {st.n_components}), got shape {Z.shape}")
        return features_to_angles(Z @ st.components + st.mean)
