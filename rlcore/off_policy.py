"""The one collect-store-update loop shared by DQN, DDPG and TD3 (vector-env aware)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcore.agent import Agent, LearnSession, is_image_space
from rlcore.buffers import ImageReplayBuffer, ReplayBuffer
from rlcore.config import OffPolicyConfig
from rlcore.guard import check_actions, check_metric


class _MetricQueue:
    """Per-update metric tensors of one name, reduced to scalars in batches of 256."""

    def __init__(self, reduce: Callable[[torch.Tensor], torch.Tensor] | None) -> None:
        self.reduce = reduce
        self.raw: list[torch.Tensor] = []
        self.scalars: list[torch.Tensor] = []  # 1-D tensors of reduced values

    def add(self, value: torch.Tensor) -> None:
        self.raw.append(value.detach() if value.requires_grad else value)
        if len(self.raw) >= 256:  # bounds the memory held between logging intervals
            self._fold()

    def _fold(self) -> None:
        if self.raw:
            values = self.raw if self.reduce is None else [self.reduce(v) for v in self.raw]
            self.scalars.append(torch.stack(values))
            self.raw = []

    def mean(self) -> torch.Tensor | None:
        self._fold()
        return torch.cat(self.scalars).mean() if self.scalars else None


class OffPolicyAgent(Agent):
    """Replay-based agent. Subclasses implement action selection and `_train`.

    Update ratio, Stable-Baselines3's rule: one round of `gradient_steps` updates after
    every `train_freq` vector steps (calls of env.step, each one transition per env), once
    `num_timesteps > learning_starts`; with learning_starts 1000 and train_freq 256 on one
    env the first round comes at step 1024. With n envs, updates per transition are
    gradient_steps / (train_freq * n), as in SB3.

    `num_timesteps` counts transitions: the not-real reset step of a next-step autoreset
    vector env is not counted (budgets, learning_starts and schedules see only real steps).
    """

    config: OffPolicyConfig

    def _build_buffer(self, action_shape: tuple[int, ...], discrete: bool) -> None:
        obs_dtype = torch.uint8 if self.observation_space.dtype == np.uint8 else torch.float32
        if is_image_space(self.observation_space):  # stacked frames: each stored once
            self.buffer = ImageReplayBuffer(
                self.config.buffer_size,
                self.observation_space.shape,
                action_shape,
                discrete_actions=discrete,
                device=self.device,
                seed=self.buffer_seed,
            )
        else:
            self.buffer = ReplayBuffer(
                self.config.buffer_size,
                self.observation_space.shape,
                action_shape,
                obs_dtype=obs_dtype,
                discrete_actions=discrete,
                device=self.device,
                seed=self.buffer_seed,
            )
        self._train_rounds = 0
        self._vector_steps = 0  # env.step calls in learn(): what train_freq counts
        self._pending: dict[str, _MetricQueue] = {}
        self._next_log = self.config.log_interval

    # --- hooks --------------------------------------------------------------------------

    def _random_actions(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(env actions, actions to store) drawn uniformly with the agent's generator."""
        raise NotImplementedError

    def _explore(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(env actions, actions to store) of the behaviour policy."""
        raise NotImplementedError

    def _train(self, gradient_steps: int) -> None:
        raise NotImplementedError

    def _on_step(self) -> None:
        """Called once per loop iteration after training (DQN's hard target update)."""

    def _on_episode_end(self, done: np.ndarray) -> None:
        """Called with the mask of envs whose episode just ended (noise resets)."""

    def _log_metric(
        self,
        name: str,
        value: torch.Tensor,
        reduce: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> None:
        """Queue one update's metric; averaged and synced only at logging time.

        `value` is a scalar tensor, or any tensor with `reduce` mapping it to one: the
        reduction then runs in batches off the update path (a loss computed only to be
        logged costs ops every update).
        """
        queue = self._pending.get(name)
        if queue is None:
            queue = self._pending[name] = _MetricQueue(reduce)
        queue.add(value)

    # --- the loop -------------------------------------------------------------------------

    def _learn_loop(self, session: LearnSession) -> None:
        stepper = self._get_stepper()
        running = self.num_timesteps < session.target
        while running:
            self.step_env(*self.behaviour_actions(stepper.observe()))
            self._train_if_due()
            running = self.finish_step(session)

    # The loop's phases, public for rlcore.population, which runs them for all its members
    # with the acting and the update batched: step_env, then train_due / _train, then
    # finish_step.

    def current_obs(self) -> np.ndarray:
        """The observations (num_envs, ...) the next step acts on (resets where needed)."""
        return self._get_stepper().observe()

    def behaviour_actions(
        self, obs: np.ndarray, policy_output: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(env actions, actions to store): uniform random before learning_starts, else the
        exploration policy; `policy_output` is the policy's output on obs when the caller
        computed it already (DDPG's explore_from)."""
        if self.num_timesteps < self.config.learning_starts:
            return self._random_actions(self.num_envs)
        if policy_output is None:
            return self._explore(obs)
        return self.explore_from(policy_output)

    def explore_from(self, policy_output: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """_explore with the policy's output on the observations given."""
        raise NotImplementedError

    def step_env(self, env_actions: np.ndarray, stored: np.ndarray) -> None:
        """One env step with these actions: store, count, record finished episodes."""
        if self.num_timesteps >= self.config.learning_starts:
            check_actions(env_actions, self.num_timesteps, self.algorithm)
        step = self._get_stepper().step(env_actions)
        self._store(step, stored)
        self.num_timesteps += int(np.count_nonzero(step.valid))  # real transitions only
        self._vector_steps += 1
        if step.episodes:
            for episode in step.episodes:
                self._episode_finished(episode)
            self._on_episode_end(step.done)

    def finish_step(self, session: LearnSession) -> bool:
        """After the update: per-step hook, metrics, session bookkeeping; False: stop."""
        self._on_step()
        if self.num_timesteps >= self._next_log:
            self._flush_metrics()
        return session.after_step()

    @property
    def metrics_due(self) -> bool:
        """True when finish_step() will write a metrics row."""
        return self.num_timesteps >= self._next_log

    def add_metric_values(self, name: str, values: torch.Tensor) -> None:
        """Queue already-reduced values (1-D, one per update) of metric `name`."""
        queue = self._pending.get(name)
        if queue is None:
            queue = self._pending[name] = _MetricQueue(None)
        queue.scalars.append(values)

    def _store(self, step, stored_actions: np.ndarray) -> None:
        valid = step.valid
        if valid.all():
            self.buffer.add(step.obs, stored_actions, step.rewards, step.next_obs, step.terminated)
        elif valid.any():
            self.buffer.add(
                step.obs[valid],
                stored_actions[valid],
                step.rewards[valid],
                step.next_obs[valid],
                step.terminated[valid],
            )

    def _train_if_due(self) -> None:
        if self.train_due():
            self.train_round()

    def train_round(self) -> None:
        """One round of `gradient_steps` updates (counted)."""
        self.count_train_round()
        self._train(self.config.gradient_steps)

    def train_due(self) -> bool:
        """A round after every `train_freq` vector steps once past learning_starts (SB3)."""
        cfg = self.config
        if self._vector_steps % cfg.train_freq or self.num_timesteps <= cfg.learning_starts:
            return False
        # nothing to learn from yet: skip, don't queue
        return len(self.buffer) >= cfg.batch_size and cfg.gradient_steps > 0

    def count_train_round(self) -> None:
        self._train_rounds += 1

    def _flush_metrics(self) -> None:
        extra: dict[str, Any] = {}
        for name, queue in self._pending.items():
            mean = queue.mean()
            if mean is not None:
                extra[name] = mean.item()
        self._pending = {}
        self.logger.record(self._metrics_row(extra))  # logged first: the NaN row is kept
        for name, value in extra.items():
            check_metric(name, value, self.num_timesteps, self.algorithm)
        self._check_finite()
        interval = self.config.log_interval
        self._next_log = (self.num_timesteps // interval + 1) * interval

    # --- checkpoints ----------------------------------------------------------------------

    def state_dict(self, *, include_buffer: bool = False) -> dict[str, Any]:
        """Agent.state_dict plus the training-round and logging counters (and the buffer)."""
        state = super().state_dict(include_buffer=include_buffer)
        state["meta"]["counters"].update(
            train_rounds=self._train_rounds,
            next_log=self._next_log,
            vector_steps=self._vector_steps,
        )
        if include_buffer:
            state["tensors"]["buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        counters = state["meta"]["counters"]
        self._train_rounds = int(counters["train_rounds"])
        self._next_log = int(counters["next_log"])
        # Checkpoints from before vector_steps counted num_envs timesteps per vector step.
        self._vector_steps = int(
            counters.get("vector_steps", self.num_timesteps // max(self.num_envs, 1))
        )
        if "buffer" in state["tensors"]:
            self.buffer.load_state_dict(state["tensors"]["buffer"])
