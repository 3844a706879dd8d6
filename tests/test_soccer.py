"""SoccerNav (envs/soccer.py): geometry, rewards, episodes, gymnasium/SB3 compatibility, viewer."""

import subprocess
import sys
import warnings
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from envs.soccer import (
    FORWARD,
    LEFT,
    NO_OBSTACLE_DIST,
    PAPER_MIN_COS,
    PAPER_MIN_DIST,
    RIGHT,
    SHAPED_DEFAULTS,
    SoccerNavCore,
    SoccerViewer,
    first_entry,
    greedy_action,
    paper_reward,
    segment_point_distance,
    shaped_reward,
    wrap_angle,
)

ENV_ID = "rlcore/SoccerNav-v0"
ONE = np.ones(1, dtype=bool)


def make_core(start, goal, obstacles=(), **kwargs):
    """A one-env core with a pinned episode."""
    core = SoccerNavCore(1, **kwargs)
    opts = {"start": start, "goal": goal, "obstacles": list(obstacles)}
    core.reset_envs(ONE, np.random.default_rng(0), opts)
    return core


def step(core, action):
    return core.step(np.array([action]), np.random.default_rng(0))


# ---------------------------------------------------------------- geometry
def test_wrap_angle_is_half_open_at_pi():
    """pi and -pi both map to -pi (the [-pi, pi) convention), 3 pi too."""
    np.testing.assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.5]), [-np.pi] * 3 + [0.5])


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a):
    """Wrapped angles lie in [-pi, pi) and differ from the input by a multiple of 2 pi."""
    w = float(wrap_angle(a))
    assert -np.pi <= w < np.pi
    assert abs(np.sin(w) - np.sin(a)) < 1e-9 and abs(np.cos(w) - np.cos(a)) < 1e-9


def test_segment_point_distance_hand_cases():
    """Closest point inside the segment, and clamped at either end."""
    p0, p1 = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    q = np.array([[0.5, 0.3], [-0.4, 0.3], [1.3, 0.4]])
    np.testing.assert_allclose(segment_point_distance(p0, p1, q), [0.3, 0.5, 0.5])


def test_first_entry_hand_cases():
    """Entry parameter of a segment into a disk: through it, starting inside, missing it."""
    p0, d = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    c = np.array([[0.5, 0.0], [0.0, 0.05], [0.5, 0.5], [-0.5, 0.0]])
    np.testing.assert_allclose(first_entry(p0, d, c, 0.1), [0.4, 0.0, np.inf, np.inf])


coord = st.floats(-3.0, 3.0)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(coord, coord, coord, coord, coord, coord)
def test_first_entry_agrees_with_segment_distance(x0, y0, dx, dy, cx, cy):
    """The segment enters the 0.2 m disk iff its distance to the centre is <= 0.2, and the
    entry point lies on the circle (or is the start, when that is inside)."""
    p0, d, c = np.array([x0, y0]), np.array([dx, dy]), np.array([cx, cy])
    if np.hypot(dx, dy) < 1e-3:
        return
    t = float(first_entry(p0, d, c, 0.2))
    dist = float(segment_point_distance(p0, p0 + d, c))
    if abs(dist - 0.2) > 1e-9:
        assert np.isfinite(t) == (dist < 0.2)
    if 0 < t <= 1:
        assert abs(np.hypot(*(p0 + t * d - c)) - 0.2) < 1e-6


def test_observation_hand_computed():
    """Robot at the origin facing +y: target at (1, 1) is 45 deg to the right; the nearest of
    two obstacles, (-0.5, 0), is 90 deg to the left at 0.5 m."""
    core = make_core((0, 0, np.pi / 2), (1, 1), [(-0.5, 0.0), (2.0, 2.0)], n_obstacles=1)
    np.testing.assert_allclose(
        core.observe()[0], [np.sqrt(2), -np.pi / 4, 0.5, np.pi / 2], rtol=1e-6
    )


def test_target_straight_behind_is_minus_pi():
    """A target exactly behind is at angle -pi, not +pi."""
    core = make_core((0, 0, 0.0), (-1, 0))
    assert core.observe()[0, 1] == np.float32(-np.pi)


