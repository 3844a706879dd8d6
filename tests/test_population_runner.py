"""The runner's population tasks: runs of one variant that differ only in seed train as one
rlcore.Population (experiments.runner.plan_tasks / _Task, experiments.common.train_agent),
and each run's outputs are those it gets trained alone, up to float summation order.

Each test names the bug it catches. Budgets are short: a member's trajectory leaves its
single run's only by rounding, which grows along a trajectory (test_population.py)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from experiments import common, runner, sanity
from experiments.common import Variant
from experiments.report import read_csv
from experiments.runner import RunSpec, plan_tasks, run_paper
from rlcore import population as population_module

DQN_CFG = dict(hidden=(32,), learning_starts=100, buffer_size=2000, batch_size=16, log_interval=100)
TD3_CFG = dict(
    actor_hidden=(32, 32),
    critic_hidden=(32, 32),
    learning_starts=100,
    batch_size=32,
    buffer_size=2000,
    log_interval=100,
)
TOLERANCE = 1e-4  # grouped vs alone; a member on another's random stream is off by > 1e-2


def _spec(seed: int, algorithm="DQN", env="rlcore/Chain-v0", config=DQN_CFG, budget=400, **kw):
    return RunSpec(f"v-s{seed}", algorithm, env, seed, budget, config=config, **kw)


def _run_task(calls, timeout=120.0):
    """runner._Task(calls).run() in a helper thread: a hang fails the test, not the suite."""
    out: list = []
    worker = threading.Thread(target=lambda: out.append(runner._Task(calls).run()), daemon=True)
    worker.start()
    worker.join(timeout)
    assert not worker.is_alive(), "the population task hangs"
    return out[0]


def _trained(spec: RunSpec, probe=None, callback=None, more: int = 0):
    """A member's execute(): train_agent, optionally more learning alone, then a probe."""

    def call():
        agent, metrics = common.train_agent(spec, None, callback=callback)
        if more:
            agent.learn(more)
        obs = np.zeros((1, *agent.observation_space.shape), dtype=np.float32)
        value = agent.q_values(obs) if spec.algorithm == "DQN" else agent.act(obs)
        returns = [e["return"] for e in agent.episodes]
        return {"returns": returns, "probe": np.asarray(value), "metrics": metrics, "agent": agent}

    return call


def _count_populations(monkeypatch) -> list[int]:
    """Sizes of the rlcore.Population trainings that happen from here on."""
    sizes: list[int] = []
    original = population_module.Population.learn

    def learn(self, *args, **kwargs):
        sizes.append(len(self))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(population_module.Population, "learn", learn)
    return sizes


def _close(a: dict, b: dict, tol: float = TOLERANCE) -> float:
    """Largest difference of returns and probe between two _trained results."""
    assert len(a["returns"]) == len(b["returns"])
    return max(
        float(np.max(np.abs(np.subtract(a["returns"], b["returns"])), initial=0.0)),
        float(np.max(np.abs(a["probe"] - b["probe"]))),
    )


@pytest.mark.parametrize(
    "algorithm, env, config", [("DQN", "rlcore/Chain-v0", DQN_CFG), ("TD3", "Pendulum-v1", TD3_CFG)]
)
def test_a_task_trains_its_seeds_as_one_population_with_their_single_results(
    monkeypatch, algorithm, env, config
):
    """Bug caught: the rendezvous trains members on each other's envs, seeds or streams,
    hands a thread another member's agent, or does not batch them at all."""
    specs = [_spec(s, algorithm, env, config, budget=300) for s in (4, 0, 7)]
    alone = [_trained(s)() for s in specs]
    sizes = _count_populations(monkeypatch)
    grouped = _run_task([_trained(s) for s in specs])
    assert sizes == [3], "the three calls must train as one population of three"
    for (result, error, seconds), single, spec in zip(grouped, alone, specs, strict=True):
        assert error is None, error
        assert result["agent"].seed == spec.seed
        assert result["metrics"]["timesteps"] == single["metrics"]["timesteps"] == 300
        assert _close(result, single) < TOLERANCE
        assert 0 < result["metrics"]["train_time_s"] <= seconds


