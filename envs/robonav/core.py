"""The RoboNav batched core: TurtleBot3-like robot, 24-beam LiDAR, ROBOTIS stages 1-4.

Dynamics, sensing, reward and goal rules follow the ROBOTIS ROS 1 DQN code as pinned in
env_specs.md A and the RoboNav resolutions in PAPERS.md section 3. Everything is a numpy
array with a leading `num_envs` axis; `envs.batched` turns it into a gymnasium Env/VectorEnv.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from envs.batched import BatchedCore
from envs.robonav.constants import (
    BEAM_ANGLES,
    BURGER_MAX_V,
    BURGER_MAX_W,
    COLLISION_RANGE,
    COLLISION_REWARD,
    DEFAULT_MAX_STEPS,
    DISCRETE_W,
    DT,
    GOAL_RADIUS,
    GOAL_REWARD,
    LINEAR_VEL,
    MAX_W_CONTINUOUS,
    N_BEAMS,
    RANGE_MAX,
    RANGE_MIN,
    SPAWN,
    STAGE3_OMEGA,
    STAGE4_SPEED,
    wrap_angle,
)
from envs.robonav.geometry import (
    STAGE2_CYLINDERS,
    STAGE2_RADIUS,
    STAGE4_LOOPS,
    STAGE4_RADIUS,
    BoxCaster,
    StaticMap,
    arena_map,
    cast_circles_opposed,
    nearest_circle,
)
from envs.robonav.goals import sample_goals

_BEAM_ANGLES_WRAPPED = wrap_angle(BEAM_ANGLES)
_HALF_COS = np.cos(BEAM_ANGLES[: N_BEAMS // 2]).astype(np.float32)
_HALF_SIN = np.sin(BEAM_ANGLES[: N_BEAMS // 2]).astype(np.float32)
_DISCRETE_SINC = np.sinc(DISCRETE_W * (DT / 2) / np.pi)  # sinc(w DT / 2) per discrete action
TRAIL_LEN = 2000
MOTION_TABLE = 4096  # tabulated steps of the deterministic cylinder motions


class RoboNavCore(BatchedCore):
    """`num_envs` TurtleBot3-like robots in one ROBOTIS stage (1-4).

    Observation (float32): the LiDAR ranges (24 per stacked frame, oldest frame first),
    heading error to the goal (rad, [-pi, pi)), distance to the goal (m), and in stages 2-4
    the minimum range and its beam angle (rad). Actions: "discrete" 5 angular rates at
    v = 0.15; "continuous" w in [-2, 2] at v = 0.15; "twist" (v, w) within the Burger
    limits, for the classical planner.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        num_envs: int = 1,
        stage: int = 1,
        action_type: str = "discrete",
        max_steps: int | None = None,
        goals_per_episode: int | None = None,
        lidar_noise: float = 0.0,
        frame_stack: int = 1,
        obstacle_motion: str | None = None,
        obstacle_speed: float = STAGE4_SPEED,
    ) -> None:
        super().__init__(num_envs)
        if action_type not in DEFAULT_MAX_STEPS:
            raise ValueError(
                f"action_type must be 'discrete', 'continuous' or 'twist', got {action_type!r}"
            )
        if goals_per_episode is not None and goals_per_episode < 1:
            raise ValueError(f"goals_per_episode must be >= 1 or None, got {goals_per_episode}")
        if lidar_noise < 0:
            raise ValueError(f"lidar_noise must be >= 0, got {lidar_noise}")
        if frame_stack < 1:
            raise ValueError(f"frame_stack must be >= 1, got {frame_stack}")
        motions = {1: ("none",), 2: ("static",), 3: ("rotate",), 4: ("waypoints", "random")}
        self.map: StaticMap = arena_map(stage)
        self.stage = stage
        self.obstacle_motion = obstacle_motion or motions[stage][0]
        if self.obstacle_motion not in motions[stage]:
            raise ValueError(
                f"obstacle_motion for stage {stage} must be one of {motions[stage]}, "
                f"got {obstacle_motion!r}"
            )
        self.action_type = action_type
        self.beam_angles = BEAM_ANGLES.copy()  # beam i points beam_angles[i] rad CCW of the heading
        self.goals_per_episode = goals_per_episode
        self.lidar_noise = float(lidar_noise)
        self.frame_stack = int(frame_stack)
        self.obstacle_speed = float(obstacle_speed)
        self.max_episode_steps = DEFAULT_MAX_STEPS[action_type] if max_steps is None else max_steps
        # Heading shift per rad/s of commanded turn in the yaw reward: ROBOTIS shifts pi/8 per
        # discrete action (0.75 rad/s), RoboNav's DDPG pi/4 per unit action (2 rad/s).
        self._yaw_gain = np.pi / 6 if action_type == "discrete" else np.pi / 8

        if action_type == "discrete":
            self.single_action_space = gym.spaces.Discrete(5)
        elif action_type == "continuous":
            self.single_action_space = gym.spaces.Box(
                -MAX_W_CONTINUOUS, MAX_W_CONTINUOUS, shape=(1,), dtype=np.float32
            )
        else:
            self.single_action_space = gym.spaces.Box(
                np.array([-BURGER_MAX_V, -BURGER_MAX_W], dtype=np.float32),
                np.array([BURGER_MAX_V, BURGER_MAX_W], dtype=np.float32),
                dtype=np.float32,
            )
        n_extra = 2 if stage == 1 else 4
        low = [RANGE_MIN] * (N_BEAMS * self.frame_stack) + [-np.pi, 0.0]
        high = [RANGE_MAX] * (N_BEAMS * self.frame_stack) + [np.pi, 10.0]
        if n_extra == 4:
            low += [RANGE_MIN, -np.pi]
            high += [RANGE_MAX, np.pi]
        self.single_observation_space = gym.spaces.Box(
            np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32
        )

        self._walls = BoxCaster(self.map.bounds, self.map.boxes[4:])
        if stage in (2, 3):
            base = np.array(STAGE2_CYLINDERS, dtype=np.float64)
            self._radius = np.full(len(base), STAGE2_RADIUS)
            self._cross_r = np.hypot(base[:, 0], base[:, 1])
            self._cross_a0 = np.arctan2(base[:, 1], base[:, 0])
        elif stage == 4:
            self._radius = np.full(len(STAGE4_LOOPS), STAGE4_RADIUS)
            self._loops = [np.array(loop, dtype=np.float64) for loop in STAGE4_LOOPS]
            self._loop_cum = [
                np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
                for p in self._loops
            ]
        else:
            self._radius = np.zeros(0)
        self._radius32 = self._radius.astype(np.float32)
        if len(self._radius):
            self._table_x, self._table_y = self._motion_at(np.arange(MOTION_TABLE) * DT)
        n, c = self.num_envs, len(self._radius)

        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.yaw = np.zeros(n)
        self.scene_steps = np.zeros(n, dtype=np.int64)
        self.ox = np.zeros((n, c))
        self.oy = np.zeros((n, c))
        self.o_heading = np.zeros((n, c))
        self.goal = np.zeros((n, 2))
        self.goal_index = np.full(n, -1)
        self.goal_distance = np.ones(
            n
        )  # D_goal, floored at GOAL_RADIUS: 2 ** (D / D_goal) stays finite
        self.n_goals = np.zeros(n, dtype=np.int64)
        self.path_length = np.zeros(n)
        self.clearance_sum = np.zeros(n)
        self.min_clearance = np.full(n, np.inf)
        self.episode_steps = np.zeros(n, dtype=np.int64)
        self.ranges = np.full((n, N_BEAMS), RANGE_MAX, dtype=np.float32)
        self.true_ranges = self.ranges.copy()
        self.history = np.full((n, self.frame_stack, N_BEAMS), RANGE_MAX, dtype=np.float32)
        self.clearance = np.full(n, np.inf)
        self.heading = np.zeros(n)
        self.distance = np.zeros(n)
        self._goal_queue: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self._trail = np.zeros((n, TRAIL_LEN, 2), dtype=np.float32)
        self._trail_ptr = 0
        self._trail_start = np.zeros(n, dtype=np.int64)
        self._flat = np.arange(n)
        self._spawn_scan: tuple[np.ndarray, float] | None = None
        self._queued = False  # some env may have pinned goals left in _goal_queue

    # ------------------------------------------------------------------ obstacles
    def _motion_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Deterministic cylinder positions (M, C) at scene times `t` (M,)."""
        if self.stage in (2, 3):
            w = STAGE3_OMEGA if self.stage == 3 else 0.0
            a = self._cross_a0[None, :] + w * t[:, None]
            return self._cross_r * np.cos(a), self._cross_r * np.sin(a)
        ox = np.empty((len(t), len(self._radius)))
        oy = np.empty_like(ox)
        for j, (pts, cum) in enumerate(zip(self._loops, self._loop_cum, strict=True)):
            s = (self.obstacle_speed * t) % cum[-1]
            ox[:, j] = np.interp(s, cum, pts[:, 0])
            oy[:, j] = np.interp(s, cum, pts[:, 1])
        return ox, oy

    def _place_obstacles(self, idx: np.ndarray | slice) -> None:
        """Cylinders of envs `idx` at their scene step, from a table while it lasts.

        The motions are fixed functions of time, so positions for the first MOTION_TABLE
        steps are tabulated once: one gather per step instead of trig or interpolation.
        """
        k = self.scene_steps[idx]
        if k.max(initial=0) < MOTION_TABLE:
            x, y = self._table_x[k], self._table_y[k]
        else:
            x, y = self._motion_at(k * DT)
        if isinstance(idx, slice):
            self.ox, self.oy = x, y
        else:
            self.ox[idx], self.oy[idx] = x, y

    def _random_walk(self, rng: np.random.Generator) -> None:
        """`obstacle_motion="random"`: constant speed, jittered heading, new heading at a wall."""
        self.o_heading += rng.normal(0.0, 0.3, self.o_heading.shape)
        step = self.obstacle_speed * DT
        nx = self.ox + step * np.cos(self.o_heading)
        ny = self.oy + step * np.sin(self.o_heading)
        clear = self._walls.nearest(nx.ravel(), ny.ravel()).reshape(nx.shape)
        ok = clear > self._radius + 0.02
        self.ox = np.where(ok, nx, self.ox)
        self.oy = np.where(ok, ny, self.oy)
        bounce = ~ok
        if bounce.any():
            self.o_heading[bounce] = rng.uniform(-np.pi, np.pi, int(bounce.sum()))

    # ------------------------------------------------------------------ sensing
    def _sense(self, idx: np.ndarray | slice, rng: np.random.Generator) -> None:
        """LiDAR ranges (noisy, clipped) and exact clearance for envs `idx`."""
        px, py = self.x[idx], self.y[idx]
        # Directions of beams 0-11 by rotating the fixed fan (2 trig calls per env); beams
        # 12-23 are their opposites and come from the same line casts.
        cy, sy = np.cos(self.yaw[idx]).astype(np.float32), np.sin(self.yaw[idx]).astype(np.float32)
        dx = cy[:, None] * _HALF_COS - sy[:, None] * _HALF_SIN
        dy = sy[:, None] * _HALF_COS + cy[:, None] * _HALF_SIN
        r = self._walls.cast_opposed(px, py, dx, dy)
        clear = self._walls.nearest(px, py)
        if len(self._radius):
            ox, oy = self.ox[idx], self.oy[idx]
            circles = cast_circles_opposed(px, py, dx, dy, ox, oy, self._radius32)
            np.minimum(r, circles, out=r)
            clear = np.minimum(clear, nearest_circle(px, py, ox, oy, self._radius))
        self._store_scan(idx, r, clear, rng)

    def _store_scan(
        self, idx: np.ndarray | slice, r: np.ndarray, clear: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Clip and store exact ranges, add the optional Gaussian noise, store the clearance."""
        # maximum/minimum == clip, without np.clip's Python-level dispatch cost.
        clipped = np.minimum(np.maximum(r, RANGE_MIN), RANGE_MAX)
        self.true_ranges[idx] = clipped
        if self.lidar_noise > 0:
            noise = rng.normal(0.0, self.lidar_noise, r.shape).astype(np.float32)
            clipped = np.minimum(np.maximum(r + noise, RANGE_MIN), RANGE_MAX)
        self.ranges[idx] = clipped
        self.clearance[idx] = clear

    def _update_goal_polar(self, idx: np.ndarray | slice) -> None:
        """Heading error (wrapped) and distance to the goal of envs `idx`, kept for observe()."""
        gx = self.goal[idx, 0] - self.x[idx]
        gy = self.goal[idx, 1] - self.y[idx]
        self.heading[idx] = wrap_angle(np.arctan2(gy, gx) - self.yaw[idx])
        self.distance[idx] = np.hypot(gx, gy)

    # ------------------------------------------------------------------ BatchedCore API
    def reset_envs(
        self, mask: np.ndarray, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> None:
        """Robot at the stage spawn (or `options["start"]`), scene at t = 0, a new goal.

        The goal is `options["goal"]`, else the first of `options["goals"]` (the rest are
        served in order as goals are reached), else drawn by the ROBOTIS rules with the
        spawn as the "last goal". (ROBOTIS starts at goal (0.6, 0) and keeps the goal across
        collisions; a seeded reset here must not depend on history, so it draws afresh.)
        """
        idx = np.nonzero(mask)[0]
        if len(idx) == 0:
            return
        options = options or {}
        start = options.get("start", SPAWN[self.stage])
        self.x[idx], self.y[idx], self.yaw[idx] = (float(v) for v in start)
        self.scene_steps[idx] = 0
        if len(self._radius):
            # t = 0: the loops start (also where the random walk starts).
            self.ox[idx], self.oy[idx] = self._table_x[0], self._table_y[0]
            if self.obstacle_motion == "random":
                self.o_heading[idx] = rng.uniform(-np.pi, np.pi, (len(idx), len(self._radius)))
        goals = [tuple(map(float, g)) for g in options.get("goals", [])]
        if "goal" in options:
            goals.insert(0, tuple(map(float, options["goal"])))
        # Autoresets (no goals, no queue ever filled) skip the per-env Python loop.
        if goals or self._queued:
            for i in idx:
                self._goal_queue[i] = list(goals[1:])
            self._queued = len(goals) > 1
            if not self._queued:
                self._queued = any(self._goal_queue)
        if goals:
            self.goal[idx] = goals[0]
            self.goal_index[idx] = -1
        else:
            last = np.empty((len(idx), 2))
            last[:] = (self.x[idx[0]], self.y[idx[0]])  # every env of idx is at `start`
            self.goal[idx], self.goal_index[idx] = sample_goals(
                self.stage, last, np.full(len(idx), -1), rng
            )
        self._update_goal_polar(idx)
        self.goal_distance[idx] = np.maximum(self.distance[idx], GOAL_RADIUS)
        self.n_goals[idx] = 0
        self.path_length[idx] = 0.0
        self.clearance_sum[idx] = 0.0
        self.min_clearance[idx] = np.inf
        self.episode_steps[idx] = 0
        if "start" in options:
            self._sense(idx, rng)
        else:
            # The spawn scene (pose and obstacles at t = 0) is the same every episode: cast
            # it once. Autoresets then cost no ray cast, which matters at short episodes.
            if self._spawn_scan is None:
                self._sense(idx[:1], rng)
                self._spawn_scan = (self.true_ranges[idx[0]].copy(), self.clearance[idx[0]])
            r0, c0 = self._spawn_scan
            if self.lidar_noise > 0:
                self._store_scan(idx, np.broadcast_to(r0, (len(idx), N_BEAMS)), c0, rng)
            else:
                # Noise-free: the stored scan is the (already clipped) spawn scan itself.
                self.true_ranges[idx] = r0
                self.ranges[idx] = r0
                self.clearance[idx] = c0
        self.history[idx] = self.ranges[idx, None, :]
        self._trail_start[idx] = self._trail_ptr
        self._trail[idx, self._trail_ptr % TRAIL_LEN] = (self.x[idx[0]], self.y[idx[0]])

    def observe(self) -> np.ndarray:
        parts = [
            self.history.reshape(self.num_envs, -1),
            self.heading[:, None],
            self.distance[:, None],
        ]
        if self.stage > 1:
            i_min = self.ranges.argmin(axis=1)
            parts.append(self.ranges.min(axis=1)[:, None])
            parts.append(_BEAM_ANGLES_WRAPPED[i_min][:, None])
        return np.concatenate(parts, axis=1, dtype=np.float32)

    def step(
        self, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        if self.action_type == "discrete":
            v = LINEAR_VEL
            w = DISCRETE_W[actions]
        elif self.action_type == "continuous":
            v = LINEAR_VEL
            w = actions[:, 0].astype(np.float64)
        else:
            v = actions[:, 0].astype(np.float64)
            w = actions[:, 1].astype(np.float64)

        # Exact unicycle integration over DT: the arc of radius v/w has the chord
        # v DT sinc(w DT / 2) in the direction yaw + w DT / 2 (a straight line when w = 0).
        half = w * (DT / 2)
        if self.action_type == "discrete":
            chord = (LINEAR_VEL * DT) * _DISCRETE_SINC[actions]
        else:
            chord = v * DT * np.sinc(half / np.pi)
        mid = self.yaw + half
        self.x = self.x + chord * np.cos(mid)
        self.y = self.y + chord * np.sin(mid)
        self.yaw = wrap_angle(mid + half)
        self.path_length += np.abs(v) * DT
        self.scene_steps += 1
        self.episode_steps += 1

        if self.stage == 4 and self.obstacle_motion == "random":
            self._random_walk(rng)
        elif self.stage in (3, 4):
            self._place_obstacles(slice(None))
        self._sense(slice(None), rng)
        if self.frame_stack > 1:
            self.history[:, :-1] = self.history[:, 1:]
        self.history[:, -1] = self.ranges
        self.clearance_sum += self.clearance
        np.minimum(self.min_clearance, self.clearance, out=self.min_clearance)
        self._trail_ptr += 1
        slot = self._trail[:, self._trail_ptr % TRAIL_LEN]
        slot[:, 0] = self.x
        slot[:, 1] = self.y

        self._update_goal_polar(slice(None))
        heading, dist = self.heading, self.distance
        # ROBOTIS reward: triangle-wave yaw term (heading after the commanded turn) times
        # 2 ** (D_current / D_goal_at_spawn); env_specs A.3.
        yaw_reward = 1.0 - 2.0 * np.abs(wrap_angle(heading - self._yaw_gain * w)) / np.pi
        reward = 5.0 * yaw_reward * np.exp2(dist / self.goal_distance)
        min_range = self.ranges.min(axis=1)
        if self.stage == 4:
            reward = reward - 5.0 * (min_range < 0.5)
        # The 24 beams can straddle a corner, so the exact clearance also counts: the robot
        # stops <= 0.13 m from any surface and never passes through a wall.
        collision = (min_range < COLLISION_RANGE) | (self.clearance < COLLISION_RANGE)
        reached = (dist < GOAL_RADIUS) & ~collision
        reward = np.where(reached, GOAL_REWARD[self.stage], reward)
        reward = np.where(collision, COLLISION_REWARD[self.stage], reward)
        self.n_goals += reached
        target = self.goals_per_episode
        if target is None:
            success = self.n_goals >= 1
            respawn, terminated = reached, collision
        else:
            success = self.n_goals >= target
            finished = reached & success
            respawn, terminated = reached & ~finished, collision | finished
        if respawn.any():
            i = np.nonzero(respawn)[0]
            self._respawn_goals(i, rng)
            self._update_goal_polar(i)
        info = {
            "is_success": success & ~collision,
            "collision": collision,
            "goal_reached": reached,
            "n_goals": self.n_goals.copy(),
            "path_length": self.path_length.copy(),
            "clearance": self.clearance_sum / self.episode_steps,
            "min_clearance": self.min_clearance.copy(),
        }
        return reward, terminated, info

    def _respawn_goals(self, idx: np.ndarray, rng: np.random.Generator) -> None:
        """Next goal for envs `idx`: the pinned queue first, else the ROBOTIS rules."""
        random_idx = []
        for i in idx:
            if self._goal_queue[i]:
                self.goal[i] = self._goal_queue[i].pop(0)
                self.goal_index[i] = -1
            else:
                random_idx.append(i)
        if random_idx:
            r = np.array(random_idx)
            self.goal[r], self.goal_index[r] = sample_goals(
                self.stage, self.goal[r].copy(), self.goal_index[r], rng
            )
        self.goal_distance[idx] = np.maximum(
            np.hypot(self.goal[idx, 0] - self.x[idx], self.goal[idx, 1] - self.y[idx]),
            GOAL_RADIUS,
        )

    # ------------------------------------------------------------------ map and pose access
    def static_map(self) -> StaticMap:
        """Walls and static cylinders: what a map-based planner may know in advance."""
        return self.map

    def pose(self, index: int = 0) -> np.ndarray:
        """(x, y, yaw) of env `index`, the localisation a move_base stack has from AMCL."""
        return np.array([self.x[index], self.y[index], self.yaw[index]])

    def goal_of(self, index: int = 0) -> np.ndarray:
        """The current goal (x, y) of env `index`."""
        return self.goal[index].copy()

    def scan(self, index: int = 0) -> np.ndarray:
        """The newest LiDAR ranges (N_BEAMS,) of env `index`, as the observation holds them."""
        return self.ranges[index].astype(np.float64)

    def obstacles(self, index: int = 0) -> np.ndarray:
        """Current cylinders (C, 3) [x, y, r] of env `index`, moving ones included (for plots)."""
        return np.stack([self.ox[index], self.oy[index], self._radius], axis=1)

    def trail(self, index: int = 0) -> np.ndarray:
        """Positions (T, 2) of env `index` since its episode started (last TRAIL_LEN steps)."""
        n = min(self._trail_ptr - self._trail_start[index] + 1, TRAIL_LEN)
        pos = np.arange(self._trail_ptr - n + 1, self._trail_ptr + 1) % TRAIL_LEN
        return self._trail[index, pos].astype(np.float64)

    def render_frame(self, index: int) -> np.ndarray:
        from envs.robonav.render import draw_frame

        return draw_frame(self, index)
