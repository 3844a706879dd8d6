"""REINFORCE's returns-to-go, bootstrap at truncation and the `mean` baseline, on an env
whose rewards are known in advance (reward t + 1 at step t)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcore import REINFORCE


class Counter(gym.Env):
    """obs = [t, 1]; reward t + 1; terminates after `length` steps (never if None); a tuple
    of lengths is cycled through, one per episode."""

    observation_space = gym.spaces.Box(-100.0, 100.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, length: int | tuple[int, ...] | None = 3):
        self.lengths = length if isinstance(length, tuple) else (length,)
        self.episode = -1
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.length = self.lengths[self.episode % len(self.lengths)]
        self.t = 0
        return np.array([0.0, 1.0], np.float32), {}

    def step(self, action):
        reward = float(self.t + 1)
        self.t += 1
        terminated = self.length is not None and self.t >= self.length
        return np.array([self.t, 1.0], np.float32), reward, terminated, False, {}


def _returns_to_go(rewards, gamma, bootstrap=0.0):
    out, running = [], bootstrap
    for r in reversed(rewards):
        running = r + gamma * running
        out.append(running)
    return out[::-1]


@pytest.mark.parametrize("baseline", ["value", "mean", "none"])
def test_returns_to_go_of_terminated_episodes(baseline):
    """Bug caught: gamma ignored, returns summed forward instead of backward, bootstrapping
    a terminated episode, or steps stored out of order."""
    agent = REINFORCE(Counter((3, 2)), seed=0, gamma=0.9, baseline=baseline)
    batch = agent.collect_episodes(2)
    assert batch.n_episodes == 2
    expected = _returns_to_go([1.0, 2.0, 3.0], 0.9) + _returns_to_go([1.0, 2.0], 0.9)
    np.testing.assert_allclose(batch.returns.numpy(), expected, rtol=1e-6)  # 5.23 4.7 3 2.8 2
    np.testing.assert_array_equal(batch.obs[:, 0].numpy(), [0, 1, 2, 0, 1])
    assert batch.episode_returns == [6.0, 3.0]


def test_truncated_episode_bootstraps_with_value_of_last_next_obs():
    """Bug caught: no bootstrap at a time-limit truncation, or V taken at the wrong state."""
    env = gym.wrappers.TimeLimit(Counter(None), max_episode_steps=4)
    agent = REINFORCE(env, seed=0, gamma=0.8, baseline="value")
    with torch.no_grad():
        v_end = float(agent.value(torch.tensor([[4.0, 1.0]]))[0, 0])
    assert abs(v_end) > 1e-3  # the bootstrap is visible
    batch = agent.collect_episodes(1)
    expected = _returns_to_go([1.0, 2.0, 3.0, 4.0], 0.8, bootstrap=v_end)
    np.testing.assert_allclose(batch.returns.numpy(), expected, rtol=1e-5)


def test_truncated_episode_without_value_baseline_is_cut_short():
    """Bug caught: a bootstrap invented without a value function ("mean"/"none")."""
    env = gym.wrappers.TimeLimit(Counter(None), max_episode_steps=4)
    batch = REINFORCE(env, seed=0, gamma=0.8, baseline="mean").collect_episodes(1)
    np.testing.assert_allclose(batch.returns.numpy(), _returns_to_go([1, 2, 3, 4], 0.8))


def test_mean_baseline_policy_loss():
    """Bug caught: the mean baseline not subtracted, subtracted per episode instead of per
    batch, or the loss averaged over steps instead of summed and divided by episodes."""
    agent = REINFORCE(Counter((3, 2)), seed=0, gamma=0.9, baseline="mean")
    batch = agent.collect_episodes(2)
    losses = agent.losses(batch)
    with torch.no_grad():
        log_prob = agent.distribution(batch.obs).log_prob(batch.actions.long())
    g = batch.returns
    expected = -(log_prob * (g - g.mean())).sum() / 2
    torch.testing.assert_close(losses["policy_loss"].detach(), expected)
    assert "value_loss" not in losses
    # The test can tell the variants apart.
    assert not torch.isclose(expected, -(log_prob * g).sum() / 2)
    assert not torch.isclose(expected, -(log_prob * (g - g.mean())).mean())
    per_episode = torch.cat([g[:3] - g[:3].mean(), g[3:] - g[3:].mean()])
    assert not torch.isclose(expected, -(log_prob * per_episode).sum() / 2)
