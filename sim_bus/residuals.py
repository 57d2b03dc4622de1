"""The boards' residuals that wander: a calibration's leftover gyro bias and hard iron as
random walks from their constant parts (MODEL.md: "slowly wandering, the bias instability")."""

from __future__ import annotations

import numpy as np

WALK_STEP_S = 0.05  # the walk's grid; between its points it is interpolated linearly


class RandomWalk:
    """b(t) = b0 + σ W(t), W a 3-axis Wiener process, on a grid of WALK_STEP_S from t = 0.

    The walk is drawn on a fixed grid, not at the times asked, so the boards' readings and the
    truth file's rows see one walk whatever their rates (and a run with or without a truth
    file draws the same). Times asked must not go back before the earliest of the previous
    call: the grid behind it is dropped as the run goes on. σ = 0 draws nothing.
    """

    def __init__(self, b0: np.ndarray, sigma_per_sqrt_s: float, rng: np.random.Generator) -> None:
        self.b0 = np.asarray(b0, dtype=float)
        self.sigma = float(sigma_per_sqrt_s)
        self.rng = rng
        self._first = 0  # grid index of _grid[0]
        self._grid = self.b0[None, :].copy()

    @property
    def moving(self) -> bool:
        return self.sigma > 0.0

    def at(self, times_s: np.ndarray) -> np.ndarray:
        """b at each time (n×3)."""
        t = np.asarray(times_s, dtype=float)
        if not self.moving or not len(t):
            return np.broadcast_to(self.b0, (len(t), 3)).copy()
        k = t / WALK_STEP_S
        lo = np.floor(k).astype(np.int64)
        self._extend(int(lo.max()) + 2)
        start = int(lo.min())
        if start > self._first:  # drop the grid behind
            self._grid = self._grid[start - self._first :]
            self._first = start
        i = lo - self._first
        f = (k - lo)[:, None]
        return self._grid[i] * (1.0 - f) + self._grid[i + 1] * f

    def _extend(self, points: int) -> None:
        more = self._first + len(self._grid)
        if points <= more:
            return
        steps = self.sigma * np.sqrt(WALK_STEP_S) * self.rng.standard_normal((points - more, 3))
        self._grid = np.vstack((self._grid, self._grid[-1] + np.cumsum(steps, axis=0)))
