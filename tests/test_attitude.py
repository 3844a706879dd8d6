"""LaunchVehicleAttitude-v0: the paper's Euler dynamics, reward units, failure model and API."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.attitude import LaunchVehicleAttitudeCore, actuator_effectiveness

ENV_ID = "rlcore/LaunchVehicleAttitude-v0"


def make_vec(n: int, **kwargs):
    return gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def euler_reference(theta0_rad, actions, inertia=1.0, max_torque=1.0, dt=0.1, eff=None):
    """The paper's update, written out: [theta, omega] += Ts [omega, tau / I]."""
    theta, omega, out = theta0_rad, 0.0, []
    for n, a in enumerate(actions):
        tau = max_torque * float(np.clip(a, -1, 1)) * (1.0 if eff is None else eff[n])
        theta, omega = theta + dt * omega, omega + dt * tau / inertia
        out.append((theta, omega, tau))
    return np.array(out)


@pytest.mark.parametrize(("inertia", "max_torque"), [(1.0, 1.0), (2.5, 0.4)])
def test_dynamics_equal_closed_form_euler(inertia, max_torque):
    env = gym.make(ENV_ID, inertia=inertia, max_torque=max_torque)
    obs, _ = env.reset(seed=0, options={"theta0_deg": -17.8})
    np.testing.assert_allclose(obs, [np.deg2rad(-17.8), 0.0], rtol=1e-6)
    actions = np.random.default_rng(1).uniform(-1, 1, 30)
    ref = euler_reference(np.deg2rad(-17.8), actions, inertia, max_torque)
    for a, (theta, omega, _) in zip(actions, ref, strict=True):
        obs, r, term, trunc, info = env.step(np.array([a], np.float32))
        a32 = float(np.float32(a))  # the adapter casts actions to the Box dtype
        np.testing.assert_allclose(info["torque"], max_torque * a32, rtol=1e-12)
        np.testing.assert_allclose(
            [info["theta_deg"], info["omega"]], [np.rad2deg(theta), omega], rtol=1e-6, atol=1e-9
        )
        np.testing.assert_allclose(obs, [theta, omega], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(r, -abs(np.rad2deg(theta)), rtol=1e-6)
        assert not term and not trunc and info["effectiveness"] == 1.0
    np.testing.assert_allclose(ref[:, 2], max_torque * actions, rtol=1e-12)


def test_constant_torque_matches_analytic_sum():
    # From rest at 0 with constant unit torque: omega_n = n Ts, theta_n = Ts^2 n(n-1)/2.
    core = gym.make(ENV_ID).unwrapped.core
    env = gym.make(ENV_ID)
    env.reset(seed=0, options={"theta0_deg": 0.0})
    for _ in range(10):
        env.step(np.ones(1, np.float32))
    np.testing.assert_allclose(core.dt, 0.1)
    state = env.unwrapped.core.state[0]
    np.testing.assert_allclose(state, [0.01 * 10 * 9 / 2, 1.0], rtol=1e-12)


def test_reward_units():
    deg, rad = gym.make(ENV_ID, reward_unit="deg"), gym.make(ENV_ID, reward_unit="rad")
    for env in (deg, rad):
        env.reset(seed=0, options={"theta0_deg": 10.0})
    _, r_deg, *_ = deg.step(np.zeros(1, np.float32))
    _, r_rad, *_ = rad.step(np.zeros(1, np.float32))
    # Zero torque from rest: theta stays at 10 deg.
    np.testing.assert_allclose(r_deg, -10.0, rtol=1e-12)
    np.testing.assert_allclose(r_rad, -np.deg2rad(10.0), rtol=1e-12)
    with pytest.raises(ValueError, match="reward_unit"):
        gym.make(ENV_ID, reward_unit="grad")


def test_episode_is_100_steps_truncated_and_reward_scale():
    env = gym.make(ENV_ID)
    env.reset(seed=0, options={"theta0_deg": 2.0})
    total = 0.0
    for n in range(100):
        _, r, term, trunc, _ = env.step(np.zeros(1, np.float32))
        total += r
        assert not term and trunc == (n == 99)
    # Holding 2 degrees for 10 s costs 200: the paper's "-200" level.
    np.testing.assert_allclose(total, -200.0, rtol=1e-9)


def test_initial_angles_uniform_in_20_degrees():
    venv = make_vec(5000)
    obs, _ = venv.reset(seed=0)
    deg = np.rad2deg(obs[:, 0])
    assert np.all(np.abs(deg) <= 20.0) and np.all(obs[:, 1] == 0.0)
    assert abs(deg.mean()) < 0.5 and abs(deg.std() - 40 / np.sqrt(12)) < 0.3


def test_check_env_and_render():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID).unwrapped)
        check_env(gym.make(ENV_ID, actuator_failure=True).unwrapped)
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0, options={"theta0_deg": 0.0})
    upright = env.render()
    env.reset(options={"theta0_deg": 30.0})
    tilted = env.render()
    assert upright.shape == (200, 200, 3) and upright.dtype == np.uint8
    assert not np.array_equal(upright, tilted), "the drawing follows the attitude"


