"""rlcore.optim: flat parameters, Adam and gradient clipping against torch's own."""

import copy

import pytest
import torch

from rlcore.nn import MLP, EnsembleCritic
from rlcore.optim import Adam, FlatParameters, clip_grad_norm


def _loss(net, x):
    return net(x).pow(2).mean() + net(x).sin().sum()


def test_flat_parameters_are_views_and_gradients_accumulate_in_place():
    torch.manual_seed(0)
    net = MLP(3, (5, 4), 2)
    before = [p.detach().clone() for p in net.parameters()]
    flat = FlatParameters(net)
    assert flat.numel == sum(p.numel() for p in before)
    for p, b in zip(net.parameters(), before, strict=True):
        torch.testing.assert_close(p.detach(), b)  # values carried over
    flat.data.add_(1.0)
    assert all(
        torch.equal(p.detach(), b + 1.0) for p, b in zip(net.parameters(), before, strict=True)
    )
    x = torch.randn(7, 3)
    _loss(net, x).backward()
    reference = copy.deepcopy(net)
    for p in reference.parameters():
        p.grad = None
    _loss(reference, x).backward()
    expected = torch.cat([p.grad.reshape(-1) for p in reference.parameters()])
    torch.testing.assert_close(flat.grad, expected)
    flat.check()
    flat.zero_grad()
    assert flat.grad.abs().sum() == 0.0


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("weight_decay", [0.0, 1e-2])
def test_adam_matches_torch_adam(fused, weight_decay):
    torch.manual_seed(1)
    net = EnsembleCritic(3, 1, (6, 5), n_critics=2)
    ref = copy.deepcopy(net)
    ours = Adam(net, 3e-3, weight_decay=weight_decay)
    if not fused:
        ours._fused = False  # the portable formula
    theirs = torch.optim.Adam(ref.parameters(), lr=3e-3, weight_decay=weight_decay)
    for _ in range(25):
        obs, act = torch.randn(16, 3), torch.randn(16, 1)
        ours.zero_grad()
        net(obs, act).pow(2).mean().backward()
        ours.step()
        theirs.zero_grad()
        ref(obs, act).pow(2).mean().backward()
        theirs.step()
    for a, b in zip(net.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_adam_state_round_trip_and_mismatch():
    torch.manual_seed(2)
    net = MLP(2, (4,), 1)
    opt = Adam(net, 1e-2)
    opt.zero_grad()
    net(torch.randn(5, 2)).sum().backward()
    opt.step()
    state = opt.state_dict()
    other = Adam(copy.deepcopy(net), 1e-2)
    other.load_state_dict(state)
    torch.testing.assert_close(other.exp_avg_sq, opt.exp_avg_sq)
    assert float(other.step_count) == 1.0
    with pytest.raises(ValueError, match="holds 17 parameters, this network has 33"):
        Adam(MLP(2, (8,), 1), 1e-2).load_state_dict(state)
    with pytest.raises(ValueError, match="no 'step'"):
        other.load_state_dict({"state": {}, "param_groups": []})


def test_clip_grad_norm_matches_torch():
    torch.manual_seed(3)
    net = MLP(3, (8, 8), 2)
    ref = copy.deepcopy(net)
    opt = Adam(net, 1e-3)
    x = torch.randn(9, 3) * 10
    opt.zero_grad()
    _loss(net, x).backward()
    _loss(ref, x).backward()
    clip_grad_norm(opt.flat, 0.5)
    torch.nn.utils.clip_grad_norm_(ref.parameters(), 0.5)
    expected = torch.cat([p.grad.reshape(-1) for p in ref.parameters()])
    torch.testing.assert_close(opt.flat.grad, expected)
    assert torch.linalg.vector_norm(opt.flat.grad) == pytest.approx(0.5, rel=1e-4)


def test_replaced_gradients_are_refused_not_silently_ignored():
    net = MLP(2, (4,), 1)
    opt = Adam(net, 1e-2)
    net.zero_grad()  # sets every .grad to None: Adam would step on stale zeros
    net(torch.randn(3, 2)).sum().backward()
    with pytest.raises(RuntimeError, match="zero_grad"):
        opt.step()
