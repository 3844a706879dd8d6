"""A population: N independent agents of one algorithm and config, trained in one process.

At the network sizes of the papers here an update costs PyTorch dispatches, not FLOPs, so N
seeds run as N processes pay N times for dispatch. `Population` trains them in lockstep and,
for DDPG/TD3, stacks the members' networks along a leading dimension: one batched matmul
serves every member (as `EnsembleCritic` serves the twin critics of one agent).

Nothing is shared between members but that arithmetic. Each member is an ordinary agent built
with its own seed: its own env instances, replay buffer, networks, optimiser state,
exploration noise and random streams (it draws its own minibatch indices and target noise),
so member i follows the single agent with seed i up to floating-point summation order
(tests/test_population.py). `population[i]` *is* that agent (act, evaluate, q_values, save;
a saved member loads with `rlcore.load`). Its parameters, gradients and replay ring live in
rows of the population's stacked tensors (`FlatParameters.rehome`, `ReplayBuffer.rehome`).

The batched update covers DDPG/TD3 with hand-written gradients and DQN/Double DQN (MLP
nets, no batch norm, no dueling head, float observations: `BatchedActorCritic`,
`BatchedDQN`). Other agents (dueling DQN, batch norm, images) train in the same lockstep
loop with each member's own update: the same results, no speed-up. REINFORCE members train
one after the other.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from rlcore.agent import Agent, Callback
from rlcore.checkpoint import CheckpointError, atomic_write
from rlcore.logger import Progress
from rlcore.off_policy import OffPolicyAgent
from rlcore.optim import step_all

MANIFEST = "population.json"

_IN_PLACE = {torch.relu: torch.relu_, torch.tanh: torch.tanh_}


def _activation_backward(grad: torch.Tensor, out: torch.Tensor, fn) -> torch.Tensor:
    """d/d input of relu / tanh from the activation's output (rlcore.nn's kernels)."""
    if fn is torch.relu:
        return torch.ops.aten.threshold_backward(grad, out, 0)
    return torch.ops.aten.tanh_backward(grad, out)


def _algorithm_class(algorithm: str | type[Agent]) -> type[Agent]:
    from rlcore import ddpg, dqn, reinforce, td3  # noqa: F401  (each registers its class)

    if isinstance(algorithm, type) and issubclass(algorithm, Agent):
        return algorithm
    cls = Agent.registry.get(algorithm)
    if cls is None:
        raise ValueError(
            f"Population: unknown algorithm {algorithm!r} (known: {', '.join(sorted(Agent.registry))})"
        )
    return cls


def _env_factory(env: Any) -> Callable[[], Any]:
    if isinstance(env, str):
        return lambda: env  # each member's Agent makes its own instance from the id
    if callable(env) and not hasattr(env, "step"):
        return env
    raise TypeError(
        "Population: env must be an env id or a factory (a callable returning a new env), "
        f"got {type(env).__name__}: every member needs its own env instances"
    )


class Population:
    """`Population(algorithm, env, seeds, config=None, *, device="auto", **overrides)`.

    `algorithm`: a class (`rlcore.TD3`) or its name ("TD3"); `env`: an id or a factory
    called once per member; `seeds`: one member per seed; `config` / `overrides` as for the
    algorithm. `learn(n)` trains every member for n more steps.
    """

    def __init__(
        self,
        algorithm: str | type[Agent],
        env: Any,
        seeds: Sequence[int],
        config: Any = None,
        *,
        device: str | torch.device = "auto",
        **overrides: Any,
    ) -> None:
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("Population needs at least one seed")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"Population: seeds must differ (one member each), got {seeds}")
        cls = _algorithm_class(algorithm)
        make = _env_factory(env)
        members = [cls(make(), config, seed=s, device=device, **overrides) for s in seeds]
        self._adopt(members)

    @classmethod
    def from_members(cls, members: Sequence[Agent]) -> Population:
        """A population of agents already built (one algorithm and config, own envs)."""
        population = cls.__new__(cls)
        population._adopt(list(members))
        return population

    def _adopt(self, members: list[Agent]) -> None:
        first = members[0]
        for m in members:
            if type(m) is not type(first) or m.config != first.config:
                raise ValueError("Population: members must share one algorithm and config")
        if len({id(m.env) for m in members}) != len(members):
            raise ValueError("Population: members must not share an env instance")
        self.members = members
        self.engine = build_engine(members)

    # --- the members ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.members)

    def __getitem__(self, i: int) -> Agent:
        return self.members[i]

    def __iter__(self):
        return iter(self.members)

    def member(self, i: int) -> Agent:
        """Member i: an ordinary agent of the algorithm (act, evaluate, save, ...)."""
        return self.members[i]

    @property
    def seeds(self) -> list[int]:
        return [m.seed for m in self.members]

    @property
    def algorithm(self) -> str:
        return self.members[0].algorithm

    @property
    def batched(self) -> bool:
        """True when the members' acting and updates run as one batched computation."""
        return self.engine is not None

    def __repr__(self) -> str:
        return f"Population({self.algorithm}, seeds={self.seeds}, batched={self.batched})"

    # --- training -----------------------------------------------------------------------------

    def learn(
        self,
        total_timesteps: int,
        *,
        callback: Callback | Sequence[Callback | None] | None = None,
        progress_bar: bool = False,
        log_dir: str | os.PathLike | None = None,
        checkpoint_every: int | None = None,
    ) -> Population:
        """Train every member for `total_timesteps` more steps of its own env.

        `log_dir`: each member logs into `log_dir/seed_<seed>`; `callback(agent)` is called
        for each member after each of its steps (False stops that member); a list gives
        each member its own callback (None: none).
        """
        members = self.members
        if callback is None or callable(callback):
            callbacks = [callback] * len(members)
        else:
            callbacks = list(callback)
            if len(callbacks) != len(members):
                raise ValueError(
                    f"Population.learn: {len(callbacks)} callbacks for {len(members)} members"
                )
        if not isinstance(members[0], OffPolicyAgent):
            for m, cb in zip(members, callbacks, strict=True):  # on-policy: one after the other
                m.learn(
                    total_timesteps,
                    callback=cb,
                    progress_bar=progress_bar,
                    log_dir=None if log_dir is None else Path(log_dir) / f"seed_{m.seed}",
                    checkpoint_every=checkpoint_every,
                )
            return self
        sessions = [
            m.begin_learn(
                total_timesteps,
                callback=cb,
                log_dir=None if log_dir is None else Path(log_dir) / f"seed_{m.seed}",
                checkpoint_every=checkpoint_every,
            )
            for m, cb in zip(members, callbacks, strict=True)
        ]
        progress = Progress(
            int(total_timesteps),
            progress_bar,
            f"{self.algorithm} x{len(members)}",
            recent_return=self._recent_return,
        )
        try:
            self._lockstep(sessions, progress)
        finally:
            progress.close(
                min(m.num_timesteps - s.start for m, s in zip(members, sessions, strict=True))
            )
            for m, s in zip(members, sessions, strict=True):
                m.end_learn(s)
        return self

    def _recent_return(self) -> str:
        """Mean and spread (min-max) over members of the recent episode return."""
        values = [m.logger.recent_return for m in self.members]
        values = [v for v in values if not math.isnan(v)]
        if not values:
            return "nan"
        return f"{np.mean(values):.1f} [{min(values):.1f}, {max(values):.1f}]"

    def _lockstep(self, sessions, progress: Progress) -> None:
        """OffPolicyAgent._learn_loop for every member at once, phase by phase."""
        members, engine = self.members, self.engine
        n = len(members)
        running = [m.num_timesteps < s.target for m, s in zip(members, sessions, strict=True)]
        gradient_steps = members[0].config.gradient_steps
        while any(running):
            active = [i for i in range(n) if running[i]]
            obs = [members[i].current_obs() for i in active]
            outputs: list[np.ndarray | None] = [None] * len(active)
            acting = any(m.num_timesteps >= m.config.learning_starts for m in members)
            if engine is not None and len(active) == n and engine.batched_acting and acting:
                outputs = list(engine.policy_outputs(obs))
            for k, i in enumerate(active):
                members[i].step_env(*members[i].behaviour_actions(obs[k], outputs[k]))
            due = [i for i in active if members[i].train_due()]
            if engine is not None and len(due) == n and engine.in_lockstep():
                for m in members:
                    m.count_train_round()
                engine.train(gradient_steps)
            else:
                for i in due:
                    members[i].train_round()
            if engine is not None and any(members[i].metrics_due for i in active):
                engine.hand_over_metrics()
            for i in active:
                running[i] = members[i].finish_step(sessions[i])
            progress.update(
                min(m.num_timesteps - s.start for m, s in zip(members, sessions, strict=True))
            )

    # --- checkpoints ----------------------------------------------------------------------------

    def save(
        self,
        directory: str | os.PathLike,
        *,
        include_buffer: bool = False,
        allow_mid_episode: bool = False,
    ) -> Path:
        """Every member's checkpoint (`member_<i>.pt`, loadable with rlcore.load) plus a
        manifest, in `directory`; include_buffer=True resumes exactly, as for one agent."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        if self.engine is not None:
            self.engine.hand_over_metrics()
        files = []
        for i, m in enumerate(self.members):
            name = f"member_{i}.pt"
            m.save(
                directory / name,
                include_buffer=include_buffer,
                allow_mid_episode=allow_mid_episode,
            )
            files.append(name)
        manifest = {"algorithm": self.algorithm, "seeds": self.seeds, "members": files}
        text = json.dumps(manifest, indent=1).encode()
        atomic_write(directory / MANIFEST, lambda f: f.write(text))
        return directory

    @classmethod
    def load(
        cls,
        directory: str | os.PathLike,
        env: Any = None,
        device: str | torch.device = "auto",
    ) -> Population:
        """Rebuild a population from `save()`; `env` (an id or a factory) defaults to
        re-making each member's saved env id."""
        from rlcore import load as load_agent

        directory = Path(directory)
        try:
            manifest = json.loads((directory / MANIFEST).read_text())
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{directory}: no readable {MANIFEST} ({err})") from None
        make = None if env is None else _env_factory(env)
        members = [
            load_agent(directory / name, env=None if make is None else make(), device=device)
            for name in manifest["members"]
        ]
        return cls.from_members(members)


