"""Network building blocks: MLP, Q-network (optionally dueling), box-scaled actor, ensemble critics."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
}


def _activation(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


def _uniform_(layer: nn.Linear, bound: float) -> None:
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)


# --- hand-written backward passes ---------------------------------------------------------
# The agents' fast path: for Linear layers with ReLU or Tanh between them, forward_cached()
# keeps each layer's input and backward_cached() writes the weight gradients straight into
# the parameters' .grad (with out=), the same kernels autograd would run, without building
# a graph or running its engine (which costs more than the matmuls for small networks).
# tests/test_manual_backward.py checks every one against autograd.

_threshold_backward_into = torch.ops.aten.threshold_backward.grad_input
_tanh_backward = torch.ops.aten.tanh_backward.default
_tanh_backward_into = torch.ops.aten.tanh_backward.grad_input


def _activation_backward_(grad: torch.Tensor, out: torch.Tensor, fn) -> torch.Tensor:
    """Gradient through relu or tanh from the activation's output, written into `grad`
    (always a fresh matmul result here: no new tensor)."""
    if fn is torch.relu:
        return _threshold_backward_into(grad, out, 0, grad_input=grad)
    return _tanh_backward_into(grad, out, grad_input=grad)


_FUNCTIONAL_ACTIVATIONS = {nn.ReLU: torch.relu, nn.Tanh: torch.tanh}  # those with a fast path


def _manual_activation(module: nn.Module):
    """torch.relu / torch.tanh for an nn.ReLU / nn.Tanh module, else None (no fast path)."""
    return _FUNCTIONAL_ACTIVATIONS.get(type(module))


_IN_PLACE = {torch.relu: torch.relu_, torch.tanh: torch.tanh_}


def _grad_of(param: torch.Tensor) -> torch.Tensor:
    """The .grad a hand-written backward writes into (out=None would drop it silently)."""
    grad = param.grad
    if grad is None:
        raise RuntimeError(
            "backward_cached writes into existing .grad tensors; build rlcore.optim.Adam "
            "(or FlatParameters) for this module first"
        )
    return grad


class MLP(nn.Sequential):
    """Linear layers with an activation between them (and optional BatchNorm after each hidden).

    `MLP(4, (64, 64), 2)` is 4 -> 64 -> act -> 64 -> act -> 2; no activation on the output.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int,
        *,
        activation: str = "relu",
        batch_norm: bool = False,
        final_layer_init: float | None = None,
    ) -> None:
        act = _activation(activation)
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers.append(nn.Linear(width, h))
            if batch_norm:
                layers.append(nn.BatchNorm1d(h))
            layers.append(act())
            width = h
        last = nn.Linear(width, out_dim)
        if final_layer_init is not None:
            _uniform_(last, final_layer_init)
        layers.append(last)
        super().__init__(*layers)
        self._plan: list | None = None

    def _apply(self, fn, recurse=True):
        self._plan = None  # .to()/.float() may replace parameter tensors: re-read them
        return super()._apply(fn, recurse)

    def _build_plan(self) -> list:
        """(weight, bias, then-fn) per Linear: calling F.linear on cached parameters skips
        nn.Module.__call__, which costs as much as the matmul itself for small nets."""
        plan: list = []
        for layer in self:
            if isinstance(layer, nn.Linear):
                plan.append([layer.weight, layer.bias, []])
            else:
                plan[-1][2].append(_FUNCTIONAL_ACTIVATIONS.get(type(layer), layer))
        return plan

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._run(x, None)

    @property
    def plan(self) -> list:
        if self._plan is None:
            self._plan = self._build_plan()
        return self._plan

    def _run(self, x: torch.Tensor, inputs: list[torch.Tensor] | None) -> torch.Tensor:
        in_place = not torch.is_grad_enabled()  # activations overwrite the fresh matmul output
        for weight, bias, then in self.plan:
            if inputs is not None:
                inputs.append(x)
            x = F.linear(x, weight, bias)
            for fn in then:
                x = _IN_PLACE.get(fn, fn)(x) if in_place else fn(x)
        return x

    def has_manual_backward(self) -> bool:
        """True when backward_cached() covers this net: Linear layers, ReLU or Tanh between."""
        plan = self.plan
        return all(
            len(then) == (1 if i < len(plan) - 1 else 0) and all(fn in _IN_PLACE for fn in then)
            for i, (_, _, then) in enumerate(plan)
        )

    def forward_cached(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """forward() without autograd, plus each layer's input for backward_cached()."""
        inputs: list[torch.Tensor] = []
        with torch.no_grad():
            x = self._run(x, inputs)
        return x, inputs

    @torch.no_grad()
    def backward_cached(self, inputs: list[torch.Tensor], grad_out: torch.Tensor) -> None:
        """Write d loss / d parameters into every parameter's .grad, given d loss / d output.

        Overwrites the gradients (no accumulation). Needs has_manual_backward().
        """
        plan = self.plan
        grad = grad_out
        for i in range(len(plan) - 1, -1, -1):
            weight, bias, _ = plan[i]
            torch.mm(grad.t(), inputs[i], out=_grad_of(weight))
            torch.sum(grad, 0, out=_grad_of(bias))
            if i > 0:
                grad = _activation_backward_(grad.mm(weight), inputs[i], plan[i - 1][2][0])


class QNetwork(nn.Module):
    """Q(s, .) for discrete actions: an MLP, or a dueling head V(s) + A(s, a) - mean_a A(s, a)."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int] = (64, 64),
        *,
        dueling: bool = False,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        self.dueling = dueling
        if not dueling:
            self.body = MLP(obs_dim, hidden, n_actions, activation=activation)
            return
        if not hidden:
            raise ValueError("a dueling QNetwork needs at least one hidden layer")
        self.body = nn.Sequential(
            MLP(obs_dim, hidden[:-1], hidden[-1], activation=activation), _activation(activation)()
        )
        self.value = nn.Linear(hidden[-1], 1)
        self.advantage = nn.Linear(hidden[-1], n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        features = self.body(obs)
        if not self.dueling:
            return features
        adv = self.advantage(features)
        return self.value(features) + adv - adv.mean(dim=1, keepdim=True)

    def has_manual_backward(self) -> bool:
        return not self.dueling and self.body.has_manual_backward()

    def forward_cached(self, obs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """forward() without autograd, plus each layer's input (needs has_manual_backward())."""
        return self.body.forward_cached(obs)

    def backward_cached(self, inputs: list[torch.Tensor], grad_q: torch.Tensor) -> None:
        """Write d loss / d parameters into .grad, given d loss / d Q(s, .)."""
        self.body.backward_cached(inputs, grad_q)


def unit_to_box(y, low, half_range, high):
    """The [-1, 1] -> Box map, per dimension: low + (y + 1) * half_range, half_range =
    (high - low) / 2, then clipped into [low, high] (rounding must not leave the box).

    numpy arrays (clipped in place: y's result is a fresh array) or torch tensors alike;
    the one definition behind DDPG's exploration actions, Actor.to_box and REINFORCE.
    """
    box = low + (y + 1.0) * half_range
    if isinstance(box, np.ndarray):  # maximum/minimum with out=: np.clip's wrapper costs more
        return np.minimum(np.maximum(box, low, out=box), high, out=box)
    return torch.minimum(torch.maximum(box, low), high)


class Actor(nn.Module):
    """Deterministic policy: an MLP with tanh output in [-1, 1], mapped affinely to the Box.

    The map uses each dimension's own low/high: action = low + (y + 1) / 2 * (high - low)
    (`unit_to_box`). `forward_normalized` returns y itself, which the TD3 target smoothing
    works on. `batch_norm=True` normalises the state input and every hidden layer
    (Lillicrap et al. 2016, section 7: "the state input and all layers of the mu network").
    """

    def __init__(
        self,
        obs_dim: int,
        low: np.ndarray,
        high: np.ndarray,
        hidden: Sequence[int] = (400, 300),
        *,
        activation: str = "relu",
        batch_norm: bool = False,
        final_layer_init: float | None = None,
    ) -> None:
        super().__init__()
        low_t = torch.as_tensor(np.asarray(low, dtype=np.float32).reshape(-1))
        high_t = torch.as_tensor(np.asarray(high, dtype=np.float32).reshape(-1))
        if not (torch.isfinite(low_t).all() and torch.isfinite(high_t).all()):
            raise ValueError("Actor needs a bounded action box (finite low and high)")
        self.net = MLP(
            obs_dim,
            hidden,
            low_t.numel(),
            activation=activation,
            batch_norm=batch_norm,
            final_layer_init=final_layer_init,
        )
        self.register_buffer("scale", (high_t - low_t) / 2)
        self.register_buffer("center", (high_t + low_t) / 2)
        # The box itself, for unit_to_box; not saved (checkpoints hold scale and center).
        self.register_buffer("low", low_t, persistent=False)
        self.register_buffer("high", high_t, persistent=False)
        self.input_norm = nn.BatchNorm1d(obs_dim) if batch_norm else None

    def forward_normalized(self, obs: torch.Tensor) -> torch.Tensor:
        if self.input_norm is not None:
            obs = self.input_norm(obs)
        return torch.tanh(self.net(obs))

    def pre_tanh(self, obs: torch.Tensor) -> torch.Tensor:
        """The output before the tanh (forward_normalized = tanh of it)."""
        if self.input_norm is not None:
            obs = self.input_norm(obs)
        return self.net(obs)

    def to_box(self, y: torch.Tensor) -> torch.Tensor:
        """Actions in [-1, 1] -> the Box (unit_to_box)."""
        return unit_to_box(y, self.low, self.scale, self.high)

    def to_normalized(self, action: torch.Tensor) -> torch.Tensor:
        return (action - self.center) / self.scale

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.to_box(self.forward_normalized(obs))

    def has_manual_backward(self) -> bool:
        return self.input_norm is None and self.net.has_manual_backward()

    def forward_cached(self, obs: torch.Tensor) -> tuple[torch.Tensor, tuple]:
        """forward_normalized() without autograd, plus what backward_cached() needs."""
        pre_tanh, inputs = self.net.forward_cached(obs)
        y = torch.tanh(pre_tanh)
        return y, (inputs, y)

    @torch.no_grad()
    def backward_cached(self, cache: tuple, grad_y: torch.Tensor) -> None:
        """Write d loss / d parameters into .grad, given d loss / d forward_normalized()."""
        inputs, y = cache
        self.net.backward_cached(inputs, _tanh_backward(grad_y, y))


class EnsembleLinear(nn.Module):
    """`n` independent linear layers applied in one batched matmul: (n, B, in) -> (n, B, out)."""

    def __init__(self, n: int, in_dim: int, out_dim: int, init_bound: float | None = None):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        # Same default as nn.Linear: U(-1/sqrt(in), 1/sqrt(in)) for weights and biases.
        bound = init_bound if init_bound is not None else 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)

    def forward_member(self, x: torch.Tensor, i: int) -> torch.Tensor:
        """Only member `i`, input (B, in) -> (B, out)."""
        return torch.addmm(self.bias[i], x, self.weight[i])