def test_float32_angle_never_rounds_up_to_pi():
    """An angle just below pi must not become float32(pi) (> pi) in the observation."""
    core = make_core((0, 0, 0.0), (-1, 1e-9))
    angle = core.observe()[0, 1]
    assert angle < np.float32(np.pi), f"angle_t observed as {angle!r}, outside [-pi, pi)"


def test_no_obstacle_4d_observation_uses_sentinel():
    """4-d observation without any obstacle: dist_o = NO_OBSTACLE_DIST, angle_o = 0."""
    core = make_core((0, 0, 0.0), (1, 0), obs_with_obstacles=True)
    np.testing.assert_allclose(core.observe()[0, 2:], [NO_OBSTACLE_DIST, 0.0], rtol=1e-6)


def test_k_nearest_obstacles_hand_computed_sorted_and_padded():
    """observed_obstacles=3 with two obstacles, robot at the origin facing +y: the nearer
    (0, 1) straight ahead comes first although listed second, then (-2, 0) 90 deg to the
    left; the missing third reads (NO_OBSTACLE_DIST, 0). A wrong sort order, a padding with
    zeros (a phantom obstacle on the robot) or a shifted column would fail."""
    core = make_core(
        (0, 0, np.pi / 2), (0, 3), [(-2.0, 0.0), (0.0, 1.0)], n_obstacles=2, observed_obstacles=3
    )
    np.testing.assert_allclose(
        core.observe()[0],
        [3.0, 0.0, 1.0, 0.0, 2.0, np.pi / 2, NO_OBSTACLE_DIST, 0.0],
        rtol=1e-6,
        atol=1e-6,
    )


def test_k_nearest_default_is_the_papers_state_and_reward_uses_the_nearest():
    """observed_obstacles=1 (default) is the 4-d nearest-obstacle state; with k=3 the first
    pair is the same nearest obstacle and the shaped reward of a step is unchanged (its
    proximity term must keep using the nearest obstacle, not the k-th)."""
    obstacles = [(1.0, 0.6), (0.5, -0.25), (2.0, 1.0)]
    one = make_core((0, 0, 0.0), (3, 0), obstacles, n_obstacles=3)
    three = make_core((0, 0, 0.0), (3, 0), obstacles, n_obstacles=3, observed_obstacles=3)
    assert one.observe().shape == (1, 4) and three.observe().shape == (1, 8)
    np.testing.assert_array_equal(three.observe()[0, :4], one.observe()[0])
    dists = three.observe()[0, 2::2]
    assert np.all(np.diff(dists) >= 0), f"not nearest first: {dists}"
    np.testing.assert_allclose(step(three, FORWARD)[0], step(one, FORWARD)[0])


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 5), st.integers(1, 4), st.integers(0, 2**31 - 1))
def test_k_nearest_random_scenes_sorted_and_inside_the_space(n, k, seed):
    """Random scenes with n obstacles observed k at a time: distances ascending, exactly
    max(k - n, 0) padded pairs at the end, every observation inside the Box."""
    core = SoccerNavCore(4, n_obstacles=n, obs_with_obstacles=True, observed_obstacles=k)
    rng = np.random.default_rng(seed)
    core.reset_envs(np.ones(4, dtype=bool), rng, None)
    for _ in range(5):
        obs = core.observe()
        assert obs.shape == (4, 2 + 2 * k)
        assert all(core.single_observation_space.contains(o) for o in obs)
        dists = obs[:, 2::2]
        assert np.all(np.diff(dists, axis=1) >= 0)
        padded = dists == np.float32(NO_OBSTACLE_DIST)
        assert np.all(padded.sum(axis=1) == max(k - n, 0)), dists
        core.step(rng.integers(0, 3, 4), rng)


