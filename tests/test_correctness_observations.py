"""Observations the loops keep must be copies: an env may write every step into one array.

Gymnasium's `SyncVectorEnv(copy=False)` returns the same array object on every step (and so
may any env that hands out an internal buffer). Kept by reference, every stored transition
silently becomes (s', a, r, s').
"""

import gymnasium as gym
import numpy as np

from rlcore import DQN, REINFORCE
from rlcore.reinforce import EpisodeBuffer


class SharedBufferObs(gym.Wrapper):
    """Returns one internal array, overwritten in place at every reset and step."""

    def __init__(self, env):
        super().__init__(env)
        self._buf = np.zeros(env.observation_space.shape, dtype=env.observation_space.dtype)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._buf[:] = obs
        return self._buf, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._buf[:] = obs
        return self._buf, reward, terminated, truncated, info


def _no_copy_vec(n=2):
    return gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * n, copy=False)


def _stored_obs_pairs(agent):
    b = agent.buffer
    data = b._data[: len(b)]
    return data[:, : b.obs_size], data[:, b.obs_size + b.action_size + 2 :]


def test_dqn_stores_distinct_obs_and_next_obs_with_a_no_copy_vector_env():
    # Bug: the stepper kept the env's array, so obs and next_obs of every row were one array.
    agent = DQN(_no_copy_vec(), seed=0, learning_starts=10_000, buffer_size=1000)
    agent.learn(200)
    obs, next_obs = _stored_obs_pairs(agent)
    same = (obs == next_obs).all(dim=1).float().mean().item()
    assert same == 0.0, f"{same:.0%} of stored rows have obs == next_obs"


def test_dqn_stores_distinct_obs_with_an_env_returning_its_internal_buffer():
    agent = DQN(SharedBufferObs(gym.make("CartPole-v1")), seed=0, learning_starts=10_000)
    agent.learn(100)
    obs, next_obs = _stored_obs_pairs(agent)
    assert (obs == next_obs).all(dim=1).sum().item() == 0
    # Consecutive rows chain within an episode: row t's next_obs is row t+1's obs.
    assert np.allclose(next_obs[0].numpy(), obs[1].numpy())


def test_reinforce_batch_keeps_every_observation_with_a_no_copy_vector_env():
    # Bug: the episode buffer stored views of the env's array (2 distinct rows out of 54).
    agent = REINFORCE(_no_copy_vec(), seed=0)
    batch = agent.collect_episodes(4)
    obs = batch.obs.numpy()
    assert len(np.unique(obs, axis=0)) == len(obs)


def test_episode_buffer_copies_the_rows_it_keeps():
    buffer = EpisodeBuffer(num_envs=1, gamma=1.0)
    obs = np.zeros((1, 2), dtype=np.float32)
    valid = np.ones(1, dtype=bool)
    for t in range(3):
        obs[:] = t  # the caller reuses its array
        buffer.add(obs, np.zeros((1,), dtype=np.int64), np.ones(1), valid)
    buffer.finish(0)
    assert buffer.take("cpu").obs[:, 0].tolist() == [0.0, 1.0, 2.0]
