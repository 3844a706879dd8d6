"""Config validation and JSON round trips."""

import pytest

from rlcore.config import (
    DDPGConfig,
    DQNConfig,
    REINFORCEConfig,
    TD3Config,
    schedule_value,
)


@pytest.mark.parametrize("cls", [DQNConfig, TD3Config, DDPGConfig, REINFORCEConfig])
def test_json_round_trip(cls):
    config = cls()
    assert cls.from_json(config.to_json()) == config


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (TD3Config, "tau", 1.5),
        (TD3Config, "tau", 0.0),
        (TD3Config, "gamma", -0.1),
        (TD3Config, "actor_lr", -1e-3),
        (TD3Config, "policy_delay", 0),
        (TD3Config, "noise_type", "pink"),
        (DQNConfig, "learning_rate", 0.0),
        (DQNConfig, "exploration_schedule", ((100, 1.0), (10, 0.1))),
        (DQNConfig, "exploration_schedule", ((0, 1.5),)),
        (DQNConfig, "hidden", (64, -1)),
        (DQNConfig, "batch_size", 2.5),
        (REINFORCEConfig, "baseline", "median"),
        (REINFORCEConfig, "batch_episodes", 0),
    ],
)
def test_bad_value_names_the_field(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_batch_larger_than_buffer():
    with pytest.raises(ValueError, match="batch_size"):
        TD3Config(batch_size=200, buffer_size=100)


def test_replace_unknown_field_is_a_type_error():
    with pytest.raises(TypeError, match="not_a_field"):
        TD3Config().replace(not_a_field=1)


def test_lists_become_tuples():
    config = TD3Config(actor_hidden=[32, 32])
    assert config.actor_hidden == (32, 32)


def test_schedule_is_piecewise_linear():
    schedule = ((0, 1.0), (100, 0.1), (200, 0.01))
    assert schedule_value(schedule, -5) == 1.0
    assert schedule_value(schedule, 50) == pytest.approx(0.55)
    assert schedule_value(schedule, 150) == pytest.approx(0.055)
    assert schedule_value(schedule, 10_000) == pytest.approx(0.01)


def test_paper_defaults():
    td3, ddpg, dqn = TD3Config(), DDPGConfig(), DQNConfig()
    assert (td3.policy_delay, td3.target_policy_noise, td3.target_noise_clip) == (2, 0.2, 0.5)
    assert (td3.n_critics, td3.tau, td3.batch_size) == (2, 0.005, 100)
    # DDPG's defaults are SB3's (tests/test_correctness_ddpg.py); the paper's are a preset.
    assert (ddpg.n_critics, ddpg.policy_delay, ddpg.tau, ddpg.noise_type) == (
        1,
        1,
        0.005,
        "gaussian",
    )
    paper = DDPGConfig.lillicrap2016()
    assert (paper.n_critics, paper.policy_delay, paper.tau, paper.noise_type) == (1, 1, 0.001, "ou")
    assert dqn.double is True