class _Stacked:
    """One network of every member as rows of an (N, P) tensor, with per-parameter views
    (N, *shape) of it (and of the gradients)."""

    def __init__(self, flats: list, grads: bool) -> None:
        first = flats[0]
        n, size = len(flats), first.numel
        device = first.data.device
        self.data = torch.empty((n, size), device=device)
        self.grad = torch.zeros((n, size), device=device) if grads else None
        for i, flat in enumerate(flats):
            flat.rehome(self.data[i], None if self.grad is None else self.grad[i])
        self.params, self.grads = [], []
        offset = 0
        for p in first.params:
            k = p.numel()
            self.params.append(self.data[:, offset : offset + k].view(n, *p.shape))
            if self.grad is not None:
                self.grads.append(self.grad[:, offset : offset + k].view(n, *p.shape))
            offset += k
        # Ensemble parameters (n_critics, ...) of all members merged to (N * n_critics, ...)
        # contiguous buffers, for batched matmuls over members x critics (see merged()).
        self._merged = [
            torch.empty((n * p.shape[0], *p.shape[1:]), device=device) for p in first.params
        ]
        self._merged_src = [
            m.view(n, *p.shape) for m, p in zip(self._merged, first.params, strict=True)
        ]
        self.merged_grads = [torch.empty_like(m) for m in self._merged] if grads else []
        self.merged_grads_stacked = [
            m.view(g.shape) for m, g in zip(self.merged_grads, self.grads, strict=True)
        ]

        # For MLPs (weights (N, out, in), biases (N, out)): (weight^T, bias (N, 1, out))
        # per layer, the operands of baddbmm, as views made once.
        self.linear = [
            (w.transpose(1, 2), b.unsqueeze(1))
            for w, b in zip(self.params[0::2], self.params[1::2], strict=True)
        ]

    def merged(self) -> list[torch.Tensor]:
        """The parameters copied (one foreach call) into the merged buffers."""
        torch._foreach_copy_(self._merged_src, self.params)
        return self._merged

    def write_merged_grads(self) -> None:
        """merged_grads (written by a batched backward) into the members' .grad."""
        torch._foreach_copy_(self.grads, self.merged_grads_stacked)


