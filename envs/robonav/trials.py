"""RoboNav evaluation trials (`trials.json`): the paper's own 10 trials and a larger random set.

A trial is a start pose and 5 goals, to be reached in order; success means all 5.

- `"paper"`: RoboNav's test-mode trials (`AJ1897/RL-Projects` 9fdd210,
  `Project4-RoboNav/turtlebot3_{dqn,ddpg}/src/*/respawnGoal.py`), on which its Tables II-V
  were measured, from the stage's spawn. Stages 1-3 share one list of 10 x 5 goals; stage 4
  gives index lists into a 13-point goal list, and the two codes disagree on that list:
  `stage4_goals="dqn"` (default; the DQN code's list, also every method's training list)
  or `"ddpg_test"` (the list the DDPG code swaps in for test mode).
- `"random"`: 100 trials per stage drawn by `generate_trials` under the ROBOTIS goal rules
  (each goal from the previous one, the first from the spawn), for tighter intervals.
  Regenerate with `python -m experiments.robonav_trials trials` (deterministic; a test
  checks the committed file against it).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from envs.robonav.constants import SPAWN
from envs.robonav.goals import sample_goals

TRIALS_PATH = Path(__file__).with_name("trials.json")
DEFAULT_SEED = 20210222  # the date of the RoboNav code snapshot; any fixed value would do
N_RANDOM = 100
TRIAL_SETS = ("paper", "random")
STAGE4_LISTS = ("dqn", "ddpg_test")


def generate_trials(
    stage: int, n_trials: int = N_RANDOM, n_goals: int = 5, seed: int = DEFAULT_SEED
) -> list[dict[str, Any]]:
    """`n_trials` dicts {"start": [x, y, yaw], "goals": [[x, y] * n_goals]} for `stage`.

    Each goal follows the respawn rule from the previous one (the first from the spawn), as
    a training episode's goals do.
    """
    rng = np.random.default_rng([seed, stage])
    start = SPAWN[stage]
    trials = []
    for _ in range(n_trials):
        last = np.array([start[:2]], dtype=np.float64)
        last_index = np.array([-1])
        goals = []
        for _ in range(n_goals):
            last, last_index = sample_goals(stage, last, last_index, rng)
            goals.append([round(float(v), 3) for v in last[0]])
        trials.append({"start": list(start), "goals": goals})
    return trials


def generate_random(seed: int = DEFAULT_SEED) -> dict[str, Any]:
    """The "random" section of trials.json: `N_RANDOM` trials of every stage."""
    return {
        "generator": f"envs.robonav.trials.generate_random(seed={seed})",
        "seed": seed,
        "stages": {str(s): generate_trials(s, seed=seed) for s in (1, 2, 3, 4)},
    }


def read_data(path: Path = TRIALS_PATH) -> dict[str, Any]:
    """The whole of trials.json."""
    return json.loads(path.read_text())


def load_trials(
    stage: int, trial_set: str = "paper", stage4_goals: str = "dqn"
) -> list[dict[str, Any]]:
    """The trials of `stage` in `trial_set` ("paper" or "random"): [{"start", "goals"}].

    `stage4_goals` picks the paper's stage-4 point list ("dqn" or "ddpg_test"); it is
    ignored for other stages and for the random set.
    """
    if stage not in (1, 2, 3, 4):
        raise ValueError(f"stage must be 1, 2, 3 or 4, got {stage!r}")
    if trial_set not in TRIAL_SETS:
        raise ValueError(f"trial_set must be one of {TRIAL_SETS}, got {trial_set!r}")
    if stage4_goals not in STAGE4_LISTS:
        raise ValueError(f"stage4_goals must be one of {STAGE4_LISTS}, got {stage4_goals!r}")
    data = read_data()
    if trial_set == "random":
        return data["random"]["stages"][str(stage)]
    paper = data["paper"]
    start = list(SPAWN[stage])
    if stage < 4:
        goals_per_trial = paper["stages_1_3"]
    else:
        points = paper["stage4_points"][stage4_goals]
        goals_per_trial = [[points[i] for i in row] for row in paper["stage4_indices"]]
    return [{"start": start, "goals": [list(g) for g in goals]} for goals in goals_per_trial]


def dump(data: dict[str, Any]) -> str:
    """trials.json text: one trial (or one list) per line, so diffs stay readable."""

    def rows(items: list[Any], indent: str) -> list[str]:
        return [
            f"{indent}{json.dumps(t)}" + ("," if j < len(items) - 1 else "")
            for j, t in enumerate(items)
        ]

    paper, rand = data["paper"], data["random"]
    lines = ["{", f' "description": {json.dumps(data["description"])},', ' "paper": {']
    lines.append(f'  "source": {json.dumps(paper["source"])},')
    lines.append('  "stages_1_3": [')
    lines += [*rows(paper["stages_1_3"], "   "), "  ],", '  "stage4_indices": [']
    lines += [*rows(paper["stage4_indices"], "   "), "  ],", '  "stage4_points": {']
    names = list(paper["stage4_points"])
    for k, name in enumerate(names):
        lines.append(f"   {json.dumps(name)}: {json.dumps(paper['stage4_points'][name])}")
        lines[-1] += "," if k < len(names) - 1 else ""
    lines += ["  }", " },", ' "random": {']
    lines.append(f'  "generator": {json.dumps(rand["generator"])},')
    lines.append(f'  "seed": {json.dumps(rand["seed"])},')
    lines.append('  "stages": {')
    stages = list(rand["stages"].items())
    for i, (stage, trials) in enumerate(stages):
        lines.append(f"   {json.dumps(stage)}: [")
        lines += rows(trials, "    ")
        lines.append("   ]" + ("," if i < len(stages) - 1 else ""))
    lines += ["  }", " }", "}"]
    return "\n".join(lines) + "\n"


def regenerate(path: Path = TRIALS_PATH, seed: int = DEFAULT_SEED) -> str:
    """trials.json text with the random set regenerated and the paper's trials kept."""
    data = read_data(path)
    data["random"] = generate_random(seed)
    return dump(data)