def test_the_equivalence_check_fails_when_members_share_a_stream(monkeypatch):
    """The check above can fail: members drawing member 0's minibatch indices and
    exploration noise are far from their single runs."""
    specs = [_spec(s, "TD3", "Pendulum-v1", TD3_CFG, budget=300) for s in (4, 0, 7)]
    alone = [_trained(s)() for s in specs]
    _share_streams(monkeypatch)
    grouped = _run_task([_trained(s) for s in specs])
    diffs = [_close(r, a) for (r, _, _), a in zip(grouped, alone, strict=True)]
    assert min(diffs) > 100 * TOLERANCE, diffs


def test_errors_stay_with_their_run_and_nothing_hangs(monkeypatch):
    """Bug caught: a run failing before train_agent leaves the others waiting for it
    forever; a member's callback error kills the whole population or another run."""
    specs = [_spec(s, budget=300) for s in range(4)]
    alone = {s.seed: _trained(s)() for s in specs}

    def fails_before():
        raise RuntimeError("broken before training")

    def bad_callback(agent):
        if agent.num_timesteps == 150:
            raise ValueError("callback broke at step 150")

    sizes = _count_populations(monkeypatch)
    calls = [
        _trained(specs[0]),
        fails_before,
        _trained(specs[2], callback=bad_callback),
        _trained(specs[3]),
    ]
    grouped = _run_task(calls)
    assert sizes == [3], "the run that failed first counts as arrived"
    assert "broken before training" in str(grouped[1][1])
    assert isinstance(grouped[2][1], ValueError) and "step 150" in str(grouped[2][1])
    for i in (0, 3):
        result, error, _ = grouped[i]
        assert error is None, error
        assert _close(result, alone[i]) < TOLERANCE


def test_continued_learning_and_second_calls_match_the_single_runs(monkeypatch):
    """Bug caught: a member agent that cannot go on learning alone after its population
    (soccer's fine-tuning), or a second train_agent call that deadlocks or mixes members."""
    first = [_spec(s, budget=200) for s in (1, 2)]
    second = [_spec(s, budget=300) for s in (1, 2)]

    def twice(a: RunSpec, b: RunSpec):
        def call():
            one = _trained(a, more=100)()
            two = _trained(b)()
            return one, two

        return call

    alone = [twice(a, b)() for a, b in zip(first, second, strict=True)]
    sizes = _count_populations(monkeypatch)
    grouped = _run_task([twice(a, b) for a, b in zip(first, second, strict=True)])
    assert sizes == [2, 2]
    for (result, error, _), single in zip(grouped, alone, strict=True):
        assert error is None, error
        assert result[0]["agent"].num_timesteps == 300
        assert _close(result[0], single[0]) < TOLERANCE
        assert _close(result[1], single[1]) < TOLERANCE


def test_calls_that_differ_or_do_not_batch_train_one_after_the_other(monkeypatch):
    """Bug caught: members of different budgets, configs or an unbatched network (dueling
    head) forced into one population (wrong budgets, a crash) instead of trained alone."""
    dueling = dict(DQN_CFG, dueling=True)
    specs = [
        _spec(0, budget=200),
        _spec(1, budget=300),
        _spec(2, config=dueling, budget=200),
        _spec(3, config=dueling, budget=200),
    ]
    alone = [_trained(s)() for s in specs]
    sizes = _count_populations(monkeypatch)
    grouped = _run_task([_trained(s) for s in specs])
    assert sizes == []
    for (result, error, _), single in zip(grouped, alone, strict=True):
        assert error is None, error
        assert _close(result, single) == 0.0, "trained alone: bit for bit"


def test_a_run_is_finished_before_the_next_unbatched_one_trains():
    """Bug caught: a task writing its runs' results only when all are done (an image
    variant's three runs, trained one after the other, lost together when interrupted)."""
    dueling = dict(DQN_CFG, dueling=True)
    events: list[tuple[str, int]] = []

    def note(i: int):
        def callback(agent) -> None:
            if not events or events[-1] != ("train", i):
                events.append(("train", i))

        return callback

    calls = [_trained(_spec(i, config=dueling, budget=150), callback=note(i)) for i in range(3)]
    worker = threading.Thread(
        target=lambda: runner._Task(
            calls, on_finish=lambda i, *_: events.append(("finish", i))
        ).run(),
        daemon=True,
    )
    worker.start()
    worker.join(120)
    assert not worker.is_alive()
    assert events == [(what, i) for i in range(3) for what in ("train", "finish")]