class _StackedMetrics:
    """Per-update metric tensors of all members, (N, ...), reduced per member in batches."""

    def __init__(self, reduce: Callable[[torch.Tensor], torch.Tensor]) -> None:
        self.reduce = reduce  # (N, ...) -> (N,)
        self.raw: list[torch.Tensor] = []
        self.reduced: list[torch.Tensor] = []  # (K, N) blocks

    def add(self, value: torch.Tensor) -> None:
        self.raw.append(value)
        if len(self.raw) >= 256:
            self._fold()

    def _fold(self) -> None:
        if self.raw:
            self.reduced.append(torch.stack([self.reduce(v) for v in self.raw]))
            self.raw = []

    def take(self) -> torch.Tensor | None:
        self._fold()
        if not self.reduced:
            return None
        values, self.reduced = torch.cat(self.reduced), []
        return values


def batchable(agent: Agent) -> bool:
    """Whether a population of agents like this one gets a batched engine (a speed-up):
    DDPG/TD3 and DQN with hand-written gradients, float observations, no batch norm."""
    from rlcore.ddpg import DDPG
    from rlcore.dqn import DQN

    if not getattr(agent, "manual_backward", False):
        return False
    if not getattr(getattr(agent, "buffer", None), "packed", False):
        return False
    if isinstance(agent, DDPG):
        return not agent._image_obs and not agent.config.batch_norm
    return isinstance(agent, DQN)


