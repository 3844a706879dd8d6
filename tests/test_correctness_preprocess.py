"""Only image observations are scaled by 1/255 (Stable-Baselines3's `is_image_space` rule)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcore import DQN
from rlcore.agent import is_image_space


class Uint8Env(gym.Env):
    """Observations are uint8 of a given space; the values are the step count."""

    def __init__(self, space: gym.spaces.Box):
        self.observation_space = space
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.full(self.observation_space.shape, 7, dtype=np.uint8), {}

    def step(self, action):
        self.t += 1
        obs = np.full(self.observation_space.shape, 7 + self.t, dtype=np.uint8)
        return obs, 0.0, False, self.t >= 5, {}


COUNTS = gym.spaces.Box(0, 255, (4,), dtype=np.uint8)  # e.g. counts: not an image
IMAGE = gym.spaces.Box(0, 255, (6, 6, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("space", "expected"),
    [
        (COUNTS, False),
        (IMAGE, True),
        (gym.spaces.Box(0, 10, (6, 6, 3), dtype=np.uint8), False),  # not the 0..255 range
        (gym.spaces.Box(0, 255, (6, 6), dtype=np.uint8), False),  # 2-d: SB3 says no
        (gym.spaces.Box(0, 255, (6, 6, 3), dtype=np.float32), False),
    ],
)
def test_is_image_space_follows_sb3(space, expected):
    assert is_image_space(space) is expected


def test_non_image_uint8_observations_are_not_divided_by_255():
    # Bug: every uint8 Box was divided by 255, so a count of 7 reached the net as 0.027.
    agent = DQN(Uint8Env(COUNTS), seed=0, learning_starts=10, buffer_size=100, batch_size=4)
    x = agent.obs_to_tensor(np.full((1, 4), 7, dtype=np.uint8))
    assert x.dtype == torch.float32 and x.tolist() == [[7.0] * 4]
    agent.learn(20)  # through the replay buffer's uint8 storage too
    batch = agent.buffer.sample(8)
    assert agent.preprocess(batch.obs).min().item() >= 7.0


def test_image_observations_are_scaled_to_unit_range():
    agent = DQN(Uint8Env(IMAGE), seed=0, learning_starts=10, buffer_size=100)
    x = agent.obs_to_tensor(np.full((1, 6, 6, 3), 255, dtype=np.uint8))
    assert x.shape == (1, 108) and torch.all(x == 1.0)