def test_plan_tasks_groups_seed_mates_and_splits_for_the_workers():
    """Bug caught: runs of different variants (or of REINFORCE, or budget 0) grouped; one
    population per variant leaving a core idle; a split leaving a run alone (its result
    would then depend on the worker count)."""
    a = [_spec(s, params={"variant": "a"}) for s in range(4)]
    b = [_spec(s, config=dict(DQN_CFG, batch_size=8), params={"variant": "b"}) for s in range(2)]
    rf = [_spec(s, "REINFORCE", params={"variant": "r"}) for s in range(2)]
    zero = [_spec(s, budget=0, params={"variant": "z"}) for s in range(2)]
    todo = [a[0], b[0], a[1], rf[0], rf[1], *a[2:], b[1], *zero]

    def ids(tasks):
        return [[s.run_id + s.params["variant"] for s in t] for t in tasks]

    tasks = plan_tasks(todo, 1, population=True)
    assert ids(tasks) == [
        ["v-s0a", "v-s1a", "v-s2a", "v-s3a"],
        ["v-s0b", "v-s1b"],
        ["v-s0r"],
        ["v-s1r"],
        ["v-s0z"],
        ["v-s1z"],
    ]
    assert ids(plan_tasks(a, 2, population=True)) == [["v-s0a", "v-s1a"], ["v-s2a", "v-s3a"]]
    assert ids(plan_tasks(a, 8, population=True)) == ids(plan_tasks(a, 2, population=True))
    assert ids(plan_tasks(a[1:], 2, population=True)) == [["v-s1a", "v-s2a", "v-s3a"]], (
        "a split must not leave a run alone: its numbers would then depend on --workers"
    )
    assert all(len(t) == 1 for t in plan_tasks(todo, 1, population=False))
    assert plan_tasks([], 2, population=True) == [], "everything resumed: nothing to do"


SMALL_LQR = dict(sanity.LQR, learning_starts=200, batch_size=32, actor_hidden=(32, 32))
SMALL_LQR["critic_hidden"] = (32, 32)


@pytest.fixture
def small_sanity(monkeypatch):
    """The sanity paper cut to three variants of 500 steps (DQN, Double DQN with a
    callback, TD3): specs carry the small configs (maxbias reads its own, already small)."""
    table = dict(sanity.VARIANTS)
    table["lqr-td3"] = Variant(
        "TD3, LQR",
        "TD3",
        SMALL_LQR,
        {"max_episode_steps": 10},
        budget=500,
        env_id="rlcore/LQR-v0",
        params={"task": "lqr"},
    )
    keep = ("chain-ddqn", "maxbias-ddqn", "lqr-td3")
    monkeypatch.setattr(sanity, "VARIANTS", {k: table[k] for k in keep})
    monkeypatch.setenv("RLCORE_SANITY_BUDGET", "500")
    monkeypatch.delenv("RLCORE_POPULATION", raising=False)


def _sanity(out: Path, **kw) -> dict[str, dict]:
    kw = {"quick": True, "seeds": 3, "workers": 1, "progress": False, "command": "test", **kw}
    summary = run_paper("sanity", out_dir=out, **kw)
    assert summary.ok, summary.failed
    runs = out / "sanity" / "runs-quick"
    return {d.name: json.loads((d / "result.json").read_text()) for d in sorted(runs.iterdir())}


def _numbers(value) -> np.ndarray:
    return np.asarray(value, dtype=float).ravel()


UNTIMED = ("train_time_s", "steps_per_s")
# Relative: after 300 TD3 updates the LQR cost of a member is ~2e-4 from its single run's.
PAPER_TOLERANCE = 1e-3


def _compare_runs(a: dict, b: dict) -> float:
    """Largest relative difference |x - y| / (1 + |x|) of every metric (timings left out)
    between two runs' result.json."""
    assert a.keys() == b.keys()
    worst = 0.0
    for run_id in a:
        ma, mb = a[run_id]["metrics"], b[run_id]["metrics"]
        assert ma.keys() == mb.keys(), run_id
        for key in ma:
            if key not in UNTIMED:
                x, y = _numbers(ma[key]), _numbers(mb[key])
                diff = float(np.max(np.abs(x - y) / (1.0 + np.abs(x)), initial=0.0))
                worst = max(worst, diff)
    return worst


