"""What every agent shares: space checks, seeding, act(), learn() counting, checkpoints."""

import os
import pickle
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

import rlcore
from rlcore import DDPG, DQN, REINFORCE, TD3, CheckpointError

SMALL = {
    DQN: dict(hidden=(16,), learning_starts=50, batch_size=16, buffer_size=1000, train_freq=1),
    TD3: dict(
        actor_hidden=(16,), critic_hidden=(16,), learning_starts=50, batch_size=16, buffer_size=1000
    ),
    DDPG: dict(
        actor_hidden=(16,), critic_hidden=(16,), learning_starts=50, batch_size=16, buffer_size=1000
    ),
    REINFORCE: dict(hidden=(16,), value_hidden=(16,), batch_episodes=2),
}
ENV = {DQN: "CartPole-v1", REINFORCE: "CartPole-v1", TD3: "Pendulum-v1", DDPG: "Pendulum-v1"}


def make(cls, seed=0, env=None, **kw):
    return cls(env or gym.make(ENV[cls]), seed=seed, **{**SMALL[cls], **kw})


def weights(agent):
    return torch.cat([p.detach().flatten() for p in agent.policy.parameters()])


@pytest.mark.parametrize("cls", [TD3, DDPG])
def test_actor_critics_reject_discrete_actions(cls):
    with pytest.raises(TypeError, match=rf"{cls.algorithm} needs a Box action space, got Discrete"):
        cls(gym.make("CartPole-v1"))


def test_dqn_rejects_box_actions():
    with pytest.raises(TypeError, match="DQN needs a Discrete action space, got Box"):
        DQN(gym.make("Pendulum-v1"))


def test_dict_observation_rejected():
    env = gym.make("CartPole-v1")
    env = gym.wrappers.TransformObservation(
        env, lambda o: {"x": o}, gym.spaces.Dict({"x": env.observation_space})
    )
    with pytest.raises(TypeError, match="REINFORCE needs a Box observation space, got Dict"):
        REINFORCE(env)


def test_tau_out_of_range_names_tau():
    with pytest.raises(ValueError, match="tau"):
        TD3(gym.make("Pendulum-v1"), tau=1.5)


def test_unknown_override_is_rejected():
    with pytest.raises(TypeError, match="learnig_rate"):
        DQN("CartPole-v1", learnig_rate=1e-3)


def test_env_id_string_is_accepted():
    agent = DQN("CartPole-v1", seed=0)
    assert agent.env.spec.id == "CartPole-v1"


@pytest.mark.parametrize("cls", [DQN, TD3, DDPG, REINFORCE])
def test_same_seed_same_weights_and_training(cls):
    a, b, c = make(cls, seed=3), make(cls, seed=3), make(cls, seed=4)
    assert torch.equal(weights(a), weights(b))
    assert not torch.equal(weights(a), weights(c))
    a.learn(300)
    b.learn(300)
    assert torch.equal(weights(a), weights(b))
    assert [e["return"] for e in a.episodes] == [e["return"] for e in b.episodes]


def test_seeding_leaves_global_torch_rng_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    make(TD3, seed=5)
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("cls", [DQN, TD3, REINFORCE])
def test_act_single_and_batch(cls):
    agent = make(cls)
    env = gym.make(ENV[cls])
    obs, _ = env.reset(seed=0)
    single = agent.act(obs)
    batch = agent.act(np.stack([obs, obs, obs]))
    assert env.action_space.contains(np.asarray(single, dtype=env.action_space.dtype))
    assert len(batch) == 3
    np.testing.assert_array_equal(batch[0], single)
    with pytest.raises(ValueError, match="observation shape"):
        agent.act(np.zeros(7))


def test_learn_counts_across_calls_and_logs(tmp_path):
    agent = make(TD3, log_interval=100)
    agent.learn(250)
    agent.learn(150, log_dir=tmp_path)
    assert agent.num_timesteps == 400
    assert [row["timesteps"] for row in agent.history] == [100, 200, 300, 400]
    assert "critic_loss" in agent.history[-1] and "q_mean" in agent.history[-1]
    assert (tmp_path / "metrics.csv").read_text().startswith("timesteps,")
    assert len((tmp_path / "episodes.csv").read_text().splitlines()) == 1 + 2  # 2 episodes of 200


def _subnormal_survives() -> bool:
    return float(torch.tensor(1e-40) * 1.0) > 0.0  # 1e-40 is subnormal in float32


def test_learn_flushes_subnormals_only_while_it_runs():
    if not torch.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush subnormals")
    torch.set_flush_denormal(False)
    inside = []
    make(DQN).learn(3, callback=lambda a: inside.append(_subnormal_survives()))
    assert inside == [False, False, False]
    assert _subnormal_survives()  # PyTorch's default again
    make(DQN, flush_denormal=False).learn(
        2, callback=lambda a: inside.append(_subnormal_survives())
    )
    assert inside[3:] == [True, True]


def test_callback_can_stop_training():
    agent = make(TD3)
    agent.learn(1000, callback=lambda a: a.num_timesteps < 30)
    assert agent.num_timesteps == 30


def test_progress_bar_runs(capsys):
    make(DQN).learn(100, progress_bar=True)
    assert "steps/s" in capsys.readouterr().err


def test_checkpoint_every_writes_files(tmp_path):
    make(DQN).learn(100, log_dir=tmp_path, checkpoint_every=40)
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["step_40.pt", "step_80.pt"]
    with pytest.raises(ValueError, match="log_dir"):
        make(DQN).learn(10, checkpoint_every=5)


# --- checkpoints -------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [DQN, TD3, DDPG, REINFORCE])
def test_save_load_round_trip(cls, tmp_path):
    agent = make(cls)
    agent.learn(400)
    path = agent.save(tmp_path / "agent.pt")
    loaded = cls.load(path)
    assert type(loaded) is cls and loaded.config == agent.config
    assert loaded.num_timesteps == agent.num_timesteps
    obs = np.stack([gym.make(ENV[cls]).reset(seed=s)[0] for s in range(5)])
    np.testing.assert_array_equal(loaded.act(obs), agent.act(obs))
    assert type(rlcore.load(path)) is cls
    saved, back = agent.state_dict()["tensors"], loaded.state_dict()["tensors"]
    assert saved.keys() == back.keys()
    for name, tensors in saved.items():
        for (k, v), w in zip(tensors.items(), back[name].values(), strict=True):
            assert torch.equal(v, w), (name, k)


def test_target_networks_keep_their_lag(tmp_path):
    """Bug caught: targets that never move (they would still differ from the online net)
    or that track it exactly, and a load that does not restore them."""
    agent = make(TD3)
    initial = torch.cat([p.flatten() for p in agent.critic_target.parameters()]).clone()
    agent.learn(300)
    online = torch.cat([p.flatten() for p in agent.critic.parameters()])
    target = torch.cat([p.flatten() for p in agent.critic_target.parameters()])
    assert not torch.equal(online, target)
    assert not torch.equal(target, initial)  # the targets did move
    loaded = TD3.load(agent.save(tmp_path / "a.pt"))
    assert torch.equal(target, torch.cat([p.flatten() for p in loaded.critic_target.parameters()]))


@pytest.mark.parametrize("cls", [DQN, TD3, DDPG, REINFORCE])
def test_exact_resume_with_buffer(cls, tmp_path):
    # Pendulum episodes are 200 steps: 600 is an episode boundary. CartPole episodes end
    # anywhere, so REINFORCE/DQN check at the end of whole update batches / episodes.
    n = 600
    straight = make(cls, seed=11)
    straight.learn(2 * n)
    first = make(cls, seed=11)
    first.learn(n)
    if cls is DQN:  # run on to the end of the current CartPole episode
        first.learn(10_000, callback=lambda a: not a._get_stepper().at_episode_boundary)
    path = first.save(tmp_path / "resume.pt", include_buffer=True)
    resumed = cls.load(path)
    resumed.learn(2 * n - first.num_timesteps)
    if cls is DQN:
        straight = make(cls, seed=11)
        straight.learn(resumed.num_timesteps)
    assert resumed.num_timesteps == straight.num_timesteps
    assert torch.equal(weights(resumed), weights(straight))
    assert [e["return"] for e in resumed.episodes] == [e["return"] for e in straight.episodes]