def test_k_nearest_check_env_and_bad_values():
    """check_env passes for the 8-d state (k = 3); k < 1 or a float is an error naming it."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, n_obstacles=(1, 2), observed_obstacles=3)
        assert env.observation_space.shape == (8,)
        check_env(env.unwrapped)
        env.close()
    for bad in (0, 2.0):
        with pytest.raises(ValueError, match="observed_obstacles"):
            SoccerNavCore(1, n_obstacles=1, observed_obstacles=bad)


def test_obstacle_range_reads_far_obstacles_as_missing():
    """obstacle_range=2: the obstacle 2.5 m away and the missing third both read (2, 0);
    the one at 1 m is observed as is; the Box's distance bound for obstacles is 2 and
    the reward (which sees every obstacle) is the same as without a range."""
    scene = ((0, 0, np.pi / 2), (0, 3), [(-2.5, 0.0), (0.0, 1.0)])
    core = make_core(*scene, n_obstacles=2, observed_obstacles=3, obstacle_range=2.0)
    np.testing.assert_allclose(
        core.observe()[0], [3.0, 0.0, 1.0, 0.0, 2.0, 0.0, 2.0, 0.0], atol=1e-6
    )
    space = core.single_observation_space
    np.testing.assert_array_equal(space.high[2::2], [2.0, 2.0, 2.0])
    assert space.contains(core.observe()[0])
    plain = make_core(*scene, n_obstacles=2, observed_obstacles=3)
    np.testing.assert_allclose(step(core, LEFT)[0], step(plain, LEFT)[0])
    with pytest.raises(ValueError, match="obstacle_range"):
        SoccerNavCore(1, n_obstacles=1, obstacle_range=0.0)


def test_greedy_controller_avoids_an_obstacle_ahead_that_is_not_the_nearest():
    """k = 2: the nearest obstacle is behind (ignored), the second is 0.4 m ahead slightly
    left: the controller turns right; with k = 1 it only sees the one behind and heads on."""
    obs2 = np.array([3.0, 0.0, 0.3, -3.0, 0.4, 0.1])
    assert greedy_action(obs2) == RIGHT
    assert greedy_action(obs2[:4]) == FORWARD


# ---------------------------------------------------------------- motion and events
def test_forward_and_turn_steps_follow_the_arc():
    """Forward: 0.1 m along the heading. Left/right: the exact arc of radius v / w = 0.5 m,
    heading +-0.2 rad."""
    core = make_core((0, 0, 0.0), (3, 0))
    step(core, FORWARD)
    np.testing.assert_allclose(core.pose(), [0.1, 0.0, 0.0], atol=1e-12)
    for action, sign in ((LEFT, 1), (RIGHT, -1)):
        core = make_core((0, 0, 0.0), (3, 0))
        step(core, action)
        expected = [0.5 * np.sin(0.2), sign * 0.5 * (1 - np.cos(0.2)), sign * 0.2]
        np.testing.assert_allclose(core.pose(), expected, atol=1e-12)


def test_success_when_the_path_passes_the_target_within_a_step():
    """Target 0.09 m beside the middle of the step's path: both end points are 0.103 m away,
    so a check at the end of the step alone would miss it."""
    core = make_core((0, 0, 0.0), (0.05, 0.09))
    _, terminated, info = step(core, FORWARD)
    assert terminated[0] and info["is_success"][0] and not info["collision"][0]
    core = make_core((0, 0, 0.0), (0.05, 0.11))
    _, terminated, info = step(core, FORWARD)
    assert not terminated[0] and not info["is_success"][0]


def test_collision_stops_the_robot_at_contact():
    """Obstacle 0.25 m ahead: contact (centres 0.18 m apart) at x = 0.07, in the first step."""
    core = make_core((0, 0, 0.0), (3, 0), [(0.25, 0.0)])
    _, terminated, info = step(core, FORWARD)
    assert terminated[0] and info["collision"][0] and not info["is_success"][0]
    np.testing.assert_allclose(core.pos[0], [0.07, 0.0], atol=1e-12)
    np.testing.assert_allclose(info["path_length"][0], 0.07, atol=1e-12)


def test_obstacle_out_of_reach_is_no_collision():
    """Obstacle 0.3 m ahead: the first step ends 0.2 m from it, no contact yet."""
    core = make_core((0, 0, 0.0), (3, 0), [(0.3, 0.0)])
    _, terminated, info = step(core, FORWARD)
    assert not terminated[0] and not info["collision"][0]


@pytest.mark.parametrize(
    ("goal_x", "obstacle_x", "outcome"),
    [(0.15, 0.26, "is_success"), (0.2, 0.26, "collision")],
)
def test_first_event_along_the_step_wins(goal_x, obstacle_x, outcome):
    """Target entered at t = 0.5 before contact at t = 0.8: success; target entered at
    t = 1.0 after contact at t = 0.8: collision."""
    core = make_core((0, 0, 0.0), (goal_x, 0.0), [(obstacle_x, 0.0)])
    _, terminated, info = step(core, FORWARD)
    assert terminated[0] and info[outcome][0]
    assert info["is_success"][0] != info["collision"][0]


def test_leaving_the_field_at_the_wall():
    """The robot's disk touches the wall at x = 5.2 - 0.09: out of bounds, stopped there."""
    core = make_core((5.05, 0.0, 0.0), (0, 0))
    _, terminated, info = step(core, FORWARD)
    assert terminated[0] and info["out_of_bounds"][0] and not info["collision"][0]
    np.testing.assert_allclose(core.pos[0], [5.11, 0.0], atol=1e-12)
    assert not info["is_success"][0]


