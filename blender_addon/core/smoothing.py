"""Smoothing of per-frame signals, shared by the post-processing and the trainer."""
from __future__ import annotations

import numpy as np


def gaussian_smooth(values: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge reflection (no phase shift)."""
    radius = min(int(np.ceil(3 * sigma_frames)), len(values) - 1) if sigma_frames > 0 else 0
    if radius < 1:
        return values
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    kernel /= kernel.sum()
    padded = np.concatenate([values[radius:0:-1], values, values[-2:-radius - 2:-1]], axis=0)
    out = np.zeros_like(values, dtype=np.float64)
    for k, w in enumerate(kernel):
        out += w * padded[k:k + len(values)]
    return out
