"""RoboNav's public behaviour against closed forms and its constants: unicycle arcs, the
goal and collision rewards, goal respawn, LiDAR noise and clipping. Only the public core
accessors (pose, goal_of, scan) are read; envs/robonav is H4's and may change inside."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the rlcore/... ids)
from envs.robonav.constants import (
    COLLISION_REWARD,
    DISCRETE_W,
    DT,
    GOAL_RADIUS,
    GOAL_REWARD,
    LIDAR_NOISE,
    LINEAR_VEL,
    RANGE_MAX,
    RANGE_MIN,
)


def _arc(pose, v, w, dt):
    """Exact unicycle step at constant (v, w) for dt (a straight line when w == 0)."""
    x, y, th = pose
    if w == 0:
        return np.array([x + v * dt * np.cos(th), y + v * dt * np.sin(th), th])
    return np.array(
        [
            x + v / w * (np.sin(th + w * dt) - np.sin(th)),
            y - v / w * (np.cos(th + w * dt) - np.cos(th)),
            th + w * dt,
        ]
    )


def _make(stage, **kw):
    env = gym.make(f"rlcore/RoboNav-Stage{stage}-v0", **kw)
    env.reset(seed=0)
    return env, env.unwrapped.core


@pytest.mark.parametrize("stage", [1, 2, 3, 4])
@pytest.mark.parametrize("action", range(5))
def test_discrete_action_moves_along_the_exact_arc(stage, action):
    """Bug caught: an Euler step (x += v cos th dt) instead of the arc, a wrong angular
    speed table, or the heading updated before the position."""
    env, core = _make(stage)
    w = DISCRETE_W[action]
    for _ in range(3):
        before = core.pose(0).copy()
        _, _, terminated, _, _ = env.step(action)
        assert not terminated
        after = core.pose(0)
        expected = _arc(before, LINEAR_VEL, w, DT)
        np.testing.assert_allclose(after[:2], expected[:2], atol=1e-9)
        dth = (after[2] - expected[2] + np.pi) % (2 * np.pi) - np.pi
        assert abs(dth) < 1e-9
    if w != 0:  # an Euler step would land elsewhere by more than the tolerance
        euler = before[:2] + LINEAR_VEL * DT * np.array([np.cos(before[2]), np.sin(before[2])])
        assert np.abs(euler - expected[:2]).max() > 1e-5


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_goal_reward_and_respawn(stage):
    """Bug caught: the wrong stage's goal reward, the episode ending at a goal (RoboNav
    respawns it), or the new goal placed at (or within reach of) the robot."""
    env, core = _make(stage, lidar_noise=0.0)
    first_goal = core.goal_of(0).copy()
    np.testing.assert_allclose(first_goal, [0.6, 0.0])  # respawnGoal.py's init_goal
    for _ in range(40):  # straight ahead from (0, 0, 0) onto the first goal
        _, reward, terminated, truncated, info = env.step(2)
        if info["goal_reached"]:
            break
    assert info["goal_reached"] and info["is_success"]
    assert reward == GOAL_REWARD[stage]
    assert not terminated and not truncated
    new_goal = core.goal_of(0)
    assert not np.allclose(new_goal, first_goal)
    assert np.linalg.norm(new_goal - core.pose(0)[:2]) > GOAL_RADIUS


def test_stage4_collision_reward_terminates():
    """Bug caught: stage 4's collision reward (-500) replaced by another stage's, or a
    collision that does not end the episode under the default collision_mode."""
    env, _ = _make(4, lidar_noise=0.0)
    for _ in range(100):
        _, reward, terminated, _, info = env.step(2)
        if terminated:
            break
    assert terminated and info["collision"]
    assert reward == COLLISION_REWARD[4]


def test_lidar_noise_and_clipping():
    """Bug caught: noise with the wrong sigma, noise added after clipping (ranges outside
    [RANGE_MIN, RANGE_MAX]), or noise drawn when lidar_noise=0."""
    _, quiet = _make(2, lidar_noise=0.0)
    _, noisy = _make(2)
    clean, scans = quiet.scan(0).copy(), []
    _, again = _make(2, lidar_noise=0.0)
    np.testing.assert_array_equal(again.scan(0), clean)  # no noise: deterministic
    for seed in range(40):
        env = gym.make("rlcore/RoboNav-Stage2-v0")
        env.reset(seed=seed)
        scans.append(env.unwrapped.core.scan(0).copy())
    scans = np.array(scans)
    assert scans.min() >= RANGE_MIN and scans.max() <= RANGE_MAX
    inside = (clean > RANGE_MIN + 0.1) & (clean < RANGE_MAX - 0.1)
    diff = (scans - clean)[:, inside]
    assert diff.std() == pytest.approx(LIDAR_NOISE, rel=0.15)
    assert abs(diff.mean()) < 0.2 * LIDAR_NOISE
    assert noisy.scan(0).shape == clean.shape


@pytest.mark.parametrize("stage", [2, 3, 4])
def test_min_range_features_are_the_scan_minimum_and_its_beam(stage):
    """Bug caught: the min-range feature taken from the noise-free ranges, from the previous
    scan, or its beam index off by one (stages 2-4 append [min range, beam index])."""
    env = gym.make(f"rlcore/RoboNav-Stage{stage}-v0")
    env.reset(seed=1)
    for action in (1, 0, 3):
        obs, *_ = env.step(action)
        scan = env.unwrapped.core.scan(0)
        np.testing.assert_array_equal(obs[: len(scan)], scan)
        assert obs[-2] == pytest.approx(scan.min())
        assert obs[-1] == scan.argmin()


def test_lidar_is_clipped_after_a_large_noise():
    """With sigma = 2 m about a third of the noisy beams fall outside [0.12, 3.5] m. Bug
    caught: the noise added after the clip (or the clip applied to the noise-free ranges
    only), which leaves readings below RANGE_MIN or above RANGE_MAX."""
    env = gym.make("rlcore/RoboNav-Stage2-v0", lidar_noise=2.0)
    scans = []
    for seed in range(30):
        env.reset(seed=seed)
        scans.append(env.unwrapped.core.scan(0).copy())
    scans = np.array(scans)
    low, high = np.float32(RANGE_MIN), np.float32(RANGE_MAX)  # the scan is float32
    assert scans.min() >= low and scans.max() <= high
    assert (scans == low).mean() > 0.05 and (scans == high).mean() > 0.05


@pytest.mark.parametrize("stage", [2, 3])
def test_stage2_and_3_collision_reward_terminates(stage):
    """Bug caught: stages 2-3 given stage 1's (-200) or stage 4's (-500) collision reward."""
    env = gym.make(f"rlcore/RoboNav-Stage{stage}-v0", lidar_noise=0.0)
    env.reset(seed=0, options={"start": (1.0, 0.0, 0.0), "goal": (-1.0, -1.0)})
    for _ in range(100):
        _, reward, terminated, _, info = env.step(2)  # straight into the +x wall
        if terminated:
            break
    assert terminated and info["collision"]
    assert reward == COLLISION_REWARD[stage] == -150.0


def test_stage4_proximity_penalty():
    """Stage 4 subtracts 5 when the nearest beam is under 0.5 m. Bug caught: the penalty
    missing, applied in other stages' formula at every step, or keyed on another range."""
    env = gym.make("rlcore/RoboNav-Stage4-v0", lidar_noise=0.0)
    obs, _ = env.reset(seed=0)
    core = env.unwrapped.core
    goal_distance = float(obs[25])
    penalised = free = 0
    for _ in range(100):
        obs, reward, terminated, _, info = env.step(2)  # w = 0: yaw term 1 - 2|heading|/pi
        if terminated or info["goal_reached"]:
            break
        heading, dist = float(obs[24]), float(obs[25])
        near = core.scan(0).min() < 0.5
        expected = 5 * (1 - 2 * abs(heading) / np.pi) * 2 ** (dist / goal_distance) - 5 * near
        assert reward == pytest.approx(expected, abs=1e-4)
        penalised, free = penalised + near, free + (not near)
    assert penalised >= 1 and free >= 1  # both sides of the 0.5 m threshold were seen


@pytest.mark.parametrize("max_steps", [0, -3, 2.5])
def test_max_steps_below_one_is_refused(max_steps):
    """Bug caught: max_steps=0 accepted (every episode truncated before it starts)."""
    from envs.robonav.core import RoboNavCore

    with pytest.raises(
        ValueError, match=rf"max_steps must be an integer >= 1 or None, got {max_steps}"
    ):
        RoboNavCore(max_steps=max_steps)
