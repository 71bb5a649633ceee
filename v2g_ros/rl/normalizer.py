"""Running mean / variance of observations (Chan et al. parallel update), saved in checkpoints.

Inputs to every network are normalised, (x - mean) / sqrt(var + eps) clipped to +-clip, with the
statistics of all observations seen so far in training; at inference they are frozen. MACPO's
reward critic also uses one for its regression targets (value_normalization, macpo.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RunningNormalizer:
    mean: np.ndarray
    var: np.ndarray
    count: float
    clip: float = 10.0
    eps: float = 1e-8

    @classmethod
    def zeros(cls, shape: tuple[int, ...], clip: float = 10.0) -> "RunningNormalizer":
        # no data yet: the identity transform until the first update replaces these statistics
        return cls(np.zeros(shape), np.ones(shape), 0.0, clip)

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch whose trailing axes have the normaliser's shape."""
        flat = np.asarray(batch, dtype=np.float64).reshape((-1,) + self.mean.shape)
        batch_mean = flat.mean(axis=0)
        batch_var = flat.var(axis=0)
        batch_count = flat.shape[0]
        if self.count == 0:
            self.mean, self.var, self.count = batch_mean, batch_var, float(batch_count)
            return
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / total
        self.var = m2 / total
        self.count = total

    def normalize(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.eps)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        """The inverse of normalize (without its clip): z sqrt(var + eps) + mean, float64."""
        return np.asarray(z, dtype=np.float64) * np.sqrt(self.var + self.eps) + self.mean

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": float(self.count), "clip": self.clip}

    @classmethod
    def from_state_dict(cls, state: dict) -> "RunningNormalizer":
        return cls(np.asarray(state["mean"], dtype=np.float64), np.asarray(state["var"], dtype=np.float64),
                   float(state["count"]), float(state["clip"]))
