"""Every rlcore env fuzzed with hypothesis: out-of-range, huge and NaN actions, and invalid
constructor arguments. No crash, no NaN observation or reward, and a ValueError naming the
env or the argument for what is invalid. Derandomized, so CI sees the same examples."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the rlcore/... ids)

ENV_IDS = [
    "rlcore/Chain-v0",
    "rlcore/Bandit-v0",
    "rlcore/LQR-v0",
    "rlcore/MaxBias-v0",
    "rlcore/LaunchVehicleAttitude-v0",
    "rlcore/RoboNav-Stage1-v0",
    "rlcore/RoboNav-Stage2-v0",
    "rlcore/RoboNav-Stage3-v0",
    "rlcore/RoboNav-Stage4-v0",
    "rlcore/SoccerNav-v0",
    "rlcore/DynamicObstacle-v0",
]
FUZZ = settings(
    derandomize=True,
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
_env_cache: dict[str, gym.Env] = {}


def _env(env_id: str) -> gym.Env:
    if env_id not in _env_cache:
        _env_cache[env_id] = gym.make(env_id).unwrapped  # no checker: we send bad actions
    return _env_cache[env_id]


def _finite(obs) -> bool:
    if isinstance(obs, dict):
        return all(_finite(v) for v in obs.values())
    return bool(np.all(np.isfinite(np.asarray(obs, dtype=np.float64))))


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=32)
_BIG = float(np.float32(1e30))
huge = st.floats(min_value=-_BIG, max_value=_BIG, width=32)


@pytest.mark.parametrize("env_id", ENV_IDS)
@FUZZ
@given(data=st.data())
def test_any_action_gives_finite_obs_or_a_clear_error(env_id, data):
    """Bug caught: an out-of-range action not clipped (NaN or huge state), a NaN action
    propagating into the observation, or a crash other than a ValueError naming the env."""
    env = _env(env_id)
    obs, _ = env.reset(seed=data.draw(st.integers(0, 2**16)))
    assert _finite(obs)
    space = env.action_space
    for _ in range(3):
        if isinstance(space, gym.spaces.Box):
            value = data.draw(st.one_of(huge, finite_or_not))
            action = np.full(space.shape, value, dtype=np.float32)
        else:
            action = data.draw(st.one_of(st.integers(-(2**40), 2**40), finite_or_not))
        if isinstance(space, gym.spaces.Box):
            valid = bool(np.all(np.isfinite(action)))
        else:  # an integer-valued number inside the space
            valid = bool(np.isfinite(action) and float(action).is_integer()) and space.contains(
                int(action)
            )
        try:
            obs, reward, terminated, truncated, _ = env.step(action)
        except ValueError as err:
            assert not valid, f"{env_id}: a valid action {action!r} was refused: {err}"
            assert "Core" in str(err) or "action" in str(err), str(err)
            env.reset(seed=0)
            continue
        assert valid or isinstance(space, gym.spaces.Box), f"{env_id}: took {action!r}"
        assert _finite(obs), f"{env_id}: non-finite observation after action {action!r}"
        assert np.isfinite(reward), f"{env_id}: non-finite reward after action {action!r}"
        if terminated or truncated:
            env.reset(seed=0)


INVALID = [
    (
        "rlcore/LaunchVehicleAttitude-v0",
        {"inertia": -1.0},
        r"inertia, max_torque and dt must be positive",
    ),
    (
        "rlcore/LaunchVehicleAttitude-v0",
        {"inertia": 0.0},
        r"inertia, max_torque and dt must be positive",
    ),
    (
        "rlcore/LaunchVehicleAttitude-v0",
        {"max_torque": float("nan")},
        r"inertia, max_torque and dt must be positive",
    ),
    (
        "rlcore/LaunchVehicleAttitude-v0",
        {"dt": 0.0},
        r"inertia, max_torque and dt must be positive",
    ),
    ("rlcore/RoboNav-Stage1-v0", {"stage": 7}, r"stage must be 1, 2, 3 or 4, got 7"),
    ("rlcore/RoboNav-Stage1-v0", {"stage": 0}, r"stage must be 1, 2, 3 or 4, got 0"),
    ("rlcore/RoboNav-Stage1-v0", {"lidar_noise": -1.0}, r"lidar_noise must be >= 0"),
    ("rlcore/RoboNav-Stage1-v0", {"frame_stack": 0}, r"frame_stack must be >= 1"),
    ("rlcore/RoboNav-Stage1-v0", {"action_type": "foo"}, r"action_type must be"),
    ("rlcore/LQR-v0", {"dim": 7}, r"dim must be one of \[1, 2\]"),
    ("rlcore/LQR-v0", {"action_bound": -1.0}, r"LQRCore needs action_bound > 0"),
    ("rlcore/LQR-v0", {"state_bound": 0.0}, r"LQRCore needs action_bound > 0"),
    ("rlcore/Chain-v0", {"n": 1}, r"n must be >= 2, got 1"),
    ("rlcore/Bandit-v0", {"std": -1.0}, r"std must be >= 0"),
    ("rlcore/MaxBias-v0", {"n_actions": 1}, r"n_actions must be >= 2"),
    ("rlcore/SoccerNav-v0", {"n_obstacles": -1}, r"n_obstacles must be a non-negative integer"),
    ("rlcore/SoccerNav-v0", {"n_obstacles": (3, 1)}, r"n_obstacles must be a non-negative integer"),
]


@pytest.mark.parametrize(("env_id", "kwargs", "message"), INVALID)
def test_invalid_constructor_argument_is_refused(env_id, kwargs, message):
    """Bug caught: an invalid argument accepted (an env that runs with negative inertia or
    an unknown stage) or refused deep inside (a Box or numpy error naming no argument)."""
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("rlcore/LaunchVehicleAttitude-v0", {"inertia": 1e-9}),
        ("rlcore/LaunchVehicleAttitude-v0", {"inertia": 1e9, "max_torque": 1e-6}),
        ("rlcore/LaunchVehicleAttitude-v0", {"dt": 10.0}),
        ("rlcore/LQR-v0", {"state_bound": 1e-3, "init_bound": 1e-3}),
        ("rlcore/RoboNav-Stage4-v0", {"lidar_noise": 10.0}),
        ("rlcore/Chain-v0", {"n": 500}),
    ],
)
def test_extreme_valid_arguments_keep_observations_finite(env_id, kwargs):
    """Bug caught: an overflow or division by a tiny parameter turning the state into NaN."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning is a bug here
        env = gym.make(env_id, **kwargs)
        env.reset(seed=0)
        for t in range(60):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            assert _finite(obs) and np.isfinite(reward), (env_id, kwargs, t)
            if terminated or truncated:
                env.reset(seed=t)