# ---------------------------------------------------------------- rewards
def test_paper_reward_hand_cases():
    """r = dist_o cos(angle_t) / (dist_t cos(angle_o)), with the guards at 0.1."""
    got = paper_reward(
        np.array([2.0, 2.0, 2.0, 0.0, 2.0]),
        np.array([0.0, 0.0, 0.0, 0.0, np.pi]),
        np.array([1.0, 1.0, 1.0, 1.0, 1.0]),
        np.array([0.0, np.pi / 2, np.pi / 2 + 1e-3, 0.0, 0.0]),
    )
    np.testing.assert_allclose(got, [0.5, 5.0, -5.0, 10.0, -0.5], rtol=1e-9)
    np.testing.assert_allclose(paper_reward(np.array([4.0]), np.array([np.pi / 3])), [0.125])
    assert paper_reward(0.0, 0.0) == 1 / PAPER_MIN_DIST


@settings(derandomize=True, max_examples=300, deadline=None)
@given(
    st.floats(0.0, 13.0),
    st.floats(-10.0, 10.0),
    st.floats(0.0, 13.0),
    st.floats(-10.0, 10.0),
)
def test_paper_reward_finite_and_bounded_everywhere(dist_t, angle_t, dist_o, angle_o):
    """Including dist_t = 0 and cos(angle_o) = 0: |r| <= 13 / (0.1 * 0.1)."""
    r = float(paper_reward(dist_t, angle_t, dist_o, angle_o))
    assert np.isfinite(r)
    assert abs(r) <= 13.0 / (PAPER_MIN_DIST * PAPER_MIN_COS) + 1e-9


def test_paper_reward_in_env_matches_formula():
    """The env's "paper" reward is paper_reward of the next state's features."""
    core = make_core((0, 0, 0.3), (2, 1), [(-1.0, 1.0)], n_obstacles=1, reward="paper")
    reward, _, _ = step(core, LEFT)
    d_t, a_t, d_o, a_o = core.observe()[0].astype(np.float64)
    np.testing.assert_allclose(reward[0], paper_reward(d_t, a_t, d_o, a_o), rtol=1e-5)


def test_shaped_reward_hand_cases():
    """Facing the target: 0.1 m progress = +1.0; success adds 10; contact costs the full
    proximity penalty and -10."""
    w = SHAPED_DEFAULTS
    core = make_core((0, 0, 0.0), (2, 0))
    reward, _, _ = step(core, FORWARD)
    np.testing.assert_allclose(reward, [w["progress"] * 0.1], rtol=1e-9)
    got = shaped_reward(
        np.array([0.1, 0.0]),
        np.array([0.0, np.pi]),
        np.array([np.inf, 0.0]),
        np.array([True, False]),
        np.array([False, True]),
    )
    np.testing.assert_allclose(got, [1.0 + w["success"], -0.2 - 1.0 + w["failure"]])


