"""Exact resume: a checkpoint with include_buffer=True holds every RNG stream.

Before: `agent.act_rng` (stochastic act() outside learn()) was not saved, and an
AsyncVectorEnv's sub-env generators were not either, so two loads of one checkpoint
continued differently.
"""

import gymnasium as gym
import numpy as np
import pytest

from rlcore import DDPG, DQN, REINFORCE

SMALL = {
    DQN: dict(hidden=(16,), learning_starts=20, batch_size=8, buffer_size=500),
    DDPG: dict(actor_hidden=(16,), critic_hidden=(16,), learning_starts=20, batch_size=8,
               buffer_size=500),
    REINFORCE: dict(hidden=(16,), value_hidden=(16,), batch_episodes=2),
}  # fmt: skip
ENV = {DQN: "CartPole-v1", DDPG: "Pendulum-v1", REINFORCE: "CartPole-v1"}


@pytest.mark.parametrize("cls", [DQN, DDPG, REINFORCE])
def test_stochastic_act_continues_after_load(cls, tmp_path):
    agent = cls(ENV[cls], seed=0, **SMALL[cls])
    agent.learn(60)
    obs = agent.observation_space.sample()
    for _ in range(5):
        agent.act(obs, deterministic=False)  # advance act_rng past its seeded start
    path = agent.save(tmp_path / "a.pt", include_buffer=True, allow_mid_episode=True)
    loaded = cls.load(path)
    expected = [agent.act(obs, deterministic=False) for _ in range(20)]
    got = [loaded.act(obs, deterministic=False) for _ in range(20)]
    np.testing.assert_array_equal(np.stack(got), np.stack(expected))


def _async_env():
    return gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="async")


def _continuation(path):
    env = _async_env()
    try:
        agent = DQN.load(path, env=env)
        agent.learn(100)
        return agent.buffer._data[: len(agent.buffer)].clone()
    finally:
        env.close()


def test_two_loads_of_an_async_vector_env_checkpoint_continue_identically(tmp_path):
    env = _async_env()
    try:
        agent = DQN(env, seed=0, **SMALL[DQN])
        agent.learn(60)
        with pytest.raises(ValueError, match=r"middle of an episode \(sub-env\(s\) \[0, 1\]"):
            agent.save(tmp_path / "async.pt", include_buffer=True)  # vector: never a boundary
        path = agent.save(tmp_path / "async.pt", include_buffer=True, allow_mid_episode=True)
        states = agent._get_stepper().rng_state()
    finally:
        env.close()
    assert len(states) == 2 and all(s is not None for s in states)  # one per sub-env
    first, second = _continuation(path), _continuation(path)
    assert first.shape == second.shape and bool((first == second).all())