def build_engine(members: list[Agent]):
    """The batched engine for these members, or None when they need their own updates."""
    from rlcore.ddpg import DDPG

    if not all(batchable(m) for m in members) or len({m.device for m in members}) != 1:
        return None
    return BatchedActorCritic(members) if isinstance(members[0], DDPG) else BatchedDQN(members)


# Batched matmuls (N, m, k) @ (N, k, n) with k = 1 (an outer product) or n = 1 (matrix
# times vector: a critic's output layer and its gradients) run 3-10x slower in MKL's batched
# gemm than the same arithmetic done elementwise. With `exact` (a population of one) they
# keep the single agent's kernels, so that its numbers match the single agent's bit for bit.


def _bmm(a: torch.Tensor, b: torch.Tensor, exact: bool) -> torch.Tensor:
    """a @ b for a (N, m, k) and b (N, k, n)."""
    if not exact:
        if a.shape[2] == 1:
            return a * b
        if b.shape[2] == 1:
            return torch.sum(a * b.transpose(1, 2), 2, keepdim=True)
    return torch.bmm(a, b)


def _bmm_into(out: torch.Tensor, a: torch.Tensor, b: torch.Tensor, exact: bool) -> None:
    """out <- a @ b (as _bmm)."""
    if exact or (a.shape[2] != 1 and b.shape[2] != 1):
        torch.bmm(a, b, out=out)
    else:
        out.copy_(_bmm(a, b, exact))


def _baddbmm(bias: torch.Tensor, x: torch.Tensor, weight: torch.Tensor, exact: bool):
    """bias + x @ weight (as _bmm)."""
    if exact or weight.shape[2] != 1:
        return torch.baddbmm(bias, x, weight)
    return _bmm(x, weight, exact).add_(bias)


