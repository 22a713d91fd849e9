"""Running mean and variance of a stream of scalars (reward standardization)."""

from __future__ import annotations

import numpy as np


class RunningMeanStd:
    """Running mean and variance of a stream of scalars (the parallel update of
    EPyMARL's ``components.standarize_stream.RunningMeanStd``: count starts at
    1e-4, mean 0, variance 1)."""

    def __init__(self, mean: float = 0.0, var: float = 1.0, count: float = 1e-4):
        self.mean, self.var, self.count = float(mean), float(var), float(count)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            return
        batch_mean, batch_var, batch_count = x.mean(), x.var(), x.size
        delta = batch_mean - self.mean
        total = self.count + batch_count
        m2 = (
            self.var * self.count
            + batch_var * batch_count
            + delta**2 * self.count * batch_count / total
        )
        self.mean = float(self.mean + delta * batch_count / total)
        self.var = float(m2 / total)
        self.count = float(total)

    def standardize(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / np.sqrt(max(self.var, 1e-8))

    def get_state(self) -> list[float]:
        return [self.mean, self.var, self.count]
