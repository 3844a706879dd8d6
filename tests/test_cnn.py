"""The image nets of rlcore/nn.py and DDPG/TD3 on DynamicObstacle-v0 images."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcore.buffers import ImageReplayBuffer
from rlcore.ddpg import DDPG
from rlcore.nn import CNN_FINAL_LAYER_INIT, ConvActor, ConvCritic, ConvEncoder
from rlcore.td3 import TD3

SHAPE = (4, 64, 64)
LOW, HIGH = -np.ones(2, np.float32), np.ones(2, np.float32)


def images(batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, *SHAPE), generator=g, dtype=torch.uint8)


def test_encoder_shape():
    """Bug caught: wrong conv arithmetic: 64 -> 31 -> 15 -> 7 with kernel 3, stride 2."""
    enc = ConvEncoder(SHAPE)
    assert enc.out_dim == 32 * 7 * 7
    assert enc(images(3)).shape == (3, 32 * 7 * 7)
    assert enc(images(3).reshape(3, -1)).shape == (3, 32 * 7 * 7)  # flattened input too
    convs = [m for m in enc.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [(32, (3, 3), (2, 2))] * 3


def test_forward_backward_shapes_and_gradients_reach_the_convolutions():
    """Bug caught: a detached encoder (conv weights never learn) or wrong output shapes."""
    actor = ConvActor(SHAPE, LOW, HIGH)
    critic = ConvCritic(SHAPE, 2, n_critics=2)
    obs = images(5)
    y = actor.forward_normalized(obs)
    assert y.shape == (5, 2) and bool((y.abs() <= 1).all())
    q = critic(obs, y)
    assert q.shape == (2, 5) and critic.q1(obs, y).shape == (5,)
    q.sum().backward()
    for net in (actor, critic):
        for name, p in net.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, name
    # The twin critics have their own encoders (not one shared and counted twice).
    assert critic.encoders[0].convs[0].weight is not critic.encoders[1].convs[0].weight


def test_images_are_scaled_exactly_once():
    """Bug caught: the net fed images divided by 255 twice (input ~1/255) or not at all
    (input 255): the first conv sees 1.0 for a white pixel, and float input is refused."""
    enc = ConvEncoder(SHAPE)
    seen = []
    enc.convs[0].register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    enc(torch.full((1, *SHAPE), 255, dtype=torch.uint8))
    assert seen[0].max().item() == 1.0
    with pytest.raises(TypeError, match="uint8"):
        enc(torch.ones(1, *SHAPE))


def test_final_layers_start_small_and_the_action_is_used():
    """Bug caught: the U(+-3e-4) init not applied, or the critic ignoring its action."""
    actor, critic = ConvActor(SHAPE, LOW, HIGH), ConvCritic(SHAPE, 2)
    assert actor.net[-1].weight.abs().max() <= CNN_FINAL_LAYER_INIT
    assert critic.heads[0][-1].weight.abs().max() <= CNN_FINAL_LAYER_INIT
    obs = images(4)
    a = torch.zeros(4, 2)
    assert not torch.equal(critic.q1(obs, a), critic.q1(obs, a + 1))
    assert not actor.has_manual_backward() and not critic.has_manual_backward()
    with pytest.raises(ValueError, match="batch norm"):
        ConvActor(SHAPE, LOW, HIGH, batch_norm=True)


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_agents_build_the_cnn_and_learn_on_images(cls):
    """Bug caught: DDPG/TD3 building the MLP on flattened pixels, preprocess dividing by
    255 before the CNN does, the hand-written backward chosen for conv nets, or a replay
    buffer storing whole stacks; a few updates must move the conv weights."""
    venv = gym.make_vec(
        "rlcore/DynamicObstacle-v0", num_envs=2, vectorization_mode="vector_entry_point"
    )
    agent = cls(
        venv,
        seed=0,
        batch_size=8,
        buffer_size=500,
        learning_starts=16,
        actor_hidden=(32, 32),
        critic_hidden=(32, 32),
        log_interval=20,
    )
    assert isinstance(agent.actor, ConvActor) and isinstance(agent.critic, ConvCritic)
    assert agent.critic.n_critics == (2 if cls is TD3 else 1)
    assert isinstance(agent.buffer, ImageReplayBuffer)
    assert agent.manual_backward is False
    with pytest.raises(ValueError, match="hand-written"):
        agent.manual_backward = True
    obs, _ = venv.reset(seed=1)
    assert agent.obs_to_tensor(obs).dtype == torch.uint8  # the CNN scales, not preprocess
    conv = agent.actor.encoder.convs[0].weight.detach().clone()
    critic_conv = agent.critic.encoders[0].convs[0].weight.detach().clone()
    agent.learn(40)
    assert agent.num_updates > 0
    assert not torch.equal(agent.critic.encoders[0].convs[0].weight, critic_conv)
    assert not torch.equal(agent.actor.encoder.convs[0].weight, conv)
    row = agent.history[-1]
    assert np.isfinite(row["critic_loss"]) and np.isfinite(row["q_mean"])
    actions = agent.act(obs)
    assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1)


def test_checkpoint_with_the_image_buffer_round_trips(tmp_path):
    """Bug caught: the ImageReplayBuffer's state missing from (or not loadable by) the
    tensor-only checkpoint: after load the buffer serves the same samples."""

    def make():
        return gym.make_vec(
            "rlcore/DynamicObstacle-v0", num_envs=2, vectorization_mode="vector_entry_point"
        )

    agent = DDPG(make(), seed=0, batch_size=8, buffer_size=300, learning_starts=16,
                 actor_hidden=(32, 32), critic_hidden=(32, 32))  # fmt: skip
    agent.learn(40)
    # saved mid-episode (a vector env always is): fine for the buffer's state
    agent.save(tmp_path / "a.pt", include_buffer=True, allow_mid_episode=True)
    loaded = DDPG.load(tmp_path / "a.pt", env=make())
    assert isinstance(loaded.buffer, ImageReplayBuffer) and len(loaded.buffer) == 40
    for x, y in zip(agent.buffer.sample(8), loaded.buffer.sample(8), strict=True):
        torch.testing.assert_close(x, y)