class EnsembleBatchNorm(nn.Module):
    """BatchNorm over features, separately for each ensemble member: (n, B, h)."""

    def __init__(self, n: int, width: int) -> None:
        super().__init__()
        self.n, self.width = n, width
        self.bn = nn.BatchNorm1d(n * width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, b, h = x.shape
        y = self.bn(x.transpose(0, 1).reshape(b, n * h))
        return y.reshape(b, n, h).transpose(0, 1)

    def forward_member(self, x: torch.Tensor, i: int) -> torch.Tensor:
        h = self.width
        bn = self.bn
        use_batch = bn.training or bn.running_mean is None
        return nn.functional.batch_norm(
            x,
            None if use_batch else bn.running_mean[i * h : (i + 1) * h],
            None if use_batch else bn.running_var[i * h : (i + 1) * h],
            bn.weight[i * h : (i + 1) * h],
            bn.bias[i * h : (i + 1) * h],
            training=use_batch,
            eps=bn.eps,
        )


class EnsembleCritic(nn.Module):
    """`n_critics` Q(s, a) networks evaluated together in one batched pass.

    Weights are stacked (n, in, out) and applied with batched matmuls, so the twin critics
    of TD3 cost one set of kernels, not two Python calls. `q1` evaluates the first critic
    only (the actor loss needs just that one).

    `action_layer`: the hidden layer whose input the action joins: 0 = with the state at
    the input; Lillicrap et al. 2016 use 1 ("actions were not included until the 2nd hidden
    layer of Q"). `batch_norm=True` normalises the state path before the action joins: the
    state input and hidden layers 0 .. action_layer - 1 (their "all layers of the Q network
    prior to the action input"). The hand-written backward covers action_layer=0 without
    batch norm; other nets take the plain-ops path that autograd differentiates.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (400, 300),
        *,
        n_critics: int = 2,
        activation: str = "relu",
        batch_norm: bool = False,
        final_layer_init: float | None = None,
        action_layer: int = 0,
    ) -> None:
        super().__init__()
        if not (isinstance(action_layer, int) and 0 <= action_layer < len(hidden)):
            raise ValueError(
                f"EnsembleCritic.action_layer must be a hidden-layer index in "
                f"[0, {len(hidden) - 1}], got {action_layer!r}"
            )
        self.n_critics = n_critics
        self.action_layer = action_layer
        in_widths = [obs_dim, *hidden[:-1]]
        in_widths[action_layer] += action_dim
        self.layers = nn.ModuleList(
            EnsembleLinear(n_critics, a, b) for a, b in zip(in_widths, hidden, strict=True)
        )
        self.state_norm = EnsembleBatchNorm(n_critics, obs_dim) if batch_norm else None
        self.norms = nn.ModuleList(
            EnsembleBatchNorm(n_critics, h) if batch_norm and j < action_layer else nn.Identity()
            for j, h in enumerate(hidden)
        )
        self.out = EnsembleLinear(n_critics, hidden[-1], 1, init_bound=final_layer_init)
        self.act = _activation(activation)()

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """All critics: returns (n_critics, B)."""
        return self._run(obs, action, None)

    def _run(
        self, obs: torch.Tensor, action: torch.Tensor, inputs: list[torch.Tensor] | None
    ) -> torch.Tensor:
        if self.action_layer or self.state_norm is not None:
            return self._run_general(obs, action)
        x = torch.cat([obs, action], dim=1).expand(self.n_critics, -1, -1)
        act = _manual_activation(self.act) or self.act
        if not torch.is_grad_enabled():
            act = _IN_PLACE.get(act, act)  # overwrite the fresh matmul output
        for layer, norm in zip(self.layers, self.norms, strict=True):
            if inputs is not None:
                inputs.append(x)
            x = torch.baddbmm(layer.bias, x, layer.weight)  # = layer(x), without __call__
            if type(norm) is not nn.Identity:
                x = norm(x)
            x = act(x)
        if inputs is not None:
            inputs.append(x)
        return torch.baddbmm(self.out.bias, x, self.out.weight).squeeze(-1)

    def _run_general(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """forward() for any action_layer and batch norm, in plain ops (no cached inputs)."""
        n = self.n_critics
        x = obs.expand(n, -1, -1)
        if self.state_norm is not None:
            x = self.state_norm(x)
        for j, (layer, norm) in enumerate(zip(self.layers, self.norms, strict=True)):
            if j == self.action_layer:
                x = torch.cat([x, action.expand(n, -1, -1)], dim=2)
            x = self.act(norm(layer(x)))
        return self.out(x).squeeze(-1)

    def q1(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The first critic only: returns (B,)."""
        x = obs
        if self.state_norm is not None:
            x = self.state_norm.forward_member(x, 0)
        for j, (layer, norm) in enumerate(zip(self.layers, self.norms, strict=True)):
            if j == self.action_layer:
                x = torch.cat([x, action], dim=1)
            x = layer.forward_member(x, 0)
            if isinstance(norm, EnsembleBatchNorm):
                x = norm.forward_member(x, 0)
            x = self.act(x)
        return self.out.forward_member(x, 0).squeeze(-1)

    def has_manual_backward(self) -> bool:
        """True when forward_cached()/backward_cached() cover this net (ReLU or Tanh, no BN)."""
        no_norms = self.state_norm is None and all(type(n) is nn.Identity for n in self.norms)
        return no_norms and self.action_layer == 0 and _manual_activation(self.act) is not None

    def forward_cached(
        self, obs: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """forward() without autograd, (n_critics, B), plus each layer's input."""
        inputs: list[torch.Tensor] = []
        with torch.no_grad():
            q = self._run(obs, action, inputs)
        return q, inputs

    @torch.no_grad()
    def backward_cached(self, inputs: list[torch.Tensor], grad_q: torch.Tensor) -> None:
        """Write d loss / d parameters into .grad, given d loss / d q of shape (n_critics, B)."""
        act = _manual_activation(self.act)
        layers = [*self.layers, self.out]
        grad = grad_q.unsqueeze(-1)
        for i in range(len(layers) - 1, -1, -1):
            layer = layers[i]
            torch.bmm(inputs[i].transpose(1, 2), grad, out=_grad_of(layer.weight))
            torch.sum(grad, 1, keepdim=True, out=_grad_of(layer.bias))
            if i > 0:
                grad = torch.bmm(grad, layer.weight.transpose(1, 2))
                grad = _activation_backward_(grad, inputs[i], act)

    @torch.no_grad()
    def q1_action_grad(
        self, obs: torch.Tensor, action: torch.Tensor, grad_q1: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(q1, d loss / d action) for the first critic, given d loss / d q1 of shape (B, 1);
        no parameter gradients (the deterministic policy gradient needs only these)."""
        act = _manual_activation(self.act)
        act_in_place = _IN_PLACE[act]
        layers = [*self.layers, self.out]
        x = torch.cat([obs, action], dim=1)
        inputs = []
        for layer in self.layers:
            inputs.append(x)
            x = act_in_place(torch.addmm(layer.bias[0], x, layer.weight[0]))
        inputs.append(x)
        q1 = torch.addmm(self.out.bias[0], x, self.out.weight[0]).squeeze(-1)
        grad = grad_q1
        for i in range(len(layers) - 1, -1, -1):
            grad = grad.mm(layers[i].weight[0].t())
            if i > 0:
                grad = _activation_backward_(grad, inputs[i], act)
        return q1, grad[:, obs.shape[1] :]


class GaussianPolicyHead(nn.Module):
    """Diagonal Gaussian over pre-squash actions: mean from an MLP, state-independent log-std."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int], log_std_init: float):
        super().__init__()
        self.mean = MLP(obs_dim, hidden, action_dim, activation="tanh")
        self.log_std = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mean(obs), self.log_std.exp())


# --- convolutional nets for image observations ----------------------------------------------
# Lillicrap et al. 2016, section 7 (pixels): 3 conv layers of 32 filters, FC layers, the
# action into the critic's first FC layer, final layer U(+-3e-4). Trained with autograd:
# has_manual_backward() is False, so DDPG picks AutogradGradients for them.

CNN_FINAL_LAYER_INIT = 3e-4
"""Final-layer init of the image nets when none is configured (Lillicrap et al. 2016, pixels)."""


def _conv_options(name: str, batch_norm: bool, final_layer_init: float | None) -> float:
    """The image nets' final-layer bound (None: CNN_FINAL_LAYER_INIT); no batch norm."""
    if batch_norm:
        raise ValueError(f"{name} has no batch norm: set batch_norm=False for image observations")
    return CNN_FINAL_LAYER_INIT if final_layer_init is None else final_layer_init


class ConvEncoder(nn.Module):
    """uint8 images (B, C, H, W) -> features (B, out_dim): `channels` conv layers with ReLU.

    The [0, 255] -> [0, 1] scaling happens here and only here: float input is refused, so
    an image divided by 255 before the net (scaled twice) or not at all cannot slip in.
    Flattened input (B, C*H*W) is reshaped to `obs_shape`.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        channels: Sequence[int] = (32, 32, 32),
        kernel_size: int = 3,
        stride: int = 2,
    ) -> None:
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f"ConvEncoder needs a (C, H, W) image shape, got {tuple(obs_shape)}")
        self.obs_shape = tuple(int(s) for s in obs_shape)
        layers: list[nn.Module] = []
        width = self.obs_shape[0]
        for c in channels:
            layers += [nn.Conv2d(width, c, kernel_size, stride), nn.ReLU()]
            width = c
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():
            self.out_dim = int(self.convs(torch.zeros(1, *self.obs_shape)).numel())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dtype != torch.uint8:
            raise TypeError(
                f"ConvEncoder takes uint8 images and scales them itself, got {obs.dtype}: "
                "pass the raw observation (not divided by 255)"
            )
        x = obs.reshape(obs.shape[0], *self.obs_shape).float().mul_(1.0 / 255.0)
        return self.convs(x).flatten(1)


class ConvActor(Actor):
    """Actor on images: ConvEncoder -> FC `hidden` (ReLU) -> tanh, mapped to the Box.

    Same interface as Actor (forward_normalized, to_box, ...); no hand-written backward.
    `final_layer_init` None: U(+-CNN_FINAL_LAYER_INIT). `encoder`: another net's
    ConvEncoder (the critic's) to use instead of an own one, see `share_encoder`.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        low: np.ndarray,
        high: np.ndarray,
        hidden: Sequence[int] = (200, 200),
        *,
        channels: Sequence[int] = (32, 32, 32),
        batch_norm: bool = False,
        final_layer_init: float | None = None,
        encoder: ConvEncoder | None = None,
    ) -> None:
        bound = _conv_options("ConvActor", batch_norm, final_layer_init)
        own = encoder is None
        if own:
            encoder = ConvEncoder(obs_shape, channels)
        super().__init__(encoder.out_dim, low, high, hidden, final_layer_init=bound)
        if own:
            self.encoder = encoder
        else:
            self.share_encoder(encoder)

    @property
    def shares_encoder(self) -> bool:
        """True when the encoder is another net's (not a submodule of this actor)."""
        return "encoder" not in self._modules

    def share_encoder(self, encoder: ConvEncoder) -> None:
        """Use `encoder` (e.g. the critic's) without owning it, as SAC-AE / DrQ do: it is not
        a submodule (not in parameters(), state_dict() or the actor's optimiser), and its
        features are computed without gradient, so the actor loss never trains it."""
        if not isinstance(encoder, ConvEncoder):
            raise TypeError(f"ConvActor.share_encoder needs a ConvEncoder, got {type(encoder)}")
        if encoder.out_dim != self.net[0].in_features:
            raise ValueError(
                f"ConvActor.share_encoder: encoder gives {encoder.out_dim} features, the "
                f"actor's first layer takes {self.net[0].in_features}"
            )
        self._modules.pop("encoder", None)
        object.__setattr__(self, "encoder", encoder)  # a plain attribute, not registered

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """Encoder features; detached (no graph at all) when the encoder is shared."""
        if self.shares_encoder:
            with torch.no_grad():
                return self.encoder(obs)
        return self.encoder(obs)

    def pre_tanh(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.features(obs))

    def forward_normalized(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.pre_tanh(obs))

    def has_manual_backward(self) -> bool:
        return False


class ConvCritic(nn.Module):
    """`n_critics` Q(s, a) nets on images, each with its own ConvEncoder; the action joins
    the features at FC layer `action_layer` (0: the first FC layer, as Lillicrap et al.).

    Same interface as EnsembleCritic: forward -> (n_critics, B), q1 -> (B,).
    `final_layer_init` None: U(+-CNN_FINAL_LAYER_INIT).
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        action_dim: int,
        hidden: Sequence[int] = (200, 200),
        *,
        n_critics: int = 1,
        channels: Sequence[int] = (32, 32, 32),
        batch_norm: bool = False,
        final_layer_init: float | None = None,
        action_layer: int = 0,
    ) -> None:
        super().__init__()
        bound = _conv_options("ConvCritic", batch_norm, final_layer_init)
        if not (isinstance(action_layer, int) and 0 <= action_layer < len(hidden)):
            raise ValueError(
                f"ConvCritic.action_layer must be an FC-layer index in [0, {len(hidden) - 1}], "
                f"got {action_layer!r}"
            )
        self.n_critics = n_critics
        self.action_layer = action_layer
        self.encoders = nn.ModuleList(ConvEncoder(obs_shape, channels) for _ in range(n_critics))
        widths = [self.encoders[0].out_dim, *hidden[:-1]]  # each FC layer's input
        widths[action_layer] += action_dim
        self.heads = nn.ModuleList()
        for _ in range(n_critics):
            layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths, hidden, strict=True))
            last = nn.Linear(hidden[-1], 1)
            _uniform_(last, bound)
            layers.append(last)
            self.heads.append(layers)

    def _member(self, i: int, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = self.encoders[i](obs)
        layers = self.heads[i]
        for j, layer in enumerate(layers[:-1]):
            if j == self.action_layer:
                x = torch.cat([x, action], dim=1)
            x = torch.relu(layer(x))
        return layers[-1](x).squeeze(-1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """All critics: returns (n_critics, B)."""
        return torch.stack([self._member(i, obs, action) for i in range(self.n_critics)])

    def q1(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The first critic only: returns (B,)."""
        return self._member(0, obs, action)

    def has_manual_backward(self) -> bool:
        return False
