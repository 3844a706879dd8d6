"""Numbers shared by the RoboNav core, the planner, the renderer and the trial data.

From the ROBOTIS ROS 1 code (`ROBOTIS-GIT/turtlebot3_machine_learning` d59e6bf,
`turtlebot3_dqn/src/turtlebot3_dqn/environment_stage_*.py`, `respawnGoal.py`), the ROBOTIS
worlds (`ROBOTIS-GIT/turtlebot3_simulations` 5172a8e) and RoboNav's fork
(`AJ1897/RL-Projects` 9fdd210, `Project4-RoboNav/`). One module so that no other module of
`envs.robonav` has to import the core for a number.
"""

from __future__ import annotations

import numpy as np

DT = 0.2  # one step = one 5 Hz LiDAR scan (the env blocks on the next /scan message)
LINEAR_VEL = 0.15  # ROBOTIS/RoboNav fixed forward speed (m/s)
N_BEAMS = 24
RANGE_MIN, RANGE_MAX = 0.12, 3.5  # LDS-01 model limits (m)
COLLISION_RANGE = 0.13  # ROBOTIS `min_range`: a beam below it is a collision
GOAL_RADIUS = 0.2  # goal reached when the distance is below it (m)
DISCRETE_W = np.array([1.5, 0.75, 0.0, -0.75, -1.5])  # (2 - a) * 0.75 rad/s
MAX_W_CONTINUOUS = 2.0  # RoboNav DDPG: w = 2 a, a in [-1, 1]
BURGER_MAX_V, BURGER_MAX_W = 0.22, 2.84  # turtlebot3_teleop limits of the Burger
STAGE3_OMEGA = 0.5  # rad/s, the rotating cross (moving_obstacle re-sends angular.z = 0.5)
STAGE4_SPEED = 0.13  # m/s along the waypoint loops (ROBOTIS increments give ~0.07-0.19)
COLLISION_REWARD = {1: -200.0, 2: -150.0, 3: -150.0, 4: -500.0}
GOAL_REWARD = {1: 200.0, 2: 200.0, 3: 200.0, 4: 1000.0}
SPAWN = {1: (0.0, 0.0, 0.0), 2: (0.0, 0.0, 0.0), 3: (0.0, 0.0, 0.0), 4: (-0.7, 0.0, 0.0)}
# Stage 4 goal list (respawnGoal.py); stages 1-3 use a 0.1 m grid on [-1.2, 1.2]^2.
STAGE4_GOALS = np.array(
    [
        [0.6, 0.0], [1.9, -0.5], [0.5, -1.9], [0.2, 1.5], [-0.8, -0.9], [-1.0, 1.0],
        [-1.9, 1.1], [0.5, -1.5], [2.0, 1.5], [0.5, 1.8], [0.0, -1.0], [-0.1, 1.6],
        [-2.0, -0.8],
    ]
)  # fmt: skip
DEFAULT_MAX_STEPS = {"discrete": 1200, "continuous": 2000, "twist": 2000}  # RoboNav timeouts

INIT_GOAL = (0.6, 0.0)  # respawnGoal.py `init_goal_x, init_goal_y`, every stage
LIDAR_NOISE = 0.01  # Gaussian sigma (m) of the LDS-01 model (turtlebot3_burger.gazebo.xacro)
# Beam i points BEAM_ANGLES[layout][i] rad counter-clockwise from the heading. Gazebo spreads
# `samples` 24 over [min_angle, max_angle] = [0, 6.28319] inclusive: a step of 2 pi / 23 and
# beam 23 repeating the forward beam (turtlebot3_burger.gazebo.xacro, 24 samples as the
# ROBOTIS e-manual says). "uniform": 24 beams 15 deg apart (this project's first layout).
BEAM_ANGLES = {
    "gazebo": np.linspace(0.0, 6.28319, N_BEAMS),
    "uniform": np.arange(N_BEAMS) * (2 * np.pi / N_BEAMS),
}
# gazebo_ros_diff_drive as the TB3 Burger xacro configures it: <updateRate>30,
# <wheelSeparation>0.160, <wheelAcceleration>1 (m/s^2 of wheel rim speed; see the core).
WHEEL_SEPARATION = 0.16
WHEEL_ACCELERATION = 1.0
DIFF_DRIVE_RATE = 30.0
# The robot's body: the Burger footprint's half-width (costmap_common_params_burger.yaml,
# footprint y = +-0.105; `robot_radius: 0.105` there, commented out). Closer than this to a
# surface the body would touch it: the core stops the robot there instead of letting it in.
CONTACT_RADIUS = 0.105


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi
