"""rlcore.Population: members train as the single agents with their seeds would.

Each test names the bug it catches. The trajectories of a member and of the single agent
with its seed differ only by float summation order (batched matmuls over members), and
such differences grow along a trajectory (a rounded action becomes a different transition),
so trajectory comparisons use short budgets; the update itself is compared from one state.
"""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

import rlcore
from rlcore import DDPG, DQN, REINFORCE, TD3, Population
from rlcore.population import BatchedActorCritic

SMALL = dict(
    actor_hidden=(32, 32),
    critic_hidden=(32, 32),
    batch_size=32,
    learning_starts=100,
    buffer_size=5000,
    device="cpu",
)
STEPS = 200  # one Pendulum episode: ends at an episode boundary
DQN_SMALL = dict(hidden=(32, 32), learning_starts=100, buffer_size=5000, train_freq=1, device="cpu")
CASES = {  # algorithm -> (env id, settings, steps)
    TD3: ("Pendulum-v1", SMALL, STEPS),
    DDPG: ("Pendulum-v1", SMALL, STEPS),
    DQN: ("CartPole-v1", DQN_SMALL, 400),
}


def _tensors(agent) -> dict[str, torch.Tensor]:
    """Every network parameter, optimiser moment and stored transition of an agent."""
    out = {}
    for name, obj in agent._state_objects().items():
        for key, value in obj.state_dict().items():
            if torch.is_tensor(value):
                out[f"{name}.{key}"] = value
    out["buffer"] = agent.buffer.storage[: agent.buffer.size]
    return out


def _max_diff(a, b) -> float:
    ta, tb = _tensors(a), _tensors(b)
    assert ta.keys() == tb.keys()
    return max(float((ta[k].float() - tb[k].float()).abs().max()) for k in ta)


def _assert_same(a, b) -> None:
    ta, tb = _tensors(a), _tensors(b)
    for key in ta:
        assert torch.equal(ta[key], tb[key]), f"{key} differs"


@pytest.mark.parametrize("algorithm", [TD3, DDPG, DQN])
def test_a_population_of_one_trains_bit_for_bit_as_the_single_agent(algorithm):
    """Bug caught: the batched update or the lockstep loop changes the maths or the order
    of any random draw (parameters, Adam moments, replay contents, RNG states, metrics)."""
    env_id, cfg, steps = CASES[algorithm]
    single = algorithm(env_id, seed=3, log_interval=100, **cfg).learn(steps)
    population = Population(algorithm, env_id, [3], log_interval=100, **cfg)
    assert population.batched
    population.learn(steps)
    member = population[0]
    _assert_same(single, member)
    assert member.num_updates == single.num_updates > 0
    assert member.rng.bit_generator.state == single.rng.bit_generator.state
    assert torch.equal(member.torch_generator.get_state(), single.torch_generator.get_state())
    assert torch.equal(member.buffer.generator.get_state(), single.buffer.generator.get_state())
    untimed = [
        {k: v for k, v in r.items() if k not in ("steps_per_s", "time_s")} for r in single.history
    ]
    np.testing.assert_equal(
        [
            {k: v for k, v in r.items() if k not in ("steps_per_s", "time_s")}
            for r in member.history
        ],
        untimed,
    )
    assert "q_mean" in untimed[-1]


def _members_vs_singles(population_seeds, steps=150, algorithm=TD3):
    env_id, cfg, _ = CASES[algorithm]
    singles = [algorithm(env_id, seed=s, **cfg).learn(steps) for s in population_seeds]
    population = Population(algorithm, env_id, population_seeds, **cfg).learn(steps)
    assert population.batched
    return [_max_diff(m, s) for m, s in zip(population, singles, strict=True)]


# After 50 updates the members sit ~1e-7 from their single runs (rounding); a member that
# drew another's minibatches, noise or actions is off by 1e-2 or more.
TOLERANCE = 1e-5


@pytest.mark.parametrize("algorithm", [TD3, DQN])
def test_member_i_follows_the_single_agent_with_seed_i(algorithm):
    """Bug caught: members sharing a random stream, a buffer or an env, or a member's
    slice of the stacked tensors mixed up with another's (off by orders of magnitude)."""
    diffs = _members_vs_singles([5, 0, 9], algorithm=algorithm)
    assert max(diffs) < TOLERANCE, diffs


def _shared(attribute):
    """Patch BatchedActorCritic so every member uses member 0's generator `attribute`."""
    original = BatchedActorCritic.__init__

    def init(self, members):
        original(self, members)
        for m in members[1:]:
            if attribute == "buffer":
                m.buffer.generator = members[0].buffer.generator
            else:
                setattr(m, attribute, getattr(members[0], attribute))

    return init


@pytest.mark.parametrize("attribute", ["buffer", "torch_generator", "rng"])
def test_the_equivalence_check_fails_when_members_share_a_random_stream(monkeypatch, attribute):
    """The check above can fail: with shared minibatch indices (buffer), target noise
    (torch_generator) or exploration noise (rng) the members leave their single runs."""
    monkeypatch.setattr(BatchedActorCritic, "__init__", _shared(attribute))
    diffs = _members_vs_singles([5, 0, 9])
    assert min(diffs) > 100 * TOLERANCE, diffs  # member 0 too: the others drain its stream


@pytest.mark.parametrize(
    "algorithm, extra",
    [(TD3, {}), (DQN, {"double": True, "loss": "huber"}), (DQN, {"double": False, "loss": "mse"})],
)
def test_the_batched_update_equals_each_members_own_update_from_one_state(algorithm, extra):
    """Bug caught: a mistake in the batched maths (target, critic or actor gradient, Q
    gradient, Adam, Polyak step, per-member clipping) that a short trajectory might not show."""
    env_id, cfg, _ = CASES[algorithm]
    cfg = {**cfg, "max_grad_norm": 0.5, **extra}
    population = Population(algorithm, env_id, [1, 2, 4], **cfg)
    population.learn(150)
    states = [copy.deepcopy(m.state_dict(include_buffer=True)) for m in population]
    population.engine.train(4)  # two critic-only and two actor updates
    batched = [copy.deepcopy(_tensors(m)) for m in population]
    for m, state in zip(population, states, strict=True):
        m.load_state_dict(state)
        m._train(4)  # the member's own update (HandWrittenGradients) on the same rows
        ours = _tensors(m)
        for key, value in batched[population.members.index(m)].items():
            torch.testing.assert_close(ours[key], value, rtol=1e-5, atol=1e-6, msg=key)
    assert population[0].num_updates == states[0]["meta"]["counters"]["num_updates"] + 4


def test_a_member_acts_evaluates_saves_and_loads_as_an_ordinary_agent(tmp_path):
    """Bug caught: a member whose parameters are stale views of the stacked storage, or
    whose checkpoint cannot be loaded without the population."""
    population = Population("TD3", "Pendulum-v1", [0, 1], **SMALL).learn(STEPS)
    member = population.member(1)
    assert isinstance(member, TD3) and member.seed == 1
    obs = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -2.0]], dtype=np.float32)
    path = member.save(tmp_path / "m1.pt")
    loaded = rlcore.load(path)
    assert type(loaded) is TD3
    np.testing.assert_array_equal(loaded.act(obs), member.act(obs))
    assert not np.array_equal(population[0].act(obs), member.act(obs))
    q = member.q_values(obs, member.act(obs))
    np.testing.assert_array_equal(loaded.q_values(obs, loaded.act(obs)), q)
    result = rlcore.evaluate(member, gym.make("Pendulum-v1"), n_episodes=1, seed=0)
    assert np.isfinite(result.mean)


def test_a_population_checkpoint_resumes_exactly(tmp_path):
    """Bug caught: a resumed population whose buffers, RNG streams or optimiser moments
    were not restored into the stacked tensors (it would leave the uninterrupted run)."""
    through = Population(TD3, "Pendulum-v1", [0, 1], **SMALL).learn(STEPS)
    through.save(tmp_path / "pop", include_buffer=True)
    through.learn(STEPS)
    resumed = Population.load(tmp_path / "pop", device="cpu")
    assert resumed.batched and resumed.seeds == [0, 1]
    resumed.learn(STEPS)
    for a, b in zip(through, resumed, strict=True):
        _assert_same(a, b)


def test_unbatched_algorithms_train_in_lockstep_as_their_single_agents():
    """DQN with a dueling net and DDPG with batch norm run each member's own update in the
    shared loop; REINFORCE members train one after the other. Bug caught: the loop phases
    (behaviour_actions, step_env, train_due, finish_step) reordered against learn()."""
    dqn_cfg = dict(learning_starts=100, buffer_size=2000, train_freq=4, dueling=True, device="cpu")
    single = DQN("CartPole-v1", seed=2, **dqn_cfg).learn(600)
    population = Population(DQN, "CartPole-v1", [2, 3], **dqn_cfg).learn(600)
    assert not population.batched
    _assert_same(single, population[0])
    bn = dict(SMALL, batch_norm=True)
    single = DDPG("Pendulum-v1", seed=4, **bn).learn(STEPS)
    population = Population(DDPG, "Pendulum-v1", [4], **bn).learn(STEPS)
    assert not population.batched
    _assert_same(single, population[0])
    single = REINFORCE("CartPole-v1", seed=1, device="cpu").learn(300)
    population = Population(REINFORCE, "CartPole-v1", [0, 1], device="cpu").learn(300)
    for a, b in zip(single.policy.parameters(), population[1].policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_members_log_their_own_metrics(tmp_path):
    """Bug caught: metrics of all members averaged into one, or lost in the batched path."""
    population = Population(TD3, "Pendulum-v1", [0, 1], log_interval=100, **SMALL)
    population.learn(STEPS, log_dir=tmp_path)
    singles = [TD3("Pendulum-v1", seed=s, log_interval=100, **SMALL).learn(STEPS) for s in (0, 1)]
    for member, single in zip(population, singles, strict=True):
        assert (tmp_path / f"seed_{member.seed}" / "metrics.csv").exists()
        ours, theirs = member.history[-1], single.history[-1]
        for key in ("critic_loss", "actor_loss", "q_mean", "ep_return_mean"):
            assert ours[key] == pytest.approx(theirs[key], rel=1e-4), key
    assert population[0].history[-1]["critic_loss"] != population[1].history[-1]["critic_loss"]


def test_population_refuses_what_it_cannot_do():
    """Clear errors: one env object for all members, repeated seeds, mixed configs."""
    with pytest.raises(TypeError, match="own env"):
        Population(TD3, gym.make("Pendulum-v1"), [0, 1])
    with pytest.raises(ValueError, match="seeds must differ"):
        Population(TD3, "Pendulum-v1", [0, 0])
    with pytest.raises(ValueError, match="unknown algorithm"):
        Population("SAC", "Pendulum-v1", [0])
    a = TD3("Pendulum-v1", seed=0, **SMALL)
    b = TD3("Pendulum-v1", seed=1, **{**SMALL, "batch_size": 16})
    with pytest.raises(ValueError, match="one algorithm and config"):
        Population.from_members([a, b])


def test_a_members_numbers_do_not_depend_on_the_population_size():
    """Bug caught: a member's result that changes with how many others train beside it
    (the runner splits a variant's seeds by the worker count: its results must not)."""
    env_id, cfg, steps = CASES[TD3]
    pair = Population(TD3, env_id, [0, 1], **cfg).learn(steps)
    five = Population(TD3, env_id, [0, 1, 6, 7, 8], **cfg).learn(steps)
    assert pair[0].num_updates > 0
    for a, b in ((pair[0], five[0]), (pair[1], five[1])):
        _assert_same(a, b)
