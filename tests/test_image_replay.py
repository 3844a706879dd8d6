"""ImageReplayBuffer (rlcore/buffers.py): memory, exact round trip of frame stacks."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcore.buffers import ImageReplayBuffer

ENV_ID = "rlcore/DynamicObstacle-v0"


def test_memory_of_the_configured_size():
    """Bug caught: obs and next_obs stacks stored whole (3.3 GB instead of 0.62 GB).

    100k transitions of 4 x 64 x 64 uint8 with a 2-d action: 1.5e5 frames of 4096 B plus
    88 B of references and scalars per transition = 623.2 MB, under 1 GB."""
    buf = ImageReplayBuffer(100_000, (4, 64, 64), (2,))
    assert buf.nbytes == 150_000 * 4096 + 100_000 * (2 * 4 * 8 + 8 + 4 * 4)
    assert buf.nbytes == 623_200_000
    assert buf.nbytes < 1e9 < 100_000 * 2 * 4 * 64 * 64


def record(n_envs=3, steps=120, frame_stack=3, seed=0, **kwargs):
    """Transitions (obs, action, reward, next_obs, terminated) batches from the real vector
    env with random actions; next_obs is the final observation where an episode ended."""
    venv = gym.make_vec(
        ENV_ID,
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        image_size=16,
        frame_stack=frame_stack,
        **kwargs,
    )
    rng = np.random.default_rng(seed)
    obs, _ = venv.reset(seed=seed)
    out = []
    for _ in range(steps):
        act = rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32)
        nxt, rew, term, _, info = venv.step(act)
        stored_next = nxt.copy()
        if "_final_obs" in info:
            stored_next[info["_final_obs"]] = info["final_obs"][info["_final_obs"]]
        out.append((obs.copy(), act, rew, stored_next, term))
        obs = nxt
    return out


def by_action(transitions):
    """Map each transition's (unique, random) action to its (obs, next_obs, reward, term)."""
    table = {}
    for obs, act, rew, nxt, term in transitions:
        for i in range(len(act)):
            table[act[i].tobytes()] = (obs[i], nxt[i], rew[i], term[i])
    return table


def check_sample(buf, table, batch=512):
    batch_ = buf.sample(batch)
    for i in range(batch):
        key = batch_.actions[i].numpy().tobytes()
        assert key in table, "sampled an action never added (or overwritten)"
        obs, nxt, rew, term = table[key]
        np.testing.assert_array_equal(batch_.obs[i].numpy(), obs)
        np.testing.assert_array_equal(batch_.next_obs[i].numpy(), nxt)
        assert batch_.rewards[i].item() == pytest.approx(rew)
        assert batch_.terminated[i].item() == float(term)
    return batch_


def test_samples_are_exactly_what_the_env_returned_across_boundaries_and_wrap_around():
    """Bug caught: next_obs rebuilt from the wrong frames at an episode boundary (the reset
    stack instead of the final one), or stale frames after the rings wrap around."""
    transitions = record(steps=150)
    assert sum(t[4].sum() for t in transitions) > 10  # many episode ends
    buf = ImageReplayBuffer(200, (3, 16, 16), (2,), seed=1)
    for t in transitions:
        buf.add(*t)
    assert len(buf) == 200 and buf.frames_written > buf.frame_capacity  # both rings wrapped
    kept = transitions[-67:]  # the newest 200 transitions lie in the last 67 batches of 3
    check_sample(buf, by_action(kept))
    assert buf.valid().all()


def test_a_small_frame_ring_never_serves_overwritten_frames():
    """Bug caught: sampling transitions whose frames the frame ring has reused."""
    transitions = record(steps=150, seed=2)
    buf = ImageReplayBuffer(300, (3, 16, 16), (2,), seed=3, frame_capacity=120)
    for t in transitions:
        buf.add(*t)
    valid = buf.valid()
    assert 0 < valid.sum() < len(buf)  # some transitions lost their frames
    check_sample(buf, by_action(transitions))


def test_each_frame_is_stored_once_within_an_episode():
    """Bug caught: storing the stack (or next_obs's stack) again at every step: a run of
    steps without resets writes one frame per transition, plus the first frame once."""
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", image_size=16)
    obs, _ = venv.reset(seed=0, options={"obstacle_speed": 0.0})
    buf = ImageReplayBuffer(100, (4, 16, 16), (2,))
    act = np.tile([0.5, 0.5], (2, 1)).astype(np.float32)
    for _ in range(10):
        nxt, rew, term, trunc, _ = venv.step(act)
        assert not (term | trunc).any()
        buf.add(obs, act, rew, nxt, term)
        obs = nxt
    assert buf.frames_written == 2 * (1 + 10)


def test_unrelated_stacks_are_stored_whole_and_exact():
    """Bug caught: assuming next_obs shares frames with obs when it does not."""
    rng = np.random.default_rng(0)
    buf = ImageReplayBuffer(10, (2, 4, 4), (1,), frame_capacity=40)
    obs = rng.integers(0, 256, (5, 2, 4, 4), dtype=np.uint8)
    nxt = rng.integers(0, 256, (5, 2, 4, 4), dtype=np.uint8)
    act = np.arange(5, dtype=np.float32)[:, None]
    buf.add(obs, act, np.zeros(5), nxt, np.zeros(5))
    table = {act[i].tobytes(): (obs[i], nxt[i], 0.0, False) for i in range(5)}
    check_sample(buf, table, batch=64)


def test_state_dict_round_trip():
    """Bug caught: a restored buffer serving other frames or another sample stream."""
    transitions = record(steps=40)
    buf = ImageReplayBuffer(100, (3, 16, 16), (2,), seed=5)
    for t in transitions:
        buf.add(*t)
    other = ImageReplayBuffer(100, (3, 16, 16), (2,), seed=99)
    other.load_state_dict(buf.state_dict())
    a, b = buf.sample(32), other.sample(32)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)
    with pytest.raises(ValueError, match="does not fit"):
        ImageReplayBuffer(100, (3, 8, 8), (2,)).load_state_dict(buf.state_dict())