def test_nan_action_raises_and_out_of_range_clipped():
    env = gym.make(ENV_ID)
    env.reset(seed=0, options={"theta0_deg": 0.0})
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan], np.float32))
    venv = make_vec(3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.array([[0.1], [np.nan], [0.2]], np.float32))
    env.reset(options={"theta0_deg": 0.0})
    *_, info = env.step(np.array([7.0], np.float32))
    assert info["torque"] == 1.0
    *_, info = env.step(np.array([-np.inf], np.float32))
    assert info["torque"] == -1.0


def test_failure_model_decays_as_documented():
    rate, floor, start = 0.5, 0.3, 2.0
    t = np.arange(0, 10, 0.1)
    e = actuator_effectiveness(t, rate, floor, start)
    np.testing.assert_allclose(e[t < start - 1e-9], 1.0)
    later = t >= start - 1e-9
    np.testing.assert_allclose(e[later], floor + (1 - floor) * np.exp(-rate * (t[later] - start)))
    assert np.all(np.diff(e) <= 0) and np.all(e >= floor)

    env = gym.make(
        ENV_ID, actuator_failure=True, failure_rate=rate, failure_floor=floor, failure_start=start
    )
    env.reset(seed=0, options={"theta0_deg": -5.0})
    actions = np.full(100, 0.8)
    effs, torques = [], []
    for a in actions:
        *_, info = env.step(np.array([a], np.float32))
        effs.append(info["effectiveness"])
        torques.append(info["torque"])
    expected = actuator_effectiveness(np.arange(100) * 0.1, rate, floor, start)
    np.testing.assert_allclose(effs, expected, rtol=1e-12)
    np.testing.assert_allclose(torques, 0.8 * expected, rtol=1e-6)
    ref = euler_reference(np.deg2rad(-5.0), actions, eff=expected)
    np.testing.assert_allclose(env.unwrapped.core.state[0], ref[-1, :2], rtol=1e-6)
    # The effectiveness clock restarts with each episode.
    env.reset(options={"theta0_deg": 0.0})
    *_, info = env.step(np.zeros(1, np.float32))
    assert info["effectiveness"] == 1.0


def test_vector_env_matches_single_env():
    n, steps = 4, 250  # 2.5 episodes: covers the same-step autoreset
    venv = make_vec(n, actuator_failure=True)
    obs_v, _ = venv.reset(seed=7)
    single = gym.make(ENV_ID, actuator_failure=True)
    obs_s, _ = single.reset(seed=7)
    np.testing.assert_array_equal(obs_v[0], obs_s)  # same seed, same first initial angle

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.2, 1.2, (steps, n, 1)).astype(np.float32)
    starts = np.rad2deg(venv.unwrapped.core.state[:, 0]).copy()
    traj_v = np.zeros((steps, n, 2))
    rew_v = np.zeros((steps, n))
    for t in range(steps):
        obs_v, r, term, trunc, info = venv.step(actions[t])
        ended = trunc | term
        traj_v[t] = np.where(ended[:, None], info["final_obs"] if ended.any() else 0, obs_v)
        rew_v[t] = r
        assert trunc.any() == ((t + 1) % 100 == 0) and not term.any()
    for i in range(n):
        # Replay env i's first episode in a single env pinned to the same start.
        single.reset(options={"theta0_deg": starts[i]})
        for t in range(100):
            obs_s, r, term, trunc, _ = single.step(actions[t, i])
            np.testing.assert_array_equal(obs_s, traj_v[t, i].astype(np.float32))
            assert r == rew_v[t, i]
        assert trunc


def test_pinned_reset_per_env():
    venv = make_vec(3)
    obs, _ = venv.reset(seed=0, options={"theta0_deg": np.array([-17.8, 0.0, 5.0])})
    np.testing.assert_allclose(np.rad2deg(obs[:, 0]), [-17.8, 0.0, 5.0], rtol=1e-6)
    with pytest.raises(
        ValueError, match=r"theta0_deg must be a scalar or have shape \(3,\), got \(2,\)"
    ):
        venv.reset(options={"theta0_deg": np.array([1.0, 2.0])})