def _mlp_forward(
    stacked: _Stacked, fns, x: torch.Tensor, inputs: list | None, exact: bool
) -> torch.Tensor:
    """An MLP (rlcore.nn.MLP's plan) for every member: x (N, B, in) -> (N, B, out); `fns`
    is the activation after each layer (None: none); keeps each layer's input if asked."""
    for (weight_t, bias), fn in zip(stacked.linear, fns, strict=True):
        if inputs is not None:
            inputs.append(x)
        x = _baddbmm(bias, x, weight_t, exact)
        if fn is not None:
            x = _IN_PLACE[fn](x)
    return x


def _mlp_backward(stacked: _Stacked, fns, inputs, grad: torch.Tensor, exact: bool) -> None:
    """MLP.backward_cached for every member: writes the .grad of `stacked`'s members."""
    params, out = stacked.params, stacked.merged_grads_stacked
    for k in range(len(fns) - 1, -1, -1):
        _bmm_into(out[2 * k], grad.transpose(1, 2), inputs[k], exact)
        torch.sum(grad, 1, out=out[2 * k + 1])
        if k > 0:
            grad = _activation_backward(_bmm(grad, params[2 * k], exact), inputs[k], fns[k - 1])
    stacked.write_merged_grads()


class _BatchedEngine:
    """What every batched engine shares: the members' replay rings as slices of one
    (N, capacity, width) tensor, per-member minibatch sampling, queued metrics."""

    metric_reducers: ClassVar[dict[str, Callable[[torch.Tensor], torch.Tensor]]] = {}

    def __init__(self, members: list) -> None:
        self.members = members
        first = members[0]
        self.config = first.config
        self.n = len(members)
        self.device = first.device
        # One member acts with its own network: bit for bit the single agent's actions (a
        # batched matmul over one row of observations rounds differently from mm).
        self.batched_acting = self.n > 1
        self.exact = self.n == 1  # the single agent's kernels throughout (see _bmm)
        ring = first.buffer.storage
        self.capacity = ring.shape[0]
        self.replay = torch.zeros((self.n, *ring.shape), device=self.device)
        for i, m in enumerate(members):
            m.buffer.rehome(self.replay[i])
        self.obs_size, self.action_size = first.buffer.obs_size, first.buffer.action_size
        self._idx = torch.empty(
            (self.n, self.config.batch_size), dtype=torch.int64, device=self.device
        )
        self._offsets = torch.arange(self.n, device=self.device).mul_(self.capacity).unsqueeze(1)
        self._one, self._gamma = self._const(1.0), self._const(self.config.gamma)
        self.metrics = {name: _StackedMetrics(fn) for name, fn in self.metric_reducers.items()}

    def _const(self, value: float) -> torch.Tensor:
        return torch.tensor(value, dtype=torch.float32, device=self.device)

    def _obs_batch(self, obs: list[np.ndarray]) -> torch.Tensor:
        x = torch.as_tensor(np.stack(obs), device=self.device).float()
        return x.reshape(self.n, x.shape[1], -1)

    def _sample(self):
        """(obs, actions, rewards, next_obs, terminated), each (N, B, ...): member i's rows
        drawn with member i's buffer generator, as ReplayBuffer.sample draws them."""
        b = self.config.batch_size
        for i, m in enumerate(self.members):
            torch.randint(0, m.buffer.size, (b,), generator=m.buffer.generator, out=self._idx[i])
        rows = self.replay.view(-1, self.replay.shape[2])
        rows = rows.index_select(0, (self._idx + self._offsets).view(-1)).view(self.n, b, -1)
        o, a = self.obs_size, self.action_size
        return (
            rows[..., :o],
            rows[..., o : o + a],
            rows[..., o + a],
            rows[..., o + a + 2 :],
            rows[..., o + a + 1],
        )

    def in_lockstep(self) -> bool:
        """Every member at the same update count (schedules are read from one of them)."""
        first = self.members[0].num_updates
        return all(m.num_updates == first for m in self.members)

    def _clip_and_step(self, stacked: _Stacked, optimizers) -> None:
        """rlcore.optim.clip_grad_norm per member (if configured), then Adam for all."""
        max_norm = self.config.max_grad_norm
        if max_norm is not None:
            norm = torch.linalg.vector_norm(stacked.grad, dim=1, keepdim=True)
            stacked.grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
        step_all(optimizers)

    def hand_over_metrics(self) -> None:
        """Give each member its share of the queued metrics (before it logs a row)."""
        for name, queue in self.metrics.items():
            values = queue.take()
            if values is not None:
                for i, m in enumerate(self.members):
                    m.add_metric_values(name, values[:, i])


