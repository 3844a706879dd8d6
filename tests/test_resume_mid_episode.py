"""Resume mid-episode: exact at an episode boundary, refused elsewhere unless asked for.

The env's own state (physics, time-limit counter) is not in a checkpoint, so a run saved
in the middle of an episode cannot retrace the uninterrupted one. Before: save() only
warned, and the resumed run silently diverged: the env restarted its episode while the OU
noise kept its mid-episode state, and REINFORCE dropped its unfinished vector-env episodes.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcore import DDPG, REINFORCE

OU = dict(noise_type="ou", actor_hidden=(16,), critic_hidden=(16,), learning_starts=50,
          batch_size=8, buffer_size=2000)  # fmt: skip


def _weights(agent):
    return torch.cat([p.detach().flatten() for p in agent.policy.parameters()])


def test_ou_noise_mid_episode_save_is_refused_naming_the_step(tmp_path):
    """Bug caught: a mid-episode save with a non-zero OU state written with a warning only."""
    agent = DDPG("Pendulum-v1", seed=0, **OU)
    agent.learn(250)  # Pendulum episodes are 200 steps: step 50 of the second one
    assert np.abs(agent.noise.state).max() > 0  # the state a resume would carry
    assert not agent.at_episode_boundary
    with pytest.raises(
        ValueError,
        match=r"middle of an episode \(sub-env\(s\) \[0\] at episode step\(s\) \[50\]\).*allow_mid_episode=True",
    ):
        agent.save(tmp_path / "a.pt", include_buffer=True)
    assert not (tmp_path / "a.pt").exists()
    agent.save(tmp_path / "weights.pt")  # weights only: not a resume, always allowed


def test_ou_noise_resume_at_an_episode_boundary_is_exact(tmp_path):
    """Bug caught: any OU or RNG state missing from the checkpoint (resumed weights and
    episode returns differ from an uninterrupted run's)."""
    straight = DDPG("Pendulum-v1", seed=3, **OU)
    straight.learn(600)
    first = DDPG("Pendulum-v1", seed=3, **OU)
    first.learn(400)
    assert first.at_episode_boundary
    resumed = DDPG.load(first.save(tmp_path / "a.pt", include_buffer=True))
    resumed.learn(200)
    assert torch.equal(_weights(resumed), _weights(straight))
    assert [e["return"] for e in resumed.episodes] == [e["return"] for e in straight.episodes]


def test_allowed_mid_episode_resume_restarts_the_episode_with_zero_ou_noise(tmp_path):
    """Bug caught: the mid-episode OU state carried into the restarted episode (noise of an
    episode the env no longer plays)."""
    agent = DDPG("Pendulum-v1", seed=0, **OU)
    agent.learn(250)
    path = agent.save(tmp_path / "a.pt", include_buffer=True, allow_mid_episode=True)
    loaded = DDPG.load(path)
    assert np.all(loaded.noise.state == 0)
    loaded.learn(200)  # a full fresh episode: 200 more steps end it
    assert loaded.episodes[-1]["length"] == 200 and loaded.num_timesteps == 450


def test_reinforce_vector_env_save_is_refused_while_episodes_run(tmp_path):
    """A vector env always has episodes in progress: REINFORCE's unfinished ones are not in
    the checkpoint. Bug caught: that loss accepted silently."""
    env = gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync")
    agent = REINFORCE(env, seed=0, hidden=(16,), value_hidden=(16,), batch_episodes=2)
    agent.learn(50)
    assert any(agent.episode_buffer.open)  # unfinished steps a resume would lose
    with pytest.raises(
        ValueError,
        match=r"middle of an episode \(sub-env\(s\) \[0, 1\]|middle of an episode \(sub-env\(s\) \[[01]\]",
    ):
        agent.save(tmp_path / "r.pt", include_buffer=True)
    path = agent.save(tmp_path / "r.pt", include_buffer=True, allow_mid_episode=True)
    loaded = REINFORCE.load(
        path, env=gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync")
    )
    assert not any(loaded.episode_buffer.open)  # restarted: nothing half-done carried over
    loaded.learn(50)
    assert loaded.num_timesteps >= agent.num_timesteps + 50
