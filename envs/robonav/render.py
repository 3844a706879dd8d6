"""Matplotlib (Agg, off-screen) drawing of one RoboNav env: arena, cylinders, rays, goal, trail."""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from envs.robonav.constants import GOAL_RADIUS


def draw_frame(core: Any, index: int = 0, size_px: int = 400) -> np.ndarray:
    """An RGB uint8 image (size_px, size_px, 3) of env `index` of a `RoboNavCore`.

    Reads only the core's public accessors (`static_map`, `obstacles`, `goal_of`, `pose`,
    `scan`, `beam_angles`, `trail`), so this module does not import the core.
    """

    fig = Figure(figsize=(4, 4), dpi=size_px / 4)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    smap = core.static_map()
    xmin, xmax, ymin, ymax = smap.bounds
    pad = 0.2
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, color="#f4f4f0", zorder=0))
    for x0, x1, y0, y1 in smap.boxes:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="#555555", zorder=1))
    for cx, cy, r in core.obstacles(index):
        ax.add_patch(Circle((cx, cy), r, color="#c0392b", zorder=2))
    gx, gy = core.goal_of(index)
    ax.add_patch(Circle((gx, gy), GOAL_RADIUS, color="#27ae60", alpha=0.5, zorder=2))
    x, y, yaw = core.pose(index)
    ang = yaw + core.beam_angles
    r = core.scan(index)
    hx, hy = x + r * np.cos(ang), y + r * np.sin(ang)
    segs = np.stack([np.full_like(hx, x), hx, np.full_like(hy, y), hy], axis=1)
    for x_a, x_b, y_a, y_b in segs:
        ax.plot([x_a, x_b], [y_a, y_b], color="#f39c12", lw=0.6, zorder=3)
    ax.scatter(hx, hy, s=4, color="#d35400", zorder=4)
    trail = core.trail(index)
    ax.plot(trail[:, 0], trail[:, 1], color="#2980b9", lw=1.2, zorder=3)
    ax.add_patch(Circle((x, y), 0.105, color="#2c3e50", zorder=5))
    ax.plot(
        [x, x + 0.15 * np.cos(yaw)], [y, y + 0.15 * np.sin(yaw)], color="white", lw=1.5, zorder=6
    )
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