class BatchedDQN(_BatchedEngine):
    """DQN's acting and update (rlcore.dqn, Double DQN target by default) for N members at
    once: the same maths as `DQN._train` with `HandWrittenGradients`, batched over members.
    The target-network copies stay each member's own (`DQN._on_step`)."""

    metric_reducers: ClassVar = {}  # "loss" depends on the config: set in __init__

    def __init__(self, members: list) -> None:
        super().__init__(members)
        first = members[0]
        self.q = _Stacked([m.optimizer.flat for m in members], grads=True)
        self.q_target = _Stacked([m.target_flats[0] for m in members], grads=False)
        self.fns = [then[0] if then else None for _, _, then in first.q_net.body.plan]
        b = self.config.batch_size
        self._factor = self._const(1.0 / b if self.config.loss == "huber" else 2.0 / b)
        huber = self.config.loss == "huber"
        self.metrics = {  # in DQN._train's order
            "loss": _StackedMetrics(
                (lambda e: F.smooth_l1_loss(e, torch.zeros_like(e), reduction="none").mean(dim=1))
                if huber
                else (lambda e: e.pow(2).mean(dim=1))
            ),
            "q_mean": _StackedMetrics(lambda q: q.mean(dim=1)),
        }

    @torch.no_grad()
    def policy_outputs(self, obs: list[np.ndarray]) -> np.ndarray:
        """argmax_a Q(s, a) for each member's observations: (N, num_envs)."""
        return (
            _mlp_forward(self.q, self.fns, self._obs_batch(obs), None, self.exact)
            .argmax(dim=2)
            .cpu()
            .numpy()
        )

    @torch.no_grad()
    def train(self, gradient_steps: int) -> None:
        """`gradient_steps` updates of every member (DQN._train, batched)."""
        cfg = self.config
        b = cfg.batch_size
        for _ in range(gradient_steps):
            obs, actions, rewards, next_obs, terminated = self._sample()
            actions = actions.long()
            online_in = torch.cat([obs, next_obs], dim=1) if cfg.double else obs
            inputs: list[torch.Tensor] = []
            q_online = _mlp_forward(self.q, self.fns, online_in, inputs, self.exact)
            q_all = q_online[:, :b]
            q_next_target = _mlp_forward(self.q_target, self.fns, next_obs, None, self.exact)
            if cfg.double:
                best = q_online[:, b:].argmax(dim=2, keepdim=True)
                q_next = q_next_target.gather(2, best).squeeze(2)
            else:
                q_next = q_next_target.max(dim=2).values
            not_done = self._one - terminated
            y = rewards + self._gamma * not_done * q_next
            q = q_all.gather(2, actions).squeeze(2)
            error = q - y
            if cfg.loss == "huber":
                grad_q = error.clamp(-1.0, 1.0).mul_(self._factor)
            else:
                grad_q = error * self._factor
            grad_all = torch.zeros_like(q_all).scatter_(2, actions, grad_q[..., None])
            _mlp_backward(self.q, self.fns, [x[:, :b] for x in inputs], grad_all, self.exact)
            self.metrics["loss"].add(error)
            self._clip_and_step(self.q, [m.optimizer for m in self.members])
            for m in self.members:
                m.num_updates += 1
            self.metrics["q_mean"].add(q)


