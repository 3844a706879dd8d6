"""Frozen, validated configuration dataclasses, one per algorithm.

Field names follow Stable-Baselines3 where the meaning is the same. Defaults are those of
each algorithm's original paper (never tuned to one environment), except DDPG's: its
paper's settings learn poorly, so its defaults are Stable-Baselines3's and the paper's are
the preset `DDPGConfig.lillicrap2016()`. Settings of the applied papers live in
`experiments`. Every config validates itself at construction: a bad value raises
`ValueError` naming the field and the allowed range. Configs round-trip through JSON.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from dataclasses import dataclass
from typing import Any, ClassVar

Schedule = tuple[tuple[int, float], ...]
"""A piecewise-linear schedule: ((step, value), ...) with increasing steps; constant outside."""


def schedule_value(schedule: Schedule, step: int) -> float:
    """Value of a piecewise-linear schedule at `step` (held constant before/after the ends)."""
    if step <= schedule[0][0]:
        return float(schedule[0][1])
    for (s0, v0), (s1, v1) in itertools.pairwise(schedule):
        if step < s1:
            return float(v0 + (v1 - v0) * (step - s0) / (s1 - s0))
    return float(schedule[-1][1])


# --- validation helpers -------------------------------------------------------------------


def _fail(cls_name: str, name: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"{cls_name}.{name} must be {allowed}, got {value!r}")


def check_range(
    obj: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> None:
    """Raise ValueError naming `name` unless low (<|<=) value (<|<=) high."""
    value = getattr(obj, name)
    cls_name = type(obj).__name__
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    allowed = f"{'an integer' if integer else 'a number'} in {lo}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}{hi}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(cls_name, name, value, allowed)
    if integer and not float(value).is_integer():
        raise _fail(cls_name, name, value, allowed)
    if not math.isfinite(value) and not (high is None and value == math.inf):
        raise _fail(cls_name, name, value, allowed)
    if low is not None and (value < low or (low_open and value == low)):
        raise _fail(cls_name, name, value, allowed)
    if high is not None and (value > high or (high_open and value == high)):
        raise _fail(cls_name, name, value, allowed)


def check_choice(obj: Any, name: str, choices: tuple[Any, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise _fail(type(obj).__name__, name, value, f"one of {choices}")


def check_hidden(obj: Any, name: str, allow_empty: bool = False) -> None:
    value = getattr(obj, name)
    ok = isinstance(value, tuple) and all(
        isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in value
    )
    if not ok or (not allow_empty and len(value) == 0):
        raise _fail(type(obj).__name__, name, value, "a tuple of positive layer widths")


def check_schedule(obj: Any, name: str, low: float, high: float) -> None:
    value = getattr(obj, name)
    allowed = f"a non-empty tuple of (step, value) pairs with increasing steps >= 0 and values in [{low}, {high}]"
    try:
        steps = [int(s) for s, _ in value]
        values = [float(v) for _, v in value]
    except (TypeError, ValueError):
        raise _fail(type(obj).__name__, name, value, allowed) from None
    if (
        not steps
        or steps[0] < 0
        or any(b <= a for a, b in itertools.pairwise(steps))
        or any(not (low <= v <= high) for v in values)
    ):
        raise _fail(type(obj).__name__, name, value, allowed)


def _as_tuple(value: Any) -> Any:
    """JSON lists back to the tuples the dataclasses use (nested for schedules)."""
    if isinstance(value, list):
        return tuple(_as_tuple(v) for v in value)
    return value


# --- base ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class BaseConfig:
    """Fields and behaviour shared by every algorithm's config."""

    algorithm: ClassVar[str] = ""

    gamma: float = 0.99
    max_grad_norm: float | None = None
    log_interval: int = 1000
    """Timesteps between rows of `agent.history`."""
    flush_denormal: bool = True
    """learn() runs with `torch.set_flush_denormal(True)` (subnormal floats read and written
    as zero; x86/ARM CPUs) and sets it back to False, PyTorch's default, when it returns.
    Subnormals in Adam's second-moment estimates made its step ~1.7x slower here."""

    def __post_init__(self) -> None:
        # Normalise list-valued fields to tuples so configs are hashable and JSON round-trips.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, _as_tuple(value))
        self.validate()

    def validate(self) -> None:
        check_range(self, "gamma", 0.0, 1.0)
        if self.max_grad_norm is not None:
            check_range(self, "max_grad_norm", 0.0, None, low_open=True)
        check_range(self, "log_interval", 1, None, integer=True)
        check_choice(self, "flush_denormal", (True, False))

    def replace(self, **changes: Any):
        """A copy with some fields changed (validated); unknown names raise TypeError."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(
                f"{type(self).__name__} has no field(s) {unknown}; valid fields: {sorted(names)}"
            )
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}")
        return cls(**{k: _as_tuple(v) for k, v in data.items()})

    @classmethod
    def from_json(cls, text: str):
        return cls.from_dict(json.loads(text))


# --- off-policy -----------------------------------------------------------------------------


@dataclass(frozen=True)
class OffPolicyConfig(BaseConfig):
    """Replay and update-ratio fields shared by DQN, DDPG and TD3."""

    buffer_size: int = 1_000_000
    learning_starts: int = 1000
    """Transitions of uniform random actions before learning starts (the not-real reset
    step of a next-step autoreset vector env is not counted, nor in any other budget)."""
    batch_size: int = 100
    tau: float = 0.005
    train_freq: int = 1
    """Vector steps (env.step calls, one transition per env) per round of `gradient_steps`
    updates, Stable-Baselines3's meaning: with n envs, train_freq=4 is one round per 4n
    transitions. On a single env the two counts agree."""
    gradient_steps: int = 1

    def validate(self) -> None:
        super().validate()
        check_range(self, "buffer_size", 1, None, integer=True)
        check_range(self, "learning_starts", 0, None, integer=True)
        check_range(self, "batch_size", 1, None, integer=True)
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"{type(self).__name__}.batch_size must be at most buffer_size "
                f"({self.buffer_size}), got {self.batch_size}"
            )
        check_range(self, "tau", 0.0, 1.0, low_open=True)
        check_range(self, "train_freq", 1, None, integer=True)
        check_range(self, "gradient_steps", 0, None, integer=True)


@dataclass(frozen=True)
class DQNConfig(OffPolicyConfig):
    """Double DQN (van Hasselt, Guez & Silver 2016), with the Nature-DQN hyperparameters.

    Mnih et al. 2015, Extended Data Table 1: replay start 50,000 and epsilon 1 -> 0.1 over
    1,000,000 (the table's "frames", taken as env steps as Stable-Baselines3 does), an
    update every 4 steps, and a target update every 10,000 parameter updates, which is
    `target_update_interval=40_000` env steps at train_freq=4. The paper
    uses RMSProp; rlcore uses Adam (as Stable-Baselines3 does). `hidden` replaces the Atari
    CNN with an MLP for vector observations.
    """

    algorithm: ClassVar[str] = "DQN"

    learning_rate: float = 2.5e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 50_000
    batch_size: int = 32
    tau: float = 1.0
    train_freq: int = 4
    target_update_interval: int = 40_000
    """Transitions (env steps summed over envs, Stable-Baselines3's unit) between target
    updates: a hard copy if tau == 1, else a Polyak step with tau. Nature DQN's 10,000
    counts parameter updates: at train_freq=4 and gradient_steps=1 that is 40,000 env steps,
    this default. (SB3's own default is 10_000 env steps, i.e. 2,500 updates.)"""
    exploration_schedule: Schedule = ((0, 1.0), (1_000_000, 0.1))
    """Epsilon over environment steps (piecewise linear)."""
    double: bool = True
    dueling: bool = False
    hidden: tuple[int, ...] = (64, 64)
    loss: str = "huber"

    def validate(self) -> None:
        super().validate()
        check_range(self, "learning_rate", 0.0, None, low_open=True)
        check_range(self, "target_update_interval", 1, None, integer=True)
        check_schedule(self, "exploration_schedule", 0.0, 1.0)
        check_choice(self, "double", (True, False))
        check_choice(self, "dueling", (True, False))
        check_hidden(self, "hidden", allow_empty=True)
        check_choice(self, "loss", ("huber", "mse"))


@dataclass(frozen=True)
class ActorCriticConfig(OffPolicyConfig):
    """Fields of the one DDPG/TD3 implementation (`rlcore.ddpg`)."""

    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    actor_hidden: tuple[int, ...] = (400, 300)
    critic_hidden: tuple[int, ...] = (400, 300)
    n_critics: int = 2
    """2 = clipped double-Q (TD3): the target uses the min of the twin target critics."""
    policy_delay: int = 2
    """Critic updates per actor-and-target update."""
    target_policy_noise: float = 0.2
    """Std of the target-policy smoothing noise, in normalised action units ([-1, 1])."""
    target_noise_clip: float = 0.5
    action_noise: float = 0.1
    """Exploration noise std as a fraction of the half-range of the action box."""
    noise_type: str = "gaussian"
    ou_theta: float = 0.15
    noise_schedule: Schedule | None = None
    """Multiplier of `action_noise` over environment steps (piecewise linear)."""
    epsilon_schedule: Schedule | None = None
    """Probability of a uniform random action over environment steps (None: never)."""
    batch_norm: bool = False
    """Batch norm where Lillicrap et al. 2016 put it: the actor's state input and every
    hidden layer; the critic's state input and its hidden layers before the action joins
    (with critic_action_layer=0, the state input only). Acting and targets use the running
    statistics (eval mode); the target nets copy the online nets' statistics."""
    critic_weight_decay: float = 0.0
    """Coupled L2 (added to the gradient, as torch.optim.Adam) on every critic parameter."""
    final_layer_init: float | None = None
    """If set, the last layers of actor and critic start uniform in +-this (DDPG: 3e-3)."""
    critic_action_layer: int = 0
    """Hidden layer of the critic whose input the action joins: 0 = the input layer, with
    the state; 1 = the second hidden layer (Lillicrap et al. 2016)."""
    shared_encoder: bool = False
    """Image observations only: the actor uses the critic's (first) conv encoder, its
    features detached, so only the critic's TD loss trains the encoder (SAC-AE, DrQ); the
    target actor uses the target critic's encoder."""
    pre_tanh_penalty: float = 0.0
    """Adds pre_tanh_penalty * mean(u^2) to the actor loss, u the actor's output before its
    tanh, to keep the tanh out of saturation (0: off; > 0 trains the actor with autograd)."""
    image_shift: int = 0
    """Image observations only: every sampled s and s' is shifted by up to this many pixels
    (padded, randomly cropped back; DrQ's augmentation, 4 for 84 x 84); 0: off."""

    def validate(self) -> None:
        super().validate()
        check_range(self, "actor_lr", 0.0, None, low_open=True)
        check_range(self, "critic_lr", 0.0, None, low_open=True)
        check_hidden(self, "actor_hidden", allow_empty=True)
        check_hidden(self, "critic_hidden")
        check_choice(self, "n_critics", (1, 2))
        check_range(self, "policy_delay", 1, None, integer=True)
        check_range(self, "target_policy_noise", 0.0, None)
        check_range(self, "target_noise_clip", 0.0, None)
        check_range(self, "action_noise", 0.0, None)
        check_choice(self, "noise_type", ("gaussian", "ou"))
        check_range(self, "ou_theta", 0.0, 1.0)
        if self.noise_schedule is not None:
            check_schedule(self, "noise_schedule", 0.0, 1e6)
        if self.epsilon_schedule is not None:
            check_schedule(self, "epsilon_schedule", 0.0, 1.0)
        check_choice(self, "batch_norm", (True, False))
        check_range(self, "critic_weight_decay", 0.0, None)
        if self.final_layer_init is not None:
            check_range(self, "final_layer_init", 0.0, None, low_open=True)
        check_range(self, "critic_action_layer", 0, len(self.critic_hidden) - 1, integer=True)
        check_choice(self, "shared_encoder", (True, False))
        check_range(self, "pre_tanh_penalty", 0.0, None)
        check_range(self, "image_shift", 0, None, integer=True)


@dataclass(frozen=True)
class TD3Config(ActorCriticConfig):
    """TD3 (Fujimoto, van Hoof & Meger 2018), Table 3 of the paper.

    Adam lr 1e-3 for both nets, (400, 300) hidden, batch 100, tau 0.005, exploration
    N(0, 0.1), target smoothing N(0, 0.2) clipped to 0.5, policy delay 2, 10k warm-up steps.
    """

    algorithm: ClassVar[str] = "TD3"

    learning_starts: int = 10_000


@dataclass(frozen=True)
class DDPGConfig(ActorCriticConfig):
    """DDPG with the modern defaults of Stable-Baselines3's DDPG (2.x).

    SB3's DDPG is Fujimoto et al. 2018's re-tuned DDPG ("OurDDPG", TD3 paper section 6.1)
    with batch 256: Adam lr 1e-3 for both nets, (400, 300) hidden, tau 0.005, 100 warm-up
    steps, no batch norm, no critic L2, the action at the critic's input; one critic, no
    delay, no target smoothing. SB3 adds no exploration noise by default; rlcore adds the
    TD3 paper's N(0, 0.1) (Gaussian, std as a fraction of the half-range of the box).

    Lillicrap et al. 2016's own settings (batch norm, critic L2 1e-2, OU noise, tau 1e-3,
    the action at the critic's second layer) are `DDPGConfig.lillicrap2016()`: on
    Pendulum-v1 they learn far slower (docs/algorithms.md, "DDPG defaults").
    """

    algorithm: ClassVar[str] = "DDPG"

    batch_size: int = 256
    learning_starts: int = 100
    n_critics: int = 1
    policy_delay: int = 1
    target_policy_noise: float = 0.0

    @classmethod
    def lillicrap2016(cls, **changes: Any) -> DDPGConfig:
        """Lillicrap et al. 2016, section 7 (low-dimensional observations), `changes` on top.

        Adam lr 1e-4 (actor) / 1e-3 (critic) with L2 weight decay 1e-2 on the critic,
        (400, 300) hidden, batch 64, tau 0.001, gamma 0.99, Ornstein-Uhlenbeck noise theta
        0.15 sigma 0.2, final layers (weights and biases) uniform in +-3e-3, the others
        U(+-1/sqrt(fan-in)) (PyTorch's default), batch norm on the state input and every
        layer of the actor and on the critic's state path up to the action, which joins at
        the second hidden layer. The paper gives no warm-up: learning starts once one
        minibatch is stored. rlcore's Adam applies the L2 to every critic parameter (biases
        and batch-norm scales too), as torch.optim.Adam(weight_decay=) does.
        """
        return cls(**{**DDPG_LILLICRAP2016, **changes})


DDPG_LILLICRAP2016: dict[str, Any] = {
    "actor_lr": 1e-4,
    "critic_lr": 1e-3,
    "critic_weight_decay": 1e-2,
    "actor_hidden": (400, 300),
    "critic_hidden": (400, 300),
    "critic_action_layer": 1,
    "batch_size": 64,
    "learning_starts": 64,
    "tau": 0.001,
    "gamma": 0.99,
    "noise_type": "ou",
    "action_noise": 0.2,
    "ou_theta": 0.15,
    "final_layer_init": 3e-3,
    "batch_norm": True,
}
"""The fields `DDPGConfig.lillicrap2016()` sets (Lillicrap et al. 2016, section 7)."""


# --- on-policy -------------------------------------------------------------------------------


@dataclass(frozen=True)
class REINFORCEConfig(BaseConfig):
    """REINFORCE (Williams 1992) with a baseline: Monte-Carlo returns over a batch of episodes.

    Williams gives no hyperparameters; these are conventional small-problem defaults.
    """

    algorithm: ClassVar[str] = "REINFORCE"

    learning_rate: float = 1e-3
    value_lr: float = 1e-3
    batch_episodes: int = 10
    baseline: str = "value"
    """"value": a learned V(s) fit by MSE; "mean": the batch-mean return; "none"."""
    normalize_returns: bool = False
    """Standardise the score-function weights (G_t - b(s_t)) across the batch."""
    ent_coef: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    value_hidden: tuple[int, ...] = (64, 64)
    action_squash: str = "tanh"
    """Continuous actions: "tanh" squashes the Gaussian into the box, "clip" clips it."""
    log_std_init: float = 0.0
    value_steps: int = 1
    """Gradient steps on the value baseline per batch."""

    def validate(self) -> None:
        super().validate()
        check_range(self, "learning_rate", 0.0, None, low_open=True)
        check_range(self, "value_lr", 0.0, None, low_open=True)
        check_range(self, "batch_episodes", 1, None, integer=True)
        check_choice(self, "baseline", ("value", "mean", "none"))
        check_choice(self, "normalize_returns", (True, False))
        check_range(self, "ent_coef", 0.0, None)
        check_hidden(self, "hidden", allow_empty=True)
        check_hidden(self, "value_hidden", allow_empty=True)
        check_choice(self, "action_squash", ("tanh", "clip"))
        check_range(self, "log_std_init", -20.0, 2.0)
        check_range(self, "value_steps", 1, None, integer=True)


CONFIGS: dict[str, type[BaseConfig]] = {
    c.algorithm: c for c in (DQNConfig, TD3Config, DDPGConfig, REINFORCEConfig)
}
