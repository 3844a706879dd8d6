"""RoboNav evaluation over fixed trials: run any policy over a list of trials, summarise.

A trial is a start pose and 5 goals (`envs.robonav.trials.load_trials`); a policy is the
move_base-like planner (`"planner"` or a `MoveBasePlanner`), an rlcore agent (anything with
`.act(obs)`), or any callable obs -> action. Two protocols, as RoboNav ran them
(`AJ1897/RL-Projects` 9fdd210, `Project4-RoboNav/`):

- `"rl"` (`turtlebot3_ddpg/nodes/agent_ddpg.py::test_model`): a trial ends at its first
  collision, which fails it;
- `"move_base"` (`turtlebot3_move_base/src/turtlebot3_move_base/data_logger.py`): the robot
  drives on after a collision (the env's `collision_mode="continue"`), a leg during which
  the minimum LiDAR range fell below 0.13 m counts as failed, and the trial succeeds only if
  all its legs were reached without one.

Path length and clearance are over the whole trial; clearance is RoboNav's (`metrics.py`):
the mean over the trial's steps of the minimum LiDAR range.

CLI: `python -m experiments.robonav_trials evaluate` (the planner on every stage),
`... frames` (docs/img/robonav_stage{1..4}.png), `... trials` (rewrite trials.json).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the rlcore/RoboNav ids)
from envs.robonav.planner import MoveBasePlanner, PlannerConfig
from envs.robonav.trials import STAGE4_LISTS, TRIAL_SETS, TRIALS_PATH, load_trials, regenerate

PROTOCOLS = ("rl", "move_base")
DEFAULT_MAX_STEPS = 1500  # 300 s per trial of 5 goals

Policy = Callable[[np.ndarray], np.ndarray]


def env_id(stage: int) -> str:
    """The registered id of RoboNav `stage`."""
    return f"rlcore/RoboNav-Stage{stage}-v0"


def make_policy(policy: Any, env: gym.Env, planner_config: PlannerConfig | None = None) -> Policy:
    """A callable obs -> action for `env` (a single RoboNav Env) from any supported policy.

    `"planner"` builds a `MoveBasePlanner` on the env's static map and LiDAR layout; a
    `MoveBasePlanner` is given the pose of env 0 at every step (AMCL's localisation); an
    object with `.act(obs)` (an rlcore agent) acts deterministically; a callable is used as is.
    """
    core = env.unwrapped.core
    if isinstance(policy, str):
        if policy != "planner":
            raise ValueError(f"policy must be 'planner', an agent or a callable, got {policy!r}")
        policy = MoveBasePlanner(
            core.static_map(), planner_config, core.frame_stack, core.beam_angles
        )
    if isinstance(policy, MoveBasePlanner):
        planner = policy
        planner.reset()
        return lambda obs: planner.act(obs, core.pose(0))
    act = getattr(policy, "act", None)
    if callable(act):
        return lambda obs: act(obs, deterministic=True)
    if callable(policy):
        return policy
    raise TypeError(
        f"policy must be 'planner', a MoveBasePlanner, an agent or a callable: {policy!r}"
    )


def run_trial(
    env: gym.Env, policy: Policy, trial: dict[str, Any], record: bool = False
) -> dict[str, Any]:
    """One trial in `env` (built with `goals_per_episode = len(trial["goals"])`).

    Returns success (the env's `is_success` at the end: under `collision_mode="continue"`
    every leg reached without a collision), goals_reached, clean_goals (reached on a
    collision-free leg), collision (any collision step), collisions (how many steps),
    path_length (m), clearance (mean minimum LiDAR range, m), geometric_clearance and
    min_clearance (exact distance to the nearest surface: mean and minimum over the
    trial), steps, and the trajectory (T, 2) when `record`.
    """
    core = env.unwrapped.core
    obs, _ = env.reset(seed=0, options={"start": trial["start"], "goals": trial["goals"]})
    traj = [core.pose(0)[:2].copy()]
    steps, done, info = 0, False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        done = terminated or truncated
        if record:
            traj.append(core.pose(0)[:2].copy())
    result = {
        "success": bool(info["is_success"]),
        "goals_reached": int(info["n_goals"]),
        "clean_goals": int(info["clean_goals"]),
        "collision": int(info["collisions"]) > 0,
        "collisions": int(info["collisions"]),
        "path_length": float(info["path_length"]),
        "clearance": float(info["clearance"]),
        "geometric_clearance": float(info["geometric_clearance"]),
        "min_clearance": float(info["min_clearance"]),
        "steps": steps,
    }
    if record:
        result["trajectory"] = np.array(traj)
    return result


def run_trials(
    stage: int,
    policy: Any = "planner",
    trials: Sequence[dict[str, Any]] | None = None,
    protocol: str = "rl",
    max_steps: int = DEFAULT_MAX_STEPS,
    env_kwargs: dict[str, Any] | None = None,
    record: bool = False,
    planner_config: PlannerConfig | None = None,
    trial_set: str = "paper",
    stage4_goals: str = "dqn",
) -> list[dict[str, Any]]:
    """Run `policy` over `trials` (default: `load_trials(stage, trial_set, stage4_goals)`).

    `protocol="rl"` builds the env with `collision_mode="terminate"` (a collision ends and
    fails the trial), `"move_base"` with `"continue"` (see the module docstring).
    `env_kwargs` go to `gym.make` (e.g. `action_type` of an agent; the planner defaults to
    `"twist"`). One result dict per trial (see `run_trial`).
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    kwargs = dict(env_kwargs or {})
    mode = "terminate" if protocol == "rl" else "continue"
    if kwargs.setdefault("collision_mode", mode) != mode:
        raise ValueError(f"protocol {protocol!r} needs collision_mode={mode!r} in env_kwargs")
    if isinstance(policy, str | MoveBasePlanner):
        kwargs.setdefault("action_type", "twist")
    trials = load_trials(stage, trial_set, stage4_goals) if trials is None else trials
    results = []
    for trial in trials:
        env = gym.make(
            env_id(stage), goals_per_episode=len(trial["goals"]), max_steps=max_steps, **kwargs
        )
        results.append(run_trial(env, make_policy(policy, env, planner_config), trial, record))
        env.close()
    return results


def summarize(results: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Success rate (%), mean path length and mean clearance over trials, as RoboNav reports.

    Also the mean path length of the successful trials, the mean geometric clearance and
    per-trial minimum of it, and the mean numbers of goals reached and of clean legs.
    """
    if not results:
        raise ValueError("summarize: no trial results")
    won = [r["path_length"] for r in results if r["success"]]
    return {
        "success_rate": 100.0 * float(np.mean([r["success"] for r in results])),
        "path_length": float(np.mean([r["path_length"] for r in results])),
        "path_length_success": float(np.mean(won)) if won else float("nan"),
        "clearance": float(np.mean([r["clearance"] for r in results])),
        "geometric_clearance": float(np.mean([r["geometric_clearance"] for r in results])),
        "min_clearance": float(np.mean([r["min_clearance"] for r in results])),
        "goals_reached": float(np.mean([r["goals_reached"] for r in results])),
        "clean_goals": float(np.mean([r["clean_goals"] for r in results])),
    }


def save_stage_frames(out_dir: str = "docs/img", steps: int = 120) -> list[str]:
    """One PNG per stage: the planner driving trial 0 for `steps` steps (rays, trail, goal)."""
    from matplotlib.image import imsave

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for stage in (1, 2, 3, 4):
        trial = load_trials(stage)[0]
        env = gym.make(
            env_id(stage), action_type="twist", render_mode="rgb_array", goals_per_episode=5
        )
        policy = make_policy("planner", env)
        obs, _ = env.reset(seed=0, options={"start": trial["start"], "goals": trial["goals"]})
        frames = [env.render()]
        terminated, info = False, {}
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(policy(obs))
            if terminated or truncated:
                break
            frames = [*frames[-5:], env.render()]
        # A frame a second before a collision shows the scene better than the crash itself.
        frame = frames[0] if terminated and info["collision"] else frames[-1]
        path = out / f"robonav_stage{stage}.png"
        imsave(path, frame)
        paths.append(str(path))
        env.close()
    return paths


def _table(args: argparse.Namespace) -> None:
    print(
        "| stage | success % | path length (m) | path length, successes (m) | clearance (m) "
        "| geometric clearance (m) | min clearance (m) | goals reached | clean legs |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for stage in args.stage:
        trials = load_trials(stage, args.trial_set, args.stage4_goals)[: args.trials]
        env_kwargs: dict[str, Any] = {"wheel_acceleration": args.wheel_acceleration}
        if stage == 3 and args.rotation_rate is not None:
            env_kwargs["rotation_rate"] = args.rotation_rate
        results = run_trials(stage, "planner", trials, args.protocol, env_kwargs=env_kwargs)
        s = summarize(results)
        print(
            f"| {stage} | {s['success_rate']:.0f} | {s['path_length']:.2f} "
            f"| {s['path_length_success']:.2f} | {s['clearance']:.2f} "
            f"| {s['geometric_clearance']:.2f} | {s['min_clearance']:.2f} "
            f"| {s['goals_reached']:.1f}/5 | {s['clean_goals']:.1f}/5 |",
            flush=True,
        )
        if args.json:
            print(json.dumps(results))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="the move_base-like planner over the trials")
    ev.add_argument("--stage", type=int, nargs="+", default=[1, 2, 3, 4])
    ev.add_argument("--trials", type=int, default=None, help="only the first N trials")
    ev.add_argument("--protocol", choices=PROTOCOLS, default="move_base")
    ev.add_argument("--trial-set", choices=TRIAL_SETS, default="paper")
    ev.add_argument("--stage4-goals", choices=STAGE4_LISTS, default="dqn")
    ev.add_argument("--rotation-rate", type=float, default=None, help="stage 3 (rad/s)")
    ev.add_argument("--wheel-acceleration", type=float, default=None, help="m/s^2 (TB3: 1)")
    ev.add_argument("--json", action="store_true", help="print per-trial results as JSON")
    fr = sub.add_parser("frames", help="write the docs frames of the planner in each stage")
    fr.add_argument("--out", default="docs/img")
    tr = sub.add_parser("trials", help="regenerate the random set of envs/robonav/trials.json")
    tr.add_argument("--out", type=Path, default=TRIALS_PATH)
    args = parser.parse_args(argv)
    if args.command == "evaluate":
        _table(args)
    elif args.command == "frames":
        print("\n".join(save_stage_frames(args.out)))
    else:
        args.out.write_text(regenerate())
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
