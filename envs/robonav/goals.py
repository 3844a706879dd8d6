"""The ROBOTIS goal rules (`respawnGoal.py::getPosition`), vectorised over envs."""

from __future__ import annotations

import numpy as np

from envs.robonav.constants import STAGE4_GOALS


def _grid_goal_points() -> np.ndarray:
    """Stage 1-3 goal grid minus the 0.4 m boxes around (+-0.6, +-0.6) and (0, 0).

    Done in integer tenths so the `<= 0.4` boundary is exact, as in respawnGoal.py.
    """
    g = np.arange(-12, 13)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    keep = np.ones(gx.shape, dtype=bool)
    for ox, oy in ((6, 6), (6, -6), (-6, 6), (-6, -6), (0, 0)):
        keep &= ~((np.abs(gx - ox) <= 4) & (np.abs(gy - oy) <= 4))
    return np.stack([gx[keep], gy[keep]], axis=1) / 10.0


GRID_GOALS = _grid_goal_points()


def sample_goals(
    stage: int, last: np.ndarray, last_index: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """New goals (M, 2) and their list index (stage 4; -1 otherwise) by the ROBOTIS rules.

    Stages 1-3: uniform over the grid points that are not in an obstacle box and not within
    1 m in both x and y of the last goal (`last`, (M, 2)); that is exactly what the original
    rejection loop samples. Stage 4: a list index different from the last one.
    """
    m = last.shape[0]
    if stage == 4:
        # Uniform over the indices != last: draw from the other 12 and skip over `last`.
        n = len(STAGE4_GOALS)
        has_last = last_index >= 0
        idx = rng.integers(0, n - 1, m) if has_last.all() else rng.integers(0, n, m)
        if has_last.any():
            if not has_last.all():
                idx = np.where(has_last, rng.integers(0, n - 1, m), idx)
            idx = idx + (has_last & (idx >= last_index))
        return STAGE4_GOALS[idx].astype(np.float64), idx
    points = GRID_GOALS
    near = (np.abs(points[None, :, 0] - last[:, None, 0]) < 1 - 1e-9) & (
        np.abs(points[None, :, 1] - last[:, None, 1]) < 1 - 1e-9
    )
    valid = ~near
    valid[~valid.any(axis=1)] = True
    cum = np.cumsum(valid, axis=1)
    r = rng.random(m) * cum[:, -1]
    idx = (cum > r[:, None]).argmax(axis=1)
    return points[idx].astype(np.float64), np.full(m, -1)
