"""Fit the calibrated confidence: an L2-regularized logistic regression (numpy + scipy).

Features are standardized first, so one penalty suits them all and the weights compare.
Held-out measures come from two folds: each half is predicted by a model fitted on the
other, which is what the threshold for the target precision is chosen on (a model's own
training answers would promise more precision than it gives).
"""

from dataclasses import dataclass

import numpy as np

L2 = 1.0  # penalty on the standardized weights (not on the intercept)


@dataclass(frozen=True)
class Logistic:
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = ((x - self.mean) / self.scale) @ self.coef + self.intercept
        p: np.ndarray = 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
        return p


def fit(x: np.ndarray, y: np.ndarray, l2: float = L2) -> Logistic:
    """Logistic regression of ``y`` (0/1) on the rows of ``x``."""
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-9] = 1.0  # a constant feature: weight stays ~0
    xs = (x - mean) / scale
    d = xs.shape[1]

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = xs @ w[:d] + w[d]
        p = 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
        # log(1 + e^z) - y z, stably
        value = float(np.sum(np.logaddexp(0.0, z) - y * z) + 0.5 * l2 * w[:d] @ w[:d])
        g = p - y
        grad = np.append(xs.T @ g + l2 * w[:d], g.sum())
        return value, grad

    start = np.zeros(d + 1)
    rate = float(np.clip(y.mean(), 1e-3, 1 - 1e-3))
    start[d] = np.log(rate / (1 - rate))
    from scipy.optimize import minimize  # imported here: only calibrate fits

    found = minimize(loss, start, jac=True, method="L-BFGS-B")
    return Logistic(mean, scale, found.x[:d], float(found.x[d]))


def held_out(x: np.ndarray, y: np.ndarray, seed: int, l2: float = L2) -> np.ndarray:
    """Each row's probability from a model fitted on the other half (two folds)."""
    order = np.random.default_rng(seed).permutation(len(y))
    halves = [order[: len(y) // 2], order[len(y) // 2 :]]
    out = np.zeros(len(y))
    for i, part in enumerate(halves):
        other = halves[1 - i]
        out[part] = fit(x[other], y[other], l2).predict(x[part])
    return out
