"""DynamicObstacle-v0 (envs/obstacle.py): renderer, frame stacking, events, reward, API."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.obstacle import GRAY_DEFAULTS, REWARD_DEFAULTS, DynamicObstacleCore, first_contact

ENV_ID = "rlcore/DynamicObstacle-v0"
ONE = np.ones(1, dtype=bool)
RNG = np.random.default_rng(0)


def core(n=1, **kwargs):
    c = DynamicObstacleCore(n, **kwargs)
    c.reset_envs(np.ones(n, dtype=bool), np.random.default_rng(0), None)
    return c


def pixel(c, xy, size=None):
    """(row, col) of the pixel containing scene point `xy` (row 0 at the top, y up)."""
    size = size or c.image_size
    return int((1.0 - xy[1]) * size), int(xy[0] * size)


# ---------------------------------------------------------------- rendering
def test_renderer_draws_balls_where_the_state_says():
    """Bug caught: x/y swapped or y not flipped (row 0 is y = 1), or a disc of the wrong
    radius: pixels at the centres carry the balls' levels, pixels 1.5 radii away do not."""
    c = core()
    c.robot[0] = (0.3, 0.25)
    c.obstacle[0] = (0.6, 0.65)
    frame = c.draw(np.array([0]))[0]
    g = GRAY_DEFAULTS
    assert frame[pixel(c, (0.3, 0.25))] == g["robot"]
    assert frame[pixel(c, (0.6, 0.65))] == g["obstacle"]
    assert frame[pixel(c, (0.25, 0.3))] != g["robot"]  # the transposed position
    assert frame[pixel(c, (0.3 + 0.06, 0.25))] != g["robot"]  # 1.5 radii to the right
    n_robot = int((frame == g["robot"]).sum())
    expected = np.pi * (0.04 * 64) ** 2  # disc area in pixels
    assert abs(n_robot - expected) <= 0.35 * expected, (n_robot, expected)


def test_background_levels():
    """Bug caught: wall/floor/reference/goal regions misplaced or sharing a level."""
    c = core()
    frame = c.draw(np.array([0]))[0]
    g = GRAY_DEFAULTS
    assert frame[pixel(c, (0.95, 0.05))] == g["wall"]  # outside the passage
    assert frame[pixel(c, (0.5 - 0.07, 0.5 + 0.07))] == g["floor"]  # 0.1 off the reference
    assert frame[32, 31] == g["reference"] or frame[31, 32] == g["reference"]  # on y = x
    c.obstacle[0] = (0.5, 0.5)  # move the obstacle off the goal
    assert c.draw(np.array([0]))[0][pixel(c, (0.85, 0.85))] == g["goal"]
    assert len(set(g.values())) == 6


def test_vectorised_drawing_equals_one_env_at_a_time():
    """Bug caught: broadcasting mixes envs (one env's ball drawn into another's frame)."""
    c = core(5)
    c.robot[:] = RNG.uniform(0.2, 0.8, (5, 2))
    c.obstacle[:] = RNG.uniform(0.2, 0.8, (5, 2))
    together = c.draw(np.arange(5))
    for i in range(5):
        np.testing.assert_array_equal(together[i], c.draw(np.array([i]))[0])
    assert not np.array_equal(together[0], together[1])


def test_rgb_render_shows_the_robot_in_green():
    """Bug caught: render_frame ignoring the env's state or the colour table."""
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    row, col = pixel(env.unwrapped.core, (0.15, 0.15), size=256)
    assert tuple(img[row, col]) == (20, 160, 60)


# ---------------------------------------------------------------- frame stacking
def test_frame_stack_is_oldest_first():
    """Bug caught: newest frame first, or the stack shifted the wrong way: after a step the
    new stack's first K-1 frames are the old stack's last K-1 and its last frame is new."""
    env = gym.make(ENV_ID, frame_stack=3)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8
    assert all(np.array_equal(obs[0], f) for f in obs)  # a reset repeats the first frame
    frames = [obs[-1]]
    for _ in range(4):
        new, *_ = env.step(np.array([1.0, 1.0], dtype=np.float32))
        np.testing.assert_array_equal(new[:-1], obs[1:])
        assert not np.array_equal(new[-1], obs[-1])  # the robot moved
        frames.append(new[-1])
        obs = new
    np.testing.assert_array_equal(obs, np.stack(frames[-3:]))
    robot_level = GRAY_DEFAULTS["robot"]
    rows = [np.argwhere(f == robot_level)[:, 0].mean() for f in obs]
    assert rows[0] > rows[1] > rows[2]  # moving up: smaller row in newer frames


