"""Synthetic training data: a low-dimensional dynamical system through a random nonlinear map.

For tests, the benchmark and the training notebook when no capture is at hand. A periodic latent
path (a limit cycle with a second harmonic, like a gait) is mapped to D "descriptor" features by
``tanh(z A + b) B`` plus Gaussian noise, and to ``n_channels`` joint angles by another smooth map;
a few angle channels sit near +-pi so that they wrap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SyntheticData", "simulate"]


@dataclass(frozen=True, slots=True)
class SyntheticData:
    """Simulated sequences.

    Attributes
    ----------
    descriptors : list of (n_frames, n_features) float64
    poses : list of (n_frames, n_channels) float64 radians in (-pi, pi]
    latents : list of (n_frames, 3) float64
        The true latent state (cos, sin, second harmonic of the phase).
    """

    descriptors: list[np.ndarray]
    poses: list[np.ndarray]
    latents: list[np.ndarray]


def simulate(
    rng: np.random.Generator,
    *,
    n_sequences: int = 2,
    n_frames: int = 60,
    n_features: int = 30,
    n_channels: int = 40,
    period: float = 25.0,
    noise: float = 0.05,
    n_hidden: int = 20,
) -> SyntheticData:
    """Simulate ``n_sequences`` sequences of ``n_frames`` frames (random phase and speed each).

    Parameters
    ----------
    rng : numpy Generator
    period : float
        Frames per cycle of the latent path (each sequence's speed varies by +-10%).
    noise : float
        Standard deviation of the descriptor noise (features have unit scale).
    """
    A = rng.standard_normal((3, n_hidden))
    b = rng.standard_normal(n_hidden)
    B = rng.standard_normal((n_hidden, n_features)) / np.sqrt(n_hidden)
    P = 0.6 * rng.standard_normal((3, n_channels))
    offsets = rng.uniform(-1.0, 1.0, n_channels)
    offsets[: max(1, n_channels // 10)] = np.pi - 0.05  # these channels wrap around +-pi
    descriptors, poses, latents = [], [], []
    for _ in range(n_sequences):
        phase = rng.uniform(0.0, 2.0 * np.pi)
        speed = 2.0 * np.pi / period * rng.uniform(0.9, 1.1)
        t = phase + speed * np.arange(n_frames)
        z = np.stack([np.cos(t), np.sin(t), 0.5 * np.cos(2.0 * t)], axis=1)
        Y = np.tanh(z @ A + b) @ B
        Y = Y + noise * rng.standard_normal(Y.shape)
        angles = np.angle(np.exp(1j * (offsets + 0.3 * np.tanh(z @ P))))
        descriptors.append(Y)
        poses.append(angles)
        latents.append(z)
    return SyntheticData(descriptors=descriptors, poses=poses, latents=latents)