class BatchedActorCritic(_BatchedEngine):
    """DDPG/TD3's acting and update (rlcore.ddpg, Algorithm 1 of Fujimoto et al. 2018) for
    N members at once: the same maths as `DDPG._train` with `HandWrittenGradients`, every
    matmul batched over members. Each member still draws its own minibatch indices (its
    buffer's generator) and target noise (its torch generator)."""

    metric_reducers: ClassVar = {
        "critic_loss": lambda e: e.pow(2).mean(dim=2).sum(dim=1),
        "q_mean": lambda q: q.mean(dim=1),
        "actor_loss": lambda q1: -q1.mean(dim=1),
    }

    def __init__(self, members: list) -> None:
        super().__init__(members)
        first = members[0]
        b = self.config.batch_size
        self.actor = _Stacked([m.actor_optimizer.flat for m in members], grads=True)
        self.critic = _Stacked([m.critic_optimizer.flat for m in members], grads=True)
        self.actor_target = _Stacked([m.target_flats[0] for m in members], grads=False)
        self.critic_target = _Stacked([m.target_flats[1] for m in members], grads=False)
        self.actor_fns = [then[0] if then else None for _, _, then in first.actor.net.plan]
        self.critic_fn = {torch.nn.ReLU: torch.relu, torch.nn.Tanh: torch.tanh}[
            type(first.critic.act)
        ]
        self.n_critics = first.critic.n_critics
        p = self.critic.params  # the first critic of every member: (weight, bias, weight^T)
        self._q1_layers = [
            (p[j][:, 0], p[j + 1][:, 0], p[j][:, 0].transpose(1, 2)) for j in range(0, len(p), 2)
        ]
        self._noise = torch.empty((self.n, b, first.action_dim), device=self.device)
        self._policy_noise = self._const(self.config.target_policy_noise)
        self._two_over_b = self._const(2.0 / b)
        self._grad_q1 = torch.full((self.n, b, 1), -1.0 / b, device=self.device)

    # --- acting ---------------------------------------------------------------------------------

    @torch.no_grad()
    def policy_outputs(self, obs: list[np.ndarray]) -> np.ndarray:
        """mu(s) in [-1, 1] for each member's observations: (N, num_envs, A)."""
        return self._actor_forward(self.actor, self._obs_batch(obs), None).cpu().numpy()

    def _actor_forward(self, stacked: _Stacked, x, inputs: list | None) -> torch.Tensor:
        """tanh(MLP(x)) for every member, x (N, B, obs_dim); keeps layer inputs if asked."""
        return torch.tanh(_mlp_forward(stacked, self.actor_fns, x, inputs, self.exact))

    # --- the critic over members x critics ------------------------------------------------------

    def _critic_weights(self, stacked: _Stacked) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each layer's (weight, bias) as (N * n_critics, in, out) / (N * n_critics, 1, out):
        a member's critics sit in its own row, so the views cannot merge; one copy for all."""
        merged = stacked.merged()
        return [(merged[j], merged[j + 1]) for j in range(0, len(merged), 2)]

    def _critic_forward(self, layers, obs, actions, inputs: list | None) -> torch.Tensor:
        """Q_j(s, a) of every member and critic: (N, n_critics, B)."""
        n, c = self.n, self.n_critics
        x = torch.cat([obs, actions], dim=2)
        x = x.unsqueeze(1).expand(n, c, *x.shape[1:]).reshape(n * c, *x.shape[1:])
        act = _IN_PLACE[self.critic_fn]
        for weight, bias in layers[:-1]:
            if inputs is not None:
                inputs.append(x)
            x = act(_baddbmm(bias, x, weight, self.exact))
        if inputs is not None:
            inputs.append(x)
        weight, bias = layers[-1]
        return _baddbmm(bias, x, weight, self.exact).view(n, c, -1)

    def _critic_backward(self, layers, inputs, grad_q: torch.Tensor) -> None:
        """EnsembleCritic.backward_cached for every member: writes the critics' .grad."""
        n, c = self.n, self.n_critics
        out = self.critic.merged_grads  # (N * n_critics, ...), copied into .grad at the end
        grad = grad_q.reshape(n * c, -1, 1)
        for i in range(len(layers) - 1, -1, -1):
            weight, _ = layers[i]
            _bmm_into(out[2 * i], inputs[i].transpose(1, 2), grad, self.exact)
            torch.sum(grad, 1, keepdim=True, out=out[2 * i + 1])
            if i > 0:
                grad = _activation_backward(
                    _bmm(grad, weight.transpose(1, 2), self.exact), inputs[i], self.critic_fn
                )
        self.critic.write_merged_grads()

    def _q1_action_grad(self, obs, action) -> tuple[torch.Tensor, torch.Tensor]:
        """(Q_1(s, a), d actor_loss / d a) per member: EnsembleCritic.q1_action_grad."""
        fn, layers = self.critic_fn, self._q1_layers
        x = torch.cat([obs, action], dim=2)
        inputs = []
        for weight, bias, _ in layers[:-1]:
            inputs.append(x)
            x = _IN_PLACE[fn](_baddbmm(bias, x, weight, self.exact))
        inputs.append(x)
        weight, bias, _ = layers[-1]
        q1 = _baddbmm(bias, x, weight, self.exact).squeeze(-1)
        grad = self._grad_q1
        for i in range(len(layers) - 1, -1, -1):
            grad = _bmm(grad, layers[i][2], self.exact)
            if i > 0:
                grad = _activation_backward(grad, inputs[i], fn)
        return q1, grad[:, :, obs.shape[2] :]

    def _actor_backward(self, inputs, y, grad_y) -> None:
        """Actor.backward_cached for every member: writes the actors' .grad."""
        grad = torch.ops.aten.tanh_backward(grad_y, y)
        _mlp_backward(self.actor, self.actor_fns, inputs, grad, self.exact)

    # --- the update -----------------------------------------------------------------------------

    @torch.no_grad()
    def _td_target(self, rewards, next_obs, terminated) -> torch.Tensor:
        cfg = self.config
        next_action = self._actor_forward(self.actor_target, next_obs, None)
        if cfg.target_policy_noise > 0.0:
            b = cfg.batch_size
            for i, m in enumerate(self.members):
                torch.randn((b, m.action_dim), generator=m.torch_generator, out=self._noise[i])
            noise = (self._noise * self._policy_noise).clamp_(
                -cfg.target_noise_clip, cfg.target_noise_clip
            )
            next_action = (next_action + noise).clamp_(-1.0, 1.0)
        layers = self._critic_weights(self.critic_target)
        q_next = self._critic_forward(layers, next_obs, next_action, None).min(dim=1).values
        not_done = self._one - terminated
        return rewards + self._gamma * not_done * q_next

    @torch.no_grad()
    def train(self, gradient_steps: int) -> None:
        """`gradient_steps` updates of every member (DDPG._train, batched)."""
        cfg = self.config
        members = self.members
        for _ in range(gradient_steps):
            obs, actions, rewards, next_obs, terminated = self._sample()
            y = self._td_target(rewards, next_obs, terminated)
            layers = self._critic_weights(self.critic)
            inputs: list[torch.Tensor] = []
            q = self._critic_forward(layers, obs, actions, inputs)
            error = q - y.unsqueeze(1)
            self._critic_backward(layers, inputs, error * self._two_over_b)
            self.metrics["critic_loss"].add(error)
            self._clip_and_step(self.critic, [m.critic_optimizer for m in members])
            for m in members:
                m.num_updates += 1
            self.metrics["q_mean"].add(q[:, 0])
            if members[0].num_updates % cfg.policy_delay == 0:
                self._update_actor(obs)

    def _update_actor(self, obs: torch.Tensor) -> None:
        actor_inputs: list[torch.Tensor] = []
        y = self._actor_forward(self.actor, obs, actor_inputs)
        q1, grad_action = self._q1_action_grad(obs, y)
        self._actor_backward(actor_inputs, y, grad_action)
        self.metrics["actor_loss"].add(q1)
        self._clip_and_step(self.actor, [m.actor_optimizer for m in self.members])
        torch._foreach_lerp_(
            [self.actor_target.data, self.critic_target.data],
            [self.actor.data, self.critic.data],
            self.config.tau,
        )
