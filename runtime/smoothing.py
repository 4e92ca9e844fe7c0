"""A smoothed action label with hysteresis, so the reported label does not flicker
between two close classes from one update to the next."""
from __future__ import annotations

import numpy as np


class ActionSmoother:
    """Exponential moving average of the action distribution, and a label that changes
    only when another class leads the current one by `margin` in the smoothed
    distribution.

    alpha: weight of the newest update (1 = no smoothing); margin: probability lead
    needed to switch (0 = plain argmax of the average).
    """

    def __init__(self, num_actions: int, alpha: float = 0.5, margin: float = 0.1):
        if not 0.0 < alpha <= 1.0:
            raise ValueError("alpha must be in (0, 1]")
        if margin < 0.0:
            raise ValueError("margin must be >= 0")
        self.alpha, self.margin = alpha, margin
        self.smoothed = np.zeros(num_actions, dtype=np.float64)
        self.label: int | None = None

    def update(self, prob: np.ndarray) -> tuple[int, float, bool]:
        """prob (A,) -> (label index, its smoothed probability, whether the label changed)."""
        if self.label is None:
            self.smoothed[:] = prob
            self.label = int(np.argmax(prob))
            return self.label, float(self.smoothed[self.label]), True
        self.smoothed *= 1.0 - self.alpha
        self.smoothed += self.alpha * prob
        best = int(np.argmax(self.smoothed))
        changed = bool(best != self.label and self.smoothed[best] - self.smoothed[self.label] > self.margin)
        if changed:
            self.label = best
        return self.label, float(self.smoothed[self.label]), changed

    def reset(self) -> None:
        self.smoothed[:] = 0.0
        self.label = None