def test_wrong_algorithm_is_refused(tmp_path):
    path = make(DQN).save(tmp_path / "dqn.pt")
    with pytest.raises(CheckpointError, match=r"dqn\.pt.*DQN.*TD3"):
        TD3.load(path)


def test_truncated_file_is_refused(tmp_path):
    path = make(DQN).save(tmp_path / "full.pt")
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt.*truncated or corrupt"):
        DQN.load(cut)


def test_foreign_file_is_refused(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match=r"other\.pt.*not an rlcore checkpoint"):
        rlcore.load(path)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match=r"notes\.pt"):
        rlcore.load(text)


@pytest.mark.parametrize(
    "write",
    [
        lambda path: path.write_bytes(np.random.default_rng(0).bytes(4096)),
        lambda path: path.write_bytes(pickle.dumps([1, 2, 3])),
        lambda path: torch.save([1, 2, 3], path),
        lambda path: zipfile.ZipFile(path, "w").close(),
    ],
    ids=["random-bytes", "plain-pickle", "torch-save-list", "empty-zip"],
)
def test_non_checkpoint_file_is_called_that(write, tmp_path):
    """Bug caught: a file that is no checkpoint at all was reported as carrying code
    ("objects other than tensors") or as a damaged checkpoint."""
    path = tmp_path / "x.pt"
    write(path)
    with pytest.raises(CheckpointError, match=r"x\.pt: not an rlcore checkpoint") as err:
        rlcore.load(path)
    assert "other than tensors" not in str(err.value)
    assert "truncated" not in str(err.value)


def test_algorithms_register_by_name(tmp_path):
    """Bug caught: loading by a hand-kept table of classes that a new algorithm (or a
    renamed one) is missing from; two classes claiming one name."""
    from rlcore.agent import Agent
    from rlcore.off_policy import OffPolicyAgent

    assert {n: Agent.registry[n] for n in ("DQN", "DDPG", "TD3", "REINFORCE")} == {
        "DQN": DQN,
        "DDPG": DDPG,
        "TD3": TD3,
        "REINFORCE": REINFORCE,
    }
    assert type(Agent.load(make(DQN).save(tmp_path / "d.pt"))) is DQN
    pg = make(REINFORCE).save(tmp_path / "r.pt")
    with pytest.raises(CheckpointError, match=r"r\.pt: unknown algorithm 'REINFORCE' for Off"):
        OffPolicyAgent.load(pg)
    with pytest.raises(TypeError, match="already registered"):
        type("NotTD3", (DDPG,), {"algorithm": "TD3"})


def test_state_dict_round_trip_in_memory():
    """Bug caught: a subclass's own state (DQN's target-update count, the off-policy
    round counter) left out of state_dict(), so a restored agent trains differently."""
    agent = make(DQN, seed=3, target_update_interval=100)
    agent.learn(300)
    agent.learn(10_000, callback=lambda a: not a._get_stepper().at_episode_boundary)
    twin = make(DQN, seed=3, target_update_interval=100)
    twin.load_state_dict(agent.state_dict(include_buffer=True))
    assert twin.state_dict()["meta"]["counters"] == agent.state_dict()["meta"]["counters"]
    assert twin._target_updates == agent._target_updates > 0
    agent.learn(200)
    twin.learn(200)
    assert torch.equal(weights(agent), weights(twin))


