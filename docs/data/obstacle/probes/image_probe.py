"""Ad-hoc image probe behind docs/obstacle.md's probe table (kept for reproducibility).

Run from the repository root: `python docs/data/obstacle/probes/image_probe.py ALG STEPS SEED
'{"pre_tanh_penalty": 0.001}' [EVAL_EPISODES]` (ALG: ddpg or td3). Trains the experiment's
image variant with the given config changes on 4 envs, prints the median / max |pre-tanh|
over the 128 held-out states and the training success of the last 100 episodes every 500
updates, then greedy outcome rates over random obstacle speeds.
"""

import json
import os
import sys
import time

sys.path.insert(0, os.getcwd())

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401
from experiments import obstacle as ob
from rlcore import DDPG, TD3

alg, steps, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
over = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
n_eval = int(sys.argv[5]) if len(sys.argv) > 5 else 30
cfg = {**ob.PAPER_DDPG, **(ob.TD3_CHANGES if alg == "td3" else {}), **over}
venv = gym.make_vec(ob.ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", **ob.IMAGE)
torch.manual_seed(seed)
agent = (TD3 if alg == "td3" else DDPG)(venv, seed=seed, **cfg)
states = torch.as_tensor(ob.held_out_states(ob.IMAGE))
trace, next_at = [], [500]


def pre_tanh():
    with torch.no_grad():
        return agent.actor.pre_tanh(states).abs()


def callback(a):
    while a.num_updates >= next_at[0]:
        u = pre_tanh()
        success = np.mean([e.get("is_success", 0) for e in a.episodes[-100:]])
        trace.append((next_at[0], round(float(u.median()), 2), round(float(u.max()), 2),
                      round(float(success), 2)))  # fmt: skip
        print("trace", trace[-1], flush=True)
        next_at[0] += 500


start = time.perf_counter()
agent.learn(steps, callback=callback)
wall = time.perf_counter() - start
rates = ob.evaluate_rates(agent, ob.IMAGE, n_eval, 10_000 + 1_000 * seed)
u = pre_tanh()
episodes = agent.episodes
last = [e.get("is_success", 0) for e in episodes[3 * len(episodes) // 4 :]]
print("TRACE (updates, |u| median, |u| max, train success last 100):", trace)
result = {
    "alg": alg, "over": over, "steps": steps, "seed": seed, "updates": agent.num_updates,
    "wall_s": round(wall), "ms_per_update": round(1e3 * wall / agent.num_updates, 1),
    "greedy_success": rates["success_rate"], "collision": rates["collision_rate"],
    "timeout": rates["timeout_rate"], "pre_tanh_abs_median": round(float(u.median()), 2),
    "pre_tanh_abs_max": round(float(u.max()), 2),
    "train_success_last_quarter": round(float(np.mean(last)), 3),
}  # fmt: skip
print(json.dumps(result))