# ---------------------------------------------------------------- dynamics and events
def test_motion_and_obstacle_speed_option():
    """Bug caught: the action not scaled by max_step, or the obstacle's pinned speed or
    direction (goal -> start) ignored."""
    c = DynamicObstacleCore(2, obs_type="vector")
    c.reset_envs(np.ones(2, bool), RNG, {"obstacle_speed": [0.01, 0.02]})
    c.step(np.array([[1.0, 0.0], [0.0, -0.5]]), RNG)
    np.testing.assert_allclose(c.robot, [[0.18, 0.15], [0.15, 0.135]])
    u = np.array([1.0, 1.0]) / np.sqrt(2)
    np.testing.assert_allclose(c.obstacle, [0.85 - 0.01 * u, 0.85 - 0.02 * u])
    obs = c.observe()
    np.testing.assert_allclose(obs[0, 2:4], [1.0, 0.0])  # velocity in units of max_step
    np.testing.assert_allclose(obs[1, 6:8], -0.02 / 0.03 * u, rtol=1e-6)


def test_obstacle_stops_at_the_start():
    """Bug caught: the obstacle running past the start and out of the passage."""
    c = DynamicObstacleCore(1, obs_type="vector", start=(0.15, 0.15))
    c.reset_envs(ONE, RNG, {"start": (0.55, 0.4), "obstacle_speed": 0.3})  # off its path
    for _ in range(4):
        c.step(np.array([[0.0, 0.0]]), RNG)
    np.testing.assert_allclose(c.obstacle[0], [0.15, 0.15], atol=1e-12)
    np.testing.assert_allclose(c.obstacle_velocity()[0], [0.0, 0.0])


def run(env, action, limit=200):
    """Step with a fixed action until the episode ends: (steps, last reward, term, trunc, info)."""
    action = np.asarray(action, dtype=np.float32)
    for steps in range(1, limit + 1):
        _, reward, term, trunc, info = env.step(action)
        if term or trunc:
            return steps, reward, term, trunc, info
    raise AssertionError(f"episode still running after {limit} steps")


def test_goal_collision_wall_and_timeout():
    """Bug caught: an event not ending the episode, or the wrong one reported."""
    env = gym.make(ENV_ID, obs_type="vector", obstacle_speed=0.03)
    # Goal: straight along the reference, the obstacle parked off the reference.
    env.reset(seed=0)
    c = env.unwrapped.core
    c.obstacle_s[0] = c.length  # stopped...
    c.obstacle[0] = (0.5, 0.5 - 0.12)  # ...and out of the way
    steps, r, term, _, info = run(env, [1.0, 1.0])
    assert term and info["is_success"] and not info["collision"]
    assert steps == 23  # (0.7 sqrt 2 - 0.05) / (0.03 sqrt 2) = 22.2 steps
    assert r > REWARD_DEFAULTS["success"]
    # Collision: head-on into the obstacle.
    env.reset(seed=0, options={"obstacle_speed": 0.02})
    _, r, term, _, info = run(env, [1.0, 1.0])
    assert term and info["collision"] and not info["is_success"] and r < -9
    # Wall: straight across the passage.
    env.reset(seed=0, options={"obstacle_speed": 0.0})
    steps, _, term, _, info = run(env, [1.0, -1.0])
    assert term and info["wall"] and not info["collision"]
    assert steps == 3  # 0.11 / (0.03 sqrt 2) = 2.6 steps (clearance 0.15 - 0.04)
    # Time-out: standing still.
    env.reset(seed=0, options={"obstacle_speed": 0.0})
    steps, _, term, trunc, _ = run(env, [0.0, 0.0])
    assert trunc and not term and steps == 100


def test_collision_inside_a_step_is_found():
    """Bug caught: checking contact only at the end of the step, so balls moving fast
    enough pass through each other unseen."""
    c = DynamicObstacleCore(1, obs_type="vector", max_step=0.2, goal_tolerance=0.05)
    c.reset_envs(ONE, RNG, {"start": (0.4, 0.4), "obstacle_speed": 0.0})
    c.obstacle[0] = (0.5, 0.5)
    c.obstacle_s[0] = c.length  # static
    _, term, info = c.step(np.array([[1.0, 1.0]]), RNG)  # ends at (0.6, 0.6): past it
    assert term[0] and info["collision"][0]
    assert np.hypot(*(c.robot[0] - c.obstacle[0])) == pytest.approx(0.08)