def test_a_paper_grouped_gives_each_run_its_ungrouped_results(tmp_path, small_sanity, monkeypatch):
    """Bug caught: grouping changes a run's folder, metrics or result (the same paper with
    RLCORE_POPULATION=0 is the reference), trains a finished run again on resume, or
    groups runs of different variants."""
    monkeypatch.setenv("RLCORE_POPULATION", "0")
    alone = _sanity(tmp_path / "alone")
    monkeypatch.delenv("RLCORE_POPULATION")
    sizes = _count_populations(monkeypatch)
    grouped = _sanity(tmp_path / "grouped")
    assert sorted(sizes) == [3, 3, 3], "chain, max-bias and LQR: one population of 3 each"
    assert _compare_runs(alone, grouped) < PAPER_TOLERANCE
    for run_id, record in grouped.items():
        folder = tmp_path / "grouped" / "sanity" / "runs-quick" / run_id
        reference = tmp_path / "alone" / "sanity" / "runs-quick" / run_id
        assert sorted(p.name for p in folder.iterdir()) == sorted(
            p.name for p in reference.iterdir()
        )
        assert record["task"] == [f"{run_id[:-3]}-s{s}" for s in range(3)]
        if (reference / "metrics.csv").exists():
            rows, ref = read_csv(folder / "metrics.csv"), read_csv(reference / "metrics.csv")
            np.testing.assert_array_equal(rows["timesteps"], ref["timesteps"])
    assert "seed populations on" in (tmp_path / "grouped" / "sanity" / "report.md").read_text()

    # Resume: a group with one run left trains only that one (alone: nothing to batch).
    (tmp_path / "grouped" / "sanity" / "runs-quick" / "chain-ddqn-s1" / "result.json").unlink()
    sizes.clear()
    again = _sanity(tmp_path / "grouped")
    assert sizes == []
    assert _compare_runs(alone, again) < PAPER_TOLERANCE


def _share_streams(monkeypatch) -> None:
    """Every batched engine gives members 1.. member 0's minibatch and exploration streams."""
    for engine in (population_module.BatchedActorCritic, population_module.BatchedDQN):
        original = engine.__init__

        def shared(self, members, original=original):
            original(self, members)
            for m in members[1:]:
                m.buffer.generator, m.rng = members[0].buffer.generator, members[0].rng

        monkeypatch.setattr(engine, "__init__", shared)


def test_the_paper_check_fails_when_members_share_a_stream(tmp_path, small_sanity, monkeypatch):
    """The check above can fail: with shared random streams the grouped runs leave the
    ungrouped ones by far more than its tolerance."""
    monkeypatch.setenv("RLCORE_POPULATION", "0")
    alone = _sanity(tmp_path / "alone")
    monkeypatch.delenv("RLCORE_POPULATION")
    _share_streams(monkeypatch)
    grouped = _sanity(tmp_path / "grouped")
    assert _compare_runs(alone, grouped) > 10 * PAPER_TOLERANCE


def test_the_process_pool_groups_as_the_serial_runner(tmp_path, small_sanity):
    """Bug caught: the pool backend loses a population task's outcomes, writes one run's
    files into another's folder, or trains differently from the serial path."""
    serial = _sanity(tmp_path / "serial")
    pool = _sanity(tmp_path / "pool", workers=2)
    assert _compare_runs(serial, pool) == 0.0
    assert pool["lqr-td3-s0"]["task"] == ["lqr-td3-s0", "lqr-td3-s1", "lqr-td3-s2"]


def test_no_population_flag_and_variable_turn_grouping_off(tmp_path, monkeypatch):
    """Bug caught: --no-population or RLCORE_POPULATION=0 ignored (no way to time or
    debug runs alone)."""
    from experiments.reproduce import main

    monkeypatch.delenv("RLCORE_POPULATION", raising=False)
    calls: list[bool] = []
    original = runner.plan_tasks

    def plan(todo, workers, population):
        calls.append(population)
        return original(todo, workers, population)

    monkeypatch.setattr(runner, "plan_tasks", plan)
    argv = ["selftest", "--quick", "--workers", "1", "--no-progress", "--out", str(tmp_path)]
    assert main([*argv, "--no-population"]) == 0
    assert "seed populations off" in (tmp_path / "selftest" / "report.md").read_text()
    monkeypatch.setenv("RLCORE_POPULATION", "0")
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    monkeypatch.delenv("RLCORE_POPULATION")
    assert main([*argv, "--out", str(tmp_path / "c")]) == 0
    assert calls == [False, False, True]
