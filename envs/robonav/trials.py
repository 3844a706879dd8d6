"""Fixed RoboNav evaluation trials: 10 trials x 5 goals per stage, drawn under the ROBOTIS goal rules.

RoboNav evaluated every method on the same 10 trials of 5 goals; only part of its list is
public, so ours come from a seeded generator and are committed as `trials.json`, so every
method (DQN, DDPG, TD3, the planner) faces the same goals. Regenerate with
`python -m experiments.robonav_trials trials` (the output is deterministic).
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


def generate_trials(
    stage: int, n_trials: int = 10, n_goals: int = 5, seed: int = DEFAULT_SEED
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


def generate_all(seed: int = DEFAULT_SEED) -> dict[str, Any]:
    """The trials of all four stages, as stored in trials.json."""
    return {
        "description": "RoboNav evaluation trials: 10 x 5 goals per stage (ROBOTIS goal rules)",
        "generator": f"envs.robonav.trials.generate_all(seed={seed})",
        "seed": seed,
        "stages": {str(s): generate_trials(s, seed=seed) for s in (1, 2, 3, 4)},
    }


def load_trials(stage: int) -> list[dict[str, Any]]:
    """The committed trials of `stage` (list of {"start", "goals"})."""
    data = json.loads(TRIALS_PATH.read_text())
    return data["stages"][str(stage)]


def dump(data: dict[str, Any]) -> str:
    """JSON with one trial per line, so diffs of the data stay readable."""
    head = {k: v for k, v in data.items() if k != "stages"}
    lines = ["{"] + [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    lines.append(' "stages": {')
    for i, (stage, trials) in enumerate(data["stages"].items()):
        lines.append(f"  {json.dumps(stage)}: [")
        lines += [
            f"   {json.dumps(t)}" + ("," if j < len(trials) - 1 else "")
            for j, t in enumerate(trials)
        ]
        lines.append("  ]" + ("," if i < len(data["stages"]) - 1 else ""))
    lines += [" }", "}"]
    return "\n".join(lines) + "\n"