def test_first_contact():
    """Bug caught: the larger root, or t outside [0, 1] counted as a hit."""
    rel0 = np.array([[-1.0, 0.0], [-1.0, 0.0], [0.0, 0.05], [-1.0, 0.5]])
    drel = np.array([[2.0, 0.0], [0.5, 0.0], [0.0, 0.0], [2.0, 0.0]])
    t = first_contact(rel0, drel, 0.1)
    np.testing.assert_allclose(t, [0.45, np.inf, 0.0, np.inf])


def test_reward_terms():
    """Bug caught: progress measured other than along the reference, or a term's sign."""
    c = DynamicObstacleCore(1, obs_type="vector", obstacle_speed=0.0)
    c.reset_envs(ONE, RNG, {"start": (0.4, 0.4)})
    a = np.array([[1.0, 0.0]])
    reward, _, info = c.step(a, RNG)
    w = REWARD_DEFAULTS
    along = 0.03 / np.sqrt(2)
    dev = 0.03 / np.sqrt(2)
    expected = w["progress"] * along - w["deviation"] * dev**2 - w["action"] * 1.0
    assert reward[0] == pytest.approx(expected)
    assert info["deviation"][0] == pytest.approx(dev)


# ---------------------------------------------------------------- API
@pytest.mark.parametrize("obs_type", ["image", "vector"])
def test_check_env(obs_type):
    """gymnasium's checker (rgb_array render included), warnings as errors."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, obs_type=obs_type, render_mode="rgb_array")
        check_env(env.unwrapped)
        env.close()


@pytest.mark.parametrize("obs_type", ["image", "vector"])
def test_vector_env_autoreset_keeps_the_final_obs(obs_type):
    """Bug caught: the final observation overwritten by the reset (the buffer would learn
    from the next episode's first frame)."""
    venv = gym.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        obs_type=obs_type,
        obstacle_speed=0.01,
    )
    venv.reset(seed=0)
    act = np.tile([1.0, -1.0], (3, 1)).astype(np.float32)  # into the wall in 3 steps
    for _ in range(3):
        obs, _, term, _, info = venv.step(act)
    assert term.all() and info["_final_obs"].all()
    fresh, _ = gym.make(ENV_ID, obs_type=obs_type, obstacle_speed=0.01).reset(seed=0)
    for i in range(3):
        np.testing.assert_array_equal(obs[i], fresh)  # each env restarted at the start
        assert not np.array_equal(info["final_obs"][i], fresh)


def test_wall_slide_mode_holds_the_robot_and_penalises():
    """Bug caught: wall_mode="slide" ending the episode, letting the robot through the wall,
    or not charging the per-step wall penalty."""
    env = gym.make(ENV_ID, obs_type="vector", wall_mode="slide", obstacle_speed=0.0)
    env.reset(seed=0)
    c = env.unwrapped.core
    for _ in range(10):  # straight across the passage, far past the wall
        _, r, term, trunc, info = env.step(np.array([1.0, -1.0], np.float32))
        assert not term and not trunc
    assert info["wall"] and not info["collision"]
    assert abs(info["deviation"] - c.clearance) < 1e-9  # held on the wall
    assert r < REWARD_DEFAULTS["wall"] + 1e-9 and r > REWARD_DEFAULTS["wall"] - 0.2
    with pytest.raises(ValueError, match="wall_mode"):
        DynamicObstacleCore(wall_mode="bounce")


def test_bad_arguments_name_the_field():
    """Bug caught: silent acceptance of impossible settings or reset options."""
    with pytest.raises(ValueError, match="obs_type"):
        DynamicObstacleCore(obs_type="pixels")
    with pytest.raises(ValueError, match="goal_tolerance"):
        DynamicObstacleCore(goal_tolerance=0.2)
    with pytest.raises(ValueError, match="obstacle_speed"):
        DynamicObstacleCore(obstacle_speed=(0.03, 0.01))
    with pytest.raises(ValueError, match="reward_weights"):
        DynamicObstacleCore(reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="gray_levels"):
        DynamicObstacleCore(gray_levels={"robot": 0})  # same as the wall
    c = DynamicObstacleCore()
    with pytest.raises(ValueError, match="unknown reset option"):
        c.reset_envs(ONE, RNG, {"goal": (0.5, 0.5)})
    with pytest.raises(ValueError, match="'start'"):
        c.reset_envs(ONE, RNG, {"start": (0.9, 0.1)})  # outside the passage