# ---------------------------------------------------------------- gymnasium API
@pytest.mark.parametrize("reward", ["shaped", "paper"])
@pytest.mark.parametrize("n_obstacles", [0, 2])
def test_check_env(reward, n_obstacles):
    """gymnasium's checker (both render modes included), with warnings as errors."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, n_obstacles=n_obstacles, reward=reward)
        assert env.observation_space.shape == ((4,) if n_obstacles else (2,))
        check_env(env.unwrapped)
        env.close()


def test_obs_with_obstacles_switch():
    """obs_with_obstacles=False keeps the 2-d state with obstacles present, True forces 4-d."""
    assert gym.make(ENV_ID, n_obstacles=2, obs_with_obstacles=False).observation_space.shape == (2,)
    assert gym.make(ENV_ID, obs_with_obstacles=True).observation_space.shape == (4,)


def test_reset_options_honoured_and_validated():
    """start/goal/obstacles set the episode exactly; unknown keys and positions outside the
    walls are errors that name the option."""
    env = gym.make(ENV_ID, n_obstacles=3)
    opts = {"start": (1.0, -1.0, np.pi / 2), "goal": (1.0, 2.0), "obstacles": [(1.0, 0.0)]}
    obs, _ = env.reset(seed=0, options=opts)
    np.testing.assert_allclose(obs, [3.0, 0.0, 1.0, 0.0], atol=1e-6)
    core = env.unwrapped.core
    assert core.obstacles(0).tolist() == [[1.0, 0.0]]
    with pytest.raises(ValueError, match=r"unknown reset option.*'goals'"):
        env.reset(options={"goals": [(0, 0)]})
    with pytest.raises(ValueError, match="'start'"):
        env.reset(options={"start": (6.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match=r"'goal'.*shape"):
        env.reset(options={"goal": (1.0, 2.0, 3.0)})


def test_constructor_errors_name_the_kwarg():
    for kwargs, name in (
        ({"reward": "sparse"}, "reward"),
        ({"obstacle_placement": "grid"}, "obstacle_placement"),
        ({"n_obstacles": -1}, "n_obstacles"),
        ({"shaped_weights": {"bonus": 1}}, "shaped_weights"),
    ):
        with pytest.raises(ValueError, match=name):
            SoccerNavCore(1, **kwargs)


def test_random_episodes_respect_placement_rules():
    """Start and target in the 9 x 6 m play area, >= min_goal_distance apart; obstacles
    >= obstacle_clearance from both and not overlapping; "line" keeps them near the
    start-target segment, "uniform" does not."""
    near = {}
    for placement in ("line", "uniform"):
        core = SoccerNavCore(500, n_obstacles=3, obstacle_placement=placement)
        core.reset_envs(np.ones(500, dtype=bool), np.random.default_rng(1), None)
        for xy in (core.pos, core.goal, core.obstacles_xy.reshape(-1, 2)):
            assert np.all(np.abs(xy) <= [4.5, 3.0])
        assert np.all(np.hypot(*(core.goal - core.pos).T) >= core.min_goal_distance)
        obst = core.obstacles_xy
        for point in (core.pos, core.goal):
            assert np.all(np.hypot(*np.moveaxis(obst - point[:, None], -1, 0)) >= 0.5)
        for i, j in ((0, 1), (0, 2), (1, 2)):
            assert np.all(np.hypot(*(obst[:, i] - obst[:, j]).T) >= 0.18)
        seg = segment_point_distance(core.pos[:, None], core.goal[:, None], obst)
        near[placement] = np.mean(seg <= core.obstacle_offset + 1e-9)
    assert near["line"] > 0.9 and near["uniform"] < 0.5, near


def test_vector_env_autoreset_puts_final_obs_in_info():
    """Env 0 drives into the wall at step 1: terminated, its final obs in info["final_obs"],
    a fresh random episode in obs; envs 1-2 carry on. A 3-step time limit truncates."""
    venv = gym.make_vec(
        ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", max_episode_steps=3
    )
    starts = np.array([[5.05, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    venv.reset(seed=0, options={"start": starts, "goal": (-3.0, 0.0)})
    obs, _, terminated, truncated, info = venv.step(np.zeros(3, dtype=np.int64))
    assert terminated.tolist() == [True, False, False] and not truncated.any()
    assert info["out_of_bounds"].tolist() == [True, False, False]
    assert info["_final_obs"].tolist() == [True, False, False]
    np.testing.assert_allclose(info["final_obs"][0], [5.11 + 3.0, -np.pi], atol=1e-5)
    assert not np.allclose(obs[0], info["final_obs"][0])
    core = venv.unwrapped.core
    assert abs(core.pos[0, 0] - 5.11) > 1e-3 and core.steps[0] == 0
    for _ in range(2):
        obs, _, terminated, truncated, info = venv.step(np.zeros(3, dtype=np.int64))
    assert truncated[1:].all() and not terminated[1:].any()


def test_seeded_resets_are_reproducible():
    a = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", n_obstacles=2)
    b = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", n_obstacles=2)
    np.testing.assert_array_equal(a.reset(seed=7)[0], b.reset(seed=7)[0])


def test_greedy_controller_reaches_random_targets():
    """Without obstacles every target is reachable: the greedy controller succeeds in >= 95%
    of 200 random episodes (a geometry or event bug drops this far)."""
    venv = gym.make_vec(ENV_ID, num_envs=50, vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=0)
    done = success = 0
    while done < 200:
        obs, _, terminated, truncated, info = venv.step(np.array([greedy_action(o) for o in obs]))
        ended = terminated | truncated
        done += int(ended.sum())
        success += int(info["is_success"][ended].sum())
    assert success / done >= 0.95, f"greedy success {success}/{done}"


def test_rgb_render_draws_the_trail():
    env = gym.make(ENV_ID, n_obstacles=2, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (480, 640, 3) and first.dtype == np.uint8
    for _ in range(5):
        env.step(FORWARD)
    assert env.unwrapped.core.trail(0).shape == (6, 2)
    assert not np.array_equal(first, env.render())


def test_envs_soccer_imports_neither_rlcore_nor_matplotlib():
    """envs must not depend on rlcore (layering); matplotlib loads only when drawing."""
    code = "import sys, envs.soccer; print('rlcore' in sys.modules, 'matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ---------------------------------------------------------------- SB3 and the viewer
@pytest.mark.parametrize("algo", ["PPO", "DQN"])
def test_stable_baselines3_trains_unchanged(algo):
    """SB3 accepts the env as is and runs a few hundred steps (no learning threshold)."""
    import stable_baselines3 as sb3

    env = gym.make(ENV_ID, n_obstacles=1)
    if algo == "PPO":
        model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    else:
        model = sb3.DQN("MlpPolicy", env, learning_starts=50, buffer_size=1000, seed=0)
    model.learn(total_timesteps=300)
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(int(action))


def headless_viewer(**kwargs):
    figure = Figure()
    FigureCanvasAgg(figure)
    return SoccerViewer(figure=figure, **kwargs)


def click(viewer, button, x, y):
    viewer.on_click(SimpleNamespace(button=button, xdata=x, ydata=y))


def test_viewer_clicks_edit_target_and_obstacles():
    """Left click moves the target; right click adds an obstacle (not on the robot); middle
    click removes the one under the cursor only; clicks outside the axes are ignored."""
    viewer = headless_viewer(seed=0)
    core = viewer.core
    click(viewer, 1, 2.0, 1.0)
    np.testing.assert_allclose(core.goal[0], [2.0, 1.0])
    click(viewer, 3, -1.0, -1.0)
    click(viewer, 3, -2.0, 1.5)
    assert core.obstacles(0).tolist() == [[-1.0, -1.0], [-2.0, 1.5]]
    click(viewer, 3, *core.pos[0])
    assert len(core.obstacles(0)) == 2
    click(viewer, 2, 0.0, 0.0)
    assert len(core.obstacles(0)) == 2
    click(viewer, 2, -1.05, -0.97)
    assert core.obstacles(0).tolist() == [[-2.0, 1.5]]
    click(viewer, 1, None, None)
    np.testing.assert_allclose(core.goal[0], [2.0, 1.0])
    assert len(viewer.scene.obstacle_patches) == 1
    viewer.figure.canvas.draw()


def test_viewer_drives_with_any_callable_and_waits_at_the_target():
    """The policy is any act(obs); the trail grows per tick; once the target is reached
    the robot waits, and a new target click sets it going again."""
    seen = []

    def act(obs):
        seen.append(obs.shape)
        return greedy_action(obs)

    viewer = headless_viewer(act=act, seed=3)
    viewer.core.reset_envs(ONE, viewer.rng, {"start": (0, 0, 0), "goal": (0.95, 0.0)})
    viewer.trail = [viewer.core.pos[0].copy()]
    for _ in range(12):
        viewer.tick()
    assert viewer.waiting and viewer.counts["reached"] == 1
    assert len(viewer.trail) == 10 and seen[0] == (4,)  # 9 steps: entered at x = 0.85
    pos = viewer.core.pos[0].copy()
    viewer.tick()
    np.testing.assert_array_equal(viewer.core.pos[0], pos)
    click(viewer, 1, -1.0, 0.0)
    viewer.tick()
    assert not viewer.waiting and len(viewer.trail) == 11


def test_viewer_restarts_after_a_collision():
    viewer = headless_viewer(act=lambda obs: FORWARD, seed=0)
    viewer.core.reset_envs(
        ONE, viewer.rng, {"start": (0, 0, 0), "goal": (2.0, 0.0), "obstacles": [(0.25, 0.0)]}
    )
    viewer.tick()
    assert viewer.counts["collisions"] == 1 and len(viewer.trail) == 1
    np.testing.assert_allclose(viewer.core.goal[0], [2.0, 0.0])
    assert viewer.core.obstacles(0).tolist() == [[0.25, 0.0]]


def test_viewer_loads_an_rlcore_checkpoint(tmp_path):
    """experiments.soccer_viewer turns a saved agent into act(obs) with the matching
    observation setting (4-d here), and its actions drive the headless viewer."""
    import rlcore
    from experiments.soccer_viewer import load_policy

    agent = rlcore.REINFORCE(gym.make(ENV_ID, n_obstacles=1), seed=0, hidden=(7,))
    path = agent.save(tmp_path / "soccer_agent")
    act, settings = load_policy(str(path))
    assert settings == {"obs_with_obstacles": True, "observed_obstacles": 1}
    obs = np.array([1.0, 0.5, 2.0, -0.5], dtype=np.float32)
    assert act(obs) == int(agent.act(obs))
    viewer = headless_viewer(act=act, **settings)
    viewer.tick()
    assert len(viewer.trail) in (1, 2)  # moved one step, or restarted after a contact
    # A k = 3 policy (8-d state) gets a viewer that observes the 3 nearest obstacles.
    agent3 = rlcore.REINFORCE(
        gym.make(ENV_ID, n_obstacles=1, observed_obstacles=3), seed=0, hidden=(7,)
    )
    act3, settings3 = load_policy(str(agent3.save(tmp_path / "soccer_agent3")))
    assert settings3 == {"obs_with_obstacles": True, "observed_obstacles": 3}
    viewer3 = headless_viewer(act=act3, **settings3)
    assert viewer3.core.observe().shape == (1, 8)
    viewer3.tick()


def test_obstacle_count_range_is_drawn_per_episode():
    """n_obstacles=(1, 2): every episode has 1 or 2 obstacles, and both counts occur."""
    core = SoccerNavCore(200, n_obstacles=(1, 2))
    assert core.single_observation_space.shape == (4,)
    core.reset_envs(np.ones(200, dtype=bool), np.random.default_rng(0), None)
    counts = core.obstacle_active.sum(axis=1)
    assert set(counts.tolist()) == {1, 2}
    with pytest.raises(ValueError, match="n_obstacles"):
        SoccerNavCore(1, n_obstacles=(3, 1))