@pytest.mark.parametrize("vector", [False, True])
def test_episode_steps_reaches_the_core_through_make_and_make_vec(vector):
    # gym.make(id, max_episode_steps=N) feeds Gymnasium's TimeLimit, not the core, which
    # would still truncate at 100: the 1000-step reading needs its own kwarg.
    env = make_vec(2, episode_steps=1000) if vector else gym.make(ENV_ID, episode_steps=1000)
    env.reset(seed=0)
    zero = np.zeros((2, 1) if vector else 1, np.float32)
    for n in range(1000):
        *_, trunc, _ = env.step(zero)
        assert np.all(trunc) == (n == 999) and (np.any(trunc) == (n == 999)), n
    assert env.unwrapped.core.max_episode_steps == 1000


def test_episode_steps_conflicts_and_bad_values_are_errors():
    with pytest.raises(ValueError, match="episode_steps"):
        gym.make(ENV_ID, episode_steps=0)
    with pytest.raises(ValueError, match="same setting"):
        LaunchVehicleAttitudeCore(episode_steps=1000, max_episode_steps=200)
    assert LaunchVehicleAttitudeCore(episode_steps=1000).max_episode_steps == 1000


def test_integral_observation_integrates_theta_dt_and_resets_per_episode():
    venv = make_vec(2, integral_obs=True, integral_scale=3.0)
    assert venv.single_observation_space.shape == (3,)
    obs, _ = venv.reset(seed=0, options={"theta0_deg": np.array([10.0, -4.0])})
    np.testing.assert_array_equal(obs[:, 2], 0.0)
    rng = np.random.default_rng(0)
    z = np.zeros(2)
    for n in range(250):  # 2.5 episodes: the same-step autoreset must zero z
        theta = venv.unwrapped.core.state[:, 0].copy()
        obs, _, _, trunc, info = venv.step(rng.uniform(-1, 1, (2, 1)).astype(np.float32))
        z = z + 0.1 * theta  # explicit Euler: the angle at the start of the step
        np.testing.assert_allclose(info["integral"], z, rtol=1e-12, atol=1e-15)
        assert trunc.all() == ((n + 1) % 100 == 0)
        if trunc.any():
            np.testing.assert_allclose(info["final_obs"][:, 2], 3.0 * z, rtol=1e-5, atol=1e-7)
            np.testing.assert_array_equal(obs[:, 2], 0.0)
            z = np.zeros(2)
        else:
            np.testing.assert_allclose(obs[:, 2], 3.0 * z, rtol=1e-5, atol=1e-7)
        assert venv.single_observation_space.contains(obs[0])
    single = gym.make(ENV_ID, integral_obs=True)
    single.reset(seed=0, options={"theta0_deg": 5.0})
    for _ in range(5):
        single.step(np.zeros(1, np.float32))
    obs, _ = single.reset(options={"theta0_deg": 5.0})
    assert obs[2] == 0.0, "z must restart at 0 with each episode"


def test_offset_penalty_adds_c_times_the_integral_in_reward_units():
    plain = gym.make(ENV_ID, integral_obs=True)
    pen = gym.make(ENV_ID, integral_obs=True, offset_penalty=0.5)
    for env in (plain, pen):
        env.reset(seed=0, options={"theta0_deg": 2.0})
    for n in range(1, 4):  # zero torque from rest: theta stays 2 deg, z = n Ts 2 deg
        _, r0, *_ = plain.step(np.zeros(1, np.float32))
        _, r1, *_ = pen.step(np.zeros(1, np.float32))
        np.testing.assert_allclose(r0, -2.0, rtol=1e-12)
        np.testing.assert_allclose(r1, -2.0 - 0.5 * n * 0.1 * 2.0, rtol=1e-12)
    with pytest.raises(ValueError, match="integral_obs"):
        gym.make(ENV_ID, offset_penalty=1.0)
    with pytest.raises(ValueError, match="integral_scale"):
        gym.make(ENV_ID, integral_obs=True, integral_scale=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID, integral_obs=True, offset_penalty=0.1).unwrapped)


def test_integral_clip_integrates_the_clamped_angle():
    # Anti-windup: from 10 deg with a 1 deg clamp, z grows by Ts * 1 deg per step, not 10.
    env = gym.make(ENV_ID, integral_obs=True, integral_clip_deg=1.0)
    env.reset(seed=0, options={"theta0_deg": 10.0})
    for n in range(1, 4):
        *_, info = env.step(np.zeros(1, np.float32))
        np.testing.assert_allclose(info["integral"], n * 0.1 * np.deg2rad(1.0), rtol=1e-12)
    env.reset(options={"theta0_deg": -0.5})  # inside the clamp: the plain integral
    *_, info = env.step(np.zeros(1, np.float32))
    np.testing.assert_allclose(info["integral"], 0.1 * np.deg2rad(-0.5), rtol=1e-12)
    with pytest.raises(ValueError, match="integral_clip_deg"):
        gym.make(ENV_ID, integral_obs=True, integral_clip_deg=0.0)
