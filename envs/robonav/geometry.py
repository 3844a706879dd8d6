"""RoboNav arenas (walls as segments, obstacles as circles) and the vectorised LiDAR geometry.

Numbers come from the ROBOTIS ROS 1 worlds (`ROBOTIS-GIT/turtlebot3_simulations` 5172a8e,
`turtlebot3_gazebo/models/turtlebot3_square`, `turtlebot3_plaza`): stages 1-3 are a 4 m square
with free interior [-1.85, 1.85]^2, stage 4 the 5 m "plaza" maze with 8 inner 1 x 0.15 m walls.
Every wall is a box; its edges are the segments the LiDAR sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALL_THICKNESS = 0.15
_MISS_PENALTY = np.float32(1e9)  # added per metre of miss; any miss lands far beyond 3.5 m
INNER_WALL_LENGTH = 1.0

# Stage 4 inner walls (centre x, centre y, yaw), ROBOTIS turtlebot3_plaza/model.sdf.
STAGE4_INNER_WALLS: tuple[tuple[float, float, float], ...] = (
    (-1.937, -1.467, 0.0),
    (-0.22, -1.866, -np.pi / 2),
    (1.195, -1.002, np.pi / 2),
    (1.288, 1.93, -np.pi / 2),
    (1.91128, 0.4632, 0.0),
    (0.204, 0.215, -np.pi / 2),
    (-1.064, 1.548, 0.0),
    (-1.502, 0.092, -np.pi / 2),
)

STAGE2_CYLINDERS: tuple[tuple[float, float], ...] = (
    (0.6, 0.6),
    (-0.6, 0.6),
    (-0.6, -0.6),
    (0.6, -0.6),
)
STAGE2_RADIUS = 0.15
STAGE4_RADIUS = 0.12

# Stage 4 moving-cylinder waypoint loops (combination_obstacle_1/2), first point = spawn.
STAGE4_LOOPS: tuple[tuple[tuple[float, float], ...], ...] = (
    (
        (2, 2), (1.5, 0.8), (0.5, 1.5), (-0.3, 1.3), (-1, 0.8), (-2, 1.5), (-2.2, 0.8),
        (-1.8, -0.3), (-1.5, -1), (-0.6, -0.3), (0.5, -1.4), (1.1, -2), (2, -1), (1.2, 0),
        (0.5, 0.5), (2.2, 1.3), (2, 2),
    ),
    (
        (-2, -2), (-1.3, -2.1), (-0.4, -1.2), (-1, -0.6), (-0.2, -0.7), (1.1, -2), (2, -1),
        (1.2, 0), (0.5, 2), (-2.1, 1.8), (-0.5, 0.2), (-0.9, -2.1), (-2, -2),
    ),
)  # fmt: skip


@dataclass(frozen=True)
class StaticMap:
    """The part of a stage that never moves: what a map-based planner may know in advance.

    `segments` is (S, 2, 2) wall edges [[x0, y0], [x1, y1]]; `circles` is (C, 3) static
    cylinders [x, y, r]; `bounds` is the free interior (xmin, xmax, ymin, ymax);
    `boxes` is (B, 4) the wall rectangles [xmin, xmax, ymin, ymax] (for rasterising).
    """

    segments: np.ndarray
    circles: np.ndarray
    bounds: tuple[float, float, float, float]
    boxes: np.ndarray


def box_edges(box: np.ndarray) -> np.ndarray:
    """The 4 edges (4, 2, 2) of an axis-aligned rectangle [xmin, xmax, ymin, ymax]."""
    x0, x1, y0, y1 = box
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def wall_box(cx: float, cy: float, yaw: float, length: float = INNER_WALL_LENGTH) -> np.ndarray:
    """Axis-aligned rectangle of a wall box; every ROBOTIS wall has yaw 0 or +-pi/2."""
    along_x = abs(np.cos(yaw)) > 0.5
    hx, hy = (length / 2, WALL_THICKNESS / 2) if along_x else (WALL_THICKNESS / 2, length / 2)
    return np.array([cx - hx, cx + hx, cy - hy, cy + hy])


def arena_map(stage: int) -> StaticMap:
    """The static map of `stage` (1-4). Moving cylinders (stages 3, 4) are not part of it."""
    if stage not in (1, 2, 3, 4):
        raise ValueError(f"stage must be 1, 2, 3 or 4, got {stage!r}")
    half = 1.85 if stage < 4 else 2.35
    t = WALL_THICKNESS
    # Outer walls as boxes just outside the free interior.
    outer = np.array(
        [
            [-half - t, half + t, half, half + t],
            [-half - t, half + t, -half - t, -half],
            [half, half + t, -half - t, half + t],
            [-half - t, -half, -half - t, half + t],
        ]
    )
    # Only the inner faces of the outer walls are visible from inside.
    inner_faces = np.array(
        [
            [[-half, half], [half, half]],
            [[-half, -half], [half, -half]],
            [[half, -half], [half, half]],
            [[-half, -half], [-half, half]],
        ],
        dtype=float,
    )
    boxes = [outer]
    segments = [inner_faces]
    if stage == 4:
        inner = np.array([wall_box(*w) for w in STAGE4_INNER_WALLS])
        boxes.append(inner)
        segments.extend(box_edges(b) for b in inner)
    circles = np.zeros((0, 3))
    if stage == 2:
        circles = np.array([[x, y, STAGE2_RADIUS] for x, y in STAGE2_CYLINDERS])
    return StaticMap(
        segments=np.concatenate(segments, axis=0),
        circles=circles,
        bounds=(-half, half, -half, half),
        boxes=np.concatenate(boxes, axis=0),
    )


class SegmentCaster:
    """Ray casts and nearest distances against a fixed set of segments, precomputed once.

    Works in float32 on (num_envs, beams, segments) arrays: one numpy pass per step.
    """

    def __init__(self, segments: np.ndarray) -> None:
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
        self.ax = seg[:, 0, 0].astype(np.float32)
        self.ay = seg[:, 0, 1].astype(np.float32)
        self.ex = (seg[:, 1, 0] - seg[:, 0, 0]).astype(np.float32)
        self.ey = (seg[:, 1, 1] - seg[:, 0, 1]).astype(np.float32)
        self.inv_len2 = (1.0 / np.maximum(self.ex**2 + self.ey**2, 1e-12)).astype(np.float32)
        self.a_cross_e = self.ax * self.ey - self.ay * self.ex

    def cast(self, px: np.ndarray, py: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Distance along each ray (N, B) to the first segment hit (inf if none).

        Ray p + t d meets segment a + u e where t = (q x e)/(d x e), u = (q x d)/(d x e),
        q = a - p; a hit needs t > 0 and 0 <= u <= 1.
        """
        px32 = px.astype(np.float32)[:, None]
        py32 = py.astype(np.float32)[:, None]
        qx = self.ax - px32  # (N, S)
        qy = self.ay - py32
        t_num = (self.a_cross_e - (px32 * self.ey - py32 * self.ex))[:, None, :]  # (N, 1, S)
        dx3 = dx[:, :, None]
        dy3 = dy[:, :, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (dx3 * self.ey - dy3 * self.ex)  # (N, B, S)
            t = t_num * inv
            u = (qx[:, None, :] * dy3 - qy[:, None, :] * dx3) * inv
            u -= 0.5
            np.abs(u, out=u)
            hit = (u <= 0.5) & (t > 0)
        t[~hit] = np.inf
        return t.min(axis=2)

    def nearest(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Exact distance (N,) from each point to the nearest segment."""
        qx = px[:, None] - self.ax
        qy = py[:, None] - self.ay
        s = np.clip((qx * self.ex + qy * self.ey) * self.inv_len2, 0.0, 1.0)
        return np.sqrt((qx - s * self.ex) ** 2 + (qy - s * self.ey) ** 2).min(axis=1)


class BoxCaster:
    """Ray casts and nearest distances for a robot inside `interior` among axis-aligned boxes.

    Every ROBOTIS wall is an axis-aligned box, so the slab method replaces a test per edge:
    4x fewer array elements than `SegmentCaster` on the same walls, same answers.
    """

    def __init__(self, interior: tuple[float, float, float, float], boxes: np.ndarray) -> None:
        self.interior = np.asarray(interior, dtype=np.float32)
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        self.cx = ((b[:, 0] + b[:, 1]) / 2).astype(np.float32)
        self.cy = ((b[:, 2] + b[:, 3]) / 2).astype(np.float32)
        self.hx = ((b[:, 1] - b[:, 0]) / 2).astype(np.float32)
        self.hy = ((b[:, 3] - b[:, 2]) / 2).astype(np.float32)
        self._cx, self._cy = self.cx[:, None], self.cy[:, None]
        self._hx, self._hy = self.hx[:, None], self.hy[:, None]
        self._c64 = [a.astype(np.float64)[:, None] for a in (self.cx, self.cy, self.hx, self.hy)]
        self._interior64 = tuple(float(v) for v in self.interior)  # for `nearest`, per step

    def cast(self, px: np.ndarray, py: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Distance along each ray (N, B): the exit from the interior or the first box entry.

        Slab method with box centre c and half-size h: the near and far face of a slab are
        at (c - p) / d -+ h / |d| along the ray.
        """
        n, n_beams = dx.shape
        # A ray exactly parallel to an axis gets a tiny component instead of a 0/0.
        dx = np.where(np.abs(dx) < 1e-9, np.float32(1e-9), dx).ravel()
        dy = np.where(np.abs(dy) < 1e-9, np.float32(1e-9), dy).ravel()
        # Rays flattened to one contiguous axis and boxes on the outer axis: numpy's inner
        # loops then run over N*B elements instead of a handful of boxes (~3x faster).
        rx = np.repeat(px.astype(np.float32), n_beams)
        ry = np.repeat(py.astype(np.float32), n_beams)
        ix, iy = 1.0 / dx, 1.0 / dy
        xmin, xmax, ymin, ymax = self.interior
        t = np.minimum(
            np.maximum((xmin - rx) * ix, (xmax - rx) * ix),
            np.maximum((ymin - ry) * iy, (ymax - ry) * iy),
        )
        if len(self.cx):
            ax = (self._cx - rx) * ix  # (boxes, rays)
            bx = self._hx * np.abs(ix)
            ay = (self._cy - ry) * iy
            by = self._hy * np.abs(iy)
            t_in = np.maximum(ax - bx, ay - by)
            t_out = np.minimum(ax + bx, ay + by)
            # A hit needs t_in <= t_out and the box ahead (t_out > 0; the robot is never
            # inside a box). Misses are pushed out by a large penalty, not masked: masked
            # selects on (boxes, rays) arrays cost ~15x an arithmetic pass here.
            miss = np.maximum(t_in - t_out, -t_out)
            np.maximum(miss, 0.0, out=miss)
            miss *= _MISS_PENALTY
            miss += t_in
            np.minimum(t, miss.min(axis=0), out=t)
        return t.reshape(n, n_beams)

    def cast_opposed(
        self, px: np.ndarray, py: np.ndarray, dx: np.ndarray, dy: np.ndarray
    ) -> np.ndarray:
        """Ranges (N, 2H) along H directions (N, H) and then along their opposites.

        One slab pass per line serves both beams on it: a line crosses a box on the
        interval [t_in, t_out]; the forward beam hits at t_in when t_in > 0, the backward
        beam at -t_out when t_out < 0 (the robot is never inside a box). Half the work of
        `cast` for a LiDAR fan whose beam i + H is beam i reversed.
        """
        n, h = dx.shape
        # Same guard as `cast`, but the selects only run when a component is tiny (rare).
        if (np.abs(dx) < 1e-9).any():
            dx = np.where(np.abs(dx) < 1e-9, np.float32(1e-9), dx)
        if (np.abs(dy) < 1e-9).any():
            dy = np.where(np.abs(dy) < 1e-9, np.float32(1e-9), dy)
        dx, dy = dx.ravel(), dy.ravel()
        rx = np.repeat(px.astype(np.float32), h)
        ry = np.repeat(py.astype(np.float32), h)
        ix, iy = 1.0 / dx, 1.0 / dy
        xmin, xmax, ymin, ymax = self.interior
        x0, x1 = (xmin - rx) * ix, (xmax - rx) * ix
        y0, y1 = (ymin - ry) * iy, (ymax - ry) * iy
        fwd = np.minimum(np.maximum(x0, x1), np.maximum(y0, y1))
        bwd = -np.maximum(np.minimum(x0, x1), np.minimum(y0, y1))
        if len(self.cx):
            ax = (self._cx - rx) * ix  # (boxes, lines)
            bx = self._hx * np.abs(ix)
            ay = (self._cy - ry) * iy
            by = self._hy * np.abs(iy)
            t_in = np.maximum(ax - bx, ay - by)
            t_out = np.minimum(ax + bx, ay + by)
            # Forward candidate max(t_in, K gap, -K t_in): t_in itself when the line meets
            # the box (gap <= 0) ahead (t_in > 0), else a huge value. Backward likewise
            # with -t_out, needing t_out < 0. (A robot >= 0.08 m from every surface keeps
            # |t_in|, |t_out| well away from 0, so the K-scaled terms are decisive.)
            k_gap = t_in - t_out
            k_gap *= _MISS_PENALTY
            f = np.maximum(t_in, k_gap)
            t_in *= -_MISS_PENALTY
            np.maximum(f, t_in, out=f)
            np.minimum(fwd, f.min(axis=0), out=fwd)
            b = np.maximum(-t_out, k_gap, out=k_gap)
            t_out *= _MISS_PENALTY
            np.maximum(b, t_out, out=b)
            np.minimum(bwd, b.min(axis=0), out=bwd)
        return np.concatenate([fwd.reshape(n, h), bwd.reshape(n, h)], axis=1)

    def nearest(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Exact distance (N,) from each point to the nearest wall surface."""
        xmin, xmax, ymin, ymax = self._interior64
        d = np.minimum(np.minimum(px - xmin, xmax - px), np.minimum(py - ymin, ymax - py))
        if len(self.cx):
            cx, cy, hx, hy = self._c64
            # (boxes, points) layout: the inner loop runs over the points.
            ex = np.abs(px - cx) - hx
            np.maximum(ex, 0.0, out=ex)
            ey = np.abs(py - cy) - hy
            np.maximum(ey, 0.0, out=ey)
            np.minimum(d, np.hypot(ex, ey, out=ex).min(axis=0), out=d)
        return d


def cast_circles(
    px: np.ndarray,
    py: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    radius: np.ndarray,
) -> np.ndarray:
    """Distance along each ray (N, B) to the first of the per-env circles (N, C) hit.

    With q = c - p: t = q.d - sqrt((q.d)^2 - (|q|^2 - r^2)); a hit needs a real root, t > 0.
    """
    n, n_beams = dx.shape
    # (C, N * B) layout, beams flattened and contiguous, as in `BoxCaster.cast`.
    qx = np.repeat((cx - px[:, None]).astype(np.float32).T, n_beams, axis=1)
    qy = np.repeat((cy - py[:, None]).astype(np.float32).T, n_beams, axis=1)
    c = qx * qx + qy * qy
    c -= (np.asarray(radius, dtype=np.float32) ** 2)[:, None]
    b = qx * dx.ravel() + qy * dy.ravel()
    disc = b * b - c
    t = b - np.sqrt(np.maximum(disc, 0.0))
    # Miss (no real root, or the circle behind): penalised as in `BoxCaster.cast`.
    miss = np.maximum(-disc, -t)
    np.maximum(miss, 0.0, out=miss)
    miss *= _MISS_PENALTY
    miss += t
    return miss.min(axis=0).reshape(n, n_beams)


def cast_circles_opposed(
    px: np.ndarray,
    py: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    radius: np.ndarray,
) -> np.ndarray:
    """As `cast_circles`, for H directions (N, H) and their opposites: ranges (N, 2H).

    On the line p + t d the roots are t = q.d -+ sqrt(disc); forward takes q.d - sqrt(disc)
    if positive, backward (direction -d) takes -q.d - sqrt(disc) if positive.
    """
    n, h = dx.shape
    qx = (cx - px[:, None]).astype(np.float32).T  # (C, N)
    qy = (cy - py[:, None]).astype(np.float32).T
    # |q|^2 - r^2 depends on (circle, env) only: computed before repeating over the beams.
    c = qx * qx + qy * qy
    c -= (np.asarray(radius, dtype=np.float32) ** 2)[:, None]
    c = np.repeat(c, h, axis=1)  # (C, N * H)
    qx = np.repeat(qx, h, axis=1)
    qy = np.repeat(qy, h, axis=1)
    b = qx * dx.ravel() + qy * dy.ravel()
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    neg_disc = -disc
    tf = b - root
    f = np.maximum(neg_disc, -tf)
    np.maximum(f, 0.0, out=f)
    f *= _MISS_PENALTY
    f += tf
    tb = -b - root
    g = np.maximum(neg_disc, -tb, out=neg_disc)
    np.maximum(g, 0.0, out=g)
    g *= _MISS_PENALTY
    g += tb
    return np.concatenate([f.min(axis=0).reshape(n, h), g.min(axis=0).reshape(n, h)], axis=1)


def nearest_circle(
    px: np.ndarray, py: np.ndarray, cx: np.ndarray, cy: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """Exact distance (N,) from each point to the nearest circle surface (inf if none)."""
    if cx.shape[1] == 0:
        return np.full(px.shape, np.inf)
    return (np.hypot(cx - px[:, None], cy - py[:, None]) - radius).min(axis=1)