class _Exploit:
    def __reduce__(self):
        return (os.system, (f"touch {os.environ['RLCORE_PWNED']}",))


def test_pickled_payload_is_refused_without_running(tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    monkeypatch.setenv("RLCORE_PWNED", str(marker))
    path = make(DQN).save(tmp_path / "agent.pt")
    # Rewrite the archive's data.pkl with a payload that runs a shell command when unpickled.
    evil = tmp_path / "evil.pt"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(evil, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename.endswith("data.pkl"):
                data = pickle.dumps({"format": "rlcore-checkpoint", "x": _Exploit()}, protocol=2)
            dst.writestr(item, data)
    with pytest.raises(CheckpointError, match=r"evil\.pt.*refused"):
        rlcore.load(evil)
    assert not marker.exists()


def test_crash_mid_write_keeps_previous_file(tmp_path, monkeypatch):
    agent = make(DQN)
    path = agent.save(tmp_path / "agent.pt")
    before = path.read_bytes()
    agent.learn(100)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt, match="power cut"):
        agent.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert DQN.load(path).num_timesteps == 0
    assert [p.name for p in tmp_path.iterdir()] == ["agent.pt"]  # no temp file left


def test_agent_streams_are_independent_of_the_env_stream():
    agent = make(TD3, seed=7)
    env_rng = np.random.Generator(np.random.PCG64(7))  # what env.reset(seed=7) uses
    assert not np.allclose(agent.rng.uniform(size=4), env_rng.uniform(size=4))
    other = make(TD3, seed=7)
    assert not np.allclose(other.rng.uniform(size=4), other.act_rng.uniform(size=4))


def test_stochastic_act_does_not_shift_training(tmp_path):
    a, b = make(TD3, seed=2), make(TD3, seed=2)
    obs = np.zeros((5, 3), np.float32)
    a.act(obs, deterministic=False)  # outside learn(): must not touch the training streams
    a.learn(300)
    b.learn(300)
    assert torch.equal(weights(a), weights(b))


def test_reload_keeps_time_limit_and_vector_env(tmp_path):
    agent = make(TD3, env=gym.make("Pendulum-v1", max_episode_steps=50))
    loaded = TD3.load(agent.save(tmp_path / "a.pt"))
    assert loaded.env.spec.max_episode_steps == 50
    vec = gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync")
    agent = make(TD3, env=vec)
    loaded = TD3.load(agent.save(tmp_path / "v.pt"))
    assert loaded.num_envs == 2


def test_unregistered_env_id_is_refused_without_importing(tmp_path, monkeypatch):
    import json

    path = make(DQN).save(tmp_path / "a.pt")
    blob = torch.load(path, weights_only=True)
    meta = json.loads(blob["meta"])
    meta["env"]["id"] = "this:CartPole-v1"  # would import the module `this` if made
    blob["meta"] = json.dumps(meta)
    torch.save(blob, tmp_path / "b.pt")
    imported = []
    monkeypatch.setattr("builtins.__import__", _spy_import(imported))
    with pytest.raises(CheckpointError, match=r"not a registered Gymnasium id"):
        rlcore.load(tmp_path / "b.pt")
    monkeypatch.undo()
    assert "this" not in imported


def _spy_import(seen):
    import builtins

    real = builtins.__import__

    def spy(name, *args, **kwargs):
        seen.append(name)
        return real(name, *args, **kwargs)

    return spy


def test_set_env_needs_the_same_number_of_envs():
    agent = make(TD3)
    with pytest.raises(ValueError, match="num_envs=4"):
        agent.set_env(gym.make_vec("Pendulum-v1", num_envs=4, vectorization_mode="sync"))


def test_evaluate_splits_episodes_over_vector_envs():
    vec = gym.make_vec("CartPole-v1", num_envs=3, vectorization_mode="sync")
    result = rlcore.evaluate(make(DQN), vec, n_episodes=7, seed=0)
    assert len(result.returns) == 7 and len(result.infos) == 7
