"""REINFORCE with a baseline (Williams 1992): Monte-Carlo policy gradient over episode batches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from rlcore.agent import Agent, LearnSession, space_text
from rlcore.config import REINFORCEConfig
from rlcore.guard import check_actions, check_metric
from rlcore.nn import MLP, GaussianPolicyHead, unit_to_box
from rlcore.optim import Adam, clip_grad_norm


@dataclass
class EpisodeBatch:
    """Steps of `n_episodes` finished episodes, concatenated in time order."""

    obs: torch.Tensor
    actions: torch.Tensor
    """Discrete: action indices. Continuous: the raw Gaussian sample (before tanh/clip)."""
    returns: torch.Tensor
    """Discounted return-to-go G_t of every step."""
    n_episodes: int
    episode_returns: list[float]


class EpisodeBuffer:
    """Per-env trajectories under construction; finished episodes become returns-to-go."""

    def __init__(self, num_envs: int, gamma: float) -> None:
        self.gamma = gamma
        self.open: list[list[tuple[np.ndarray, np.ndarray, float]]] = [[] for _ in range(num_envs)]
        self.finished: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, valid: np.ndarray):
        # A copy of each row: a view would follow whatever later writes into `obs`.
        for i in np.flatnonzero(valid):
            self.open[i].append((obs[i].copy(), actions[i], float(rewards[i])))

    def finish(self, env: int, bootstrap: float = 0.0) -> None:
        """Close env's episode; `bootstrap` is gamma-discounted onto the tail (truncation)."""
        steps = self.open[env]
        self.open[env] = []
        if not steps:
            return
        rewards = np.array([s[2] for s in steps], dtype=np.float64)
        returns = np.empty_like(rewards)
        running = bootstrap
        for t in range(len(rewards) - 1, -1, -1):
            running = rewards[t] + self.gamma * running
            returns[t] = running
        obs = np.stack([s[0] for s in steps])
        actions = np.stack([s[1] for s in steps])
        self.finished.append((obs, actions, returns))

    def take(self, device: torch.device) -> EpisodeBatch:
        obs = np.concatenate([e[0] for e in self.finished])
        actions = np.concatenate([e[1] for e in self.finished])
        returns = np.concatenate([e[2] for e in self.finished])
        batch = EpisodeBatch(
            obs=torch.as_tensor(obs, device=device),
            actions=torch.as_tensor(actions, device=device),
            returns=torch.as_tensor(returns, dtype=torch.float32, device=device),
            n_episodes=len(self.finished),
            episode_returns=[],
        )
        self.finished = []
        return batch


class REINFORCE(Agent):
    """Policy gradient: grad J ~ (1/N) sum_episodes sum_t grad log pi(a_t|s_t) (G_t - b(s_t)).

    Baselines: "value" (V(s) fit to G_t by MSE), "mean" (batch-mean return), "none".
    As is usual, the gamma^t factor of the exact discounted gradient is dropped.
    A time-limit truncation bootstraps the tail with gamma^k V(s_T) when the baseline is
    "value"; with "mean" or "none" there is no V, and a truncated return is cut short.
    With a vector env, episodes still running when a batch completes carry over to the next.
    learn()'s callback and step budget are checked once per batch of episodes.
    """

    algorithm = "REINFORCE"
    config_class = REINFORCEConfig
    config: REINFORCEConfig

    def _check_spaces(self, obs_space: gym.Space, action_space: gym.Space) -> None:
        self._require_box_obs(obs_space)
        if isinstance(action_space, gym.spaces.Discrete):
            return
        if isinstance(action_space, gym.spaces.Box):
            if not (
                np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))
            ):
                raise TypeError(
                    f"REINFORCE needs a bounded Box action space, got {space_text(action_space)}"
                )
            return
        raise TypeError(
            f"REINFORCE needs a Discrete or Box action space, got {space_text(action_space)}"
        )

    def _build(self) -> None:
        cfg = self.config
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        if self.discrete:
            self.actor: torch.nn.Module = MLP(
                self.obs_dim, cfg.hidden, int(self.action_space.n), activation="tanh"
            ).to(self.device)
            self.action_start = int(self.action_space.start)
        else:
            self.action_dim = int(np.prod(self.action_space.shape))
            self.actor = GaussianPolicyHead(
                self.obs_dim, self.action_dim, cfg.hidden, cfg.log_std_init
            ).to(self.device)
            low = self.action_space.low.reshape(-1).astype(np.float32)
            high = self.action_space.high.reshape(-1).astype(np.float32)
            self._box = tuple(  # unit_to_box's (low, half_range, high)
                torch.as_tensor(x, device=self.device) for x in (low, (high - low) / 2, high)
            )
        self.optimizer = Adam(self.actor, cfg.learning_rate)
        self.value: torch.nn.Module | None = None
        if cfg.baseline == "value":
            self.value = MLP(self.obs_dim, cfg.value_hidden, 1, activation="tanh").to(self.device)
            self.value_optimizer = Adam(self.value, cfg.value_lr)
        self.episode_buffer = EpisodeBuffer(self.num_envs, cfg.gamma)

    @property
    def policy(self) -> torch.nn.Module:
        return self.actor

    # --- the policy ---------------------------------------------------------------------------

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Distribution:
        if self.discrete:
            return torch.distributions.Categorical(logits=self.actor(obs))
        return self.actor(obs)

    def _raw_to_env(self, raw: torch.Tensor) -> torch.Tensor:
        """Map a Gaussian sample into the Box: tanh squash or clipping (config.action_squash)."""
        if self.config.action_squash == "tanh":
            y = torch.tanh(raw)
        else:
            y = raw.clamp(-1.0, 1.0)
        return unit_to_box(y, *self._box).reshape(len(raw), *self.action_space.shape)

    def _predict(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        dist = self.distribution(obs)
        rng = self.act_rng  # acting outside learn() must not shift the training stream
        if self.discrete:
            a = dist.probs.argmax(dim=1) if deterministic else self._sample_discrete(dist, rng)
            return a + self.action_start
        if deterministic:
            return self._raw_to_env(dist.mean)
        return self._raw_to_env(dist.mean + dist.stddev * self._normal(dist.mean, rng))

    def _sample_discrete(
        self, dist: torch.distributions.Categorical, rng: np.random.Generator
    ) -> torch.Tensor:
        # Inverse-CDF sampling with the agent's numpy generator keeps runs reproducible.
        u = torch.as_tensor(rng.random(dist.probs.shape[0]), dtype=dist.probs.dtype)
        cdf = dist.probs.cumsum(dim=1)
        return (
            torch.searchsorted(cdf, u.to(cdf.device)[:, None])
            .squeeze(1)
            .clamp_(max=dist.probs.shape[1] - 1)
        )

    def _normal(self, like: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        return torch.as_tensor(
            rng.standard_normal(tuple(like.shape)), dtype=like.dtype, device=like.device
        )

    def _sample(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(env actions, stored actions) for a batch of observations."""
        with torch.no_grad():
            dist = self.distribution(self.obs_to_tensor(obs))
            if self.discrete:
                a = self._sample_discrete(dist, self.rng)
                return (a + self.action_start).cpu().numpy(), a.cpu().numpy()
            raw = dist.mean + dist.stddev * self._normal(dist.mean, self.rng)
            return self._raw_to_env(raw).cpu().numpy(), raw.cpu().numpy()

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        return self.value(obs).squeeze(-1)

    # --- collection and update ----------------------------------------------------------------

    def collect_episodes(self, n_episodes: int) -> EpisodeBatch:
        """Run the current policy until `n_episodes` episodes have finished."""
        stepper = self._get_stepper()
        returns: list[float] = []
        while len(self.episode_buffer.finished) < n_episodes:
            obs = stepper.observe()
            env_actions, stored = self._sample(obs)
            check_actions(env_actions, self.num_timesteps, self.algorithm)
            step = stepper.step(env_actions)
            self.episode_buffer.add(step.obs, stored, step.rewards, step.valid)
            self.num_timesteps += int(np.count_nonzero(step.valid))  # not autoreset steps
            for episode in step.episodes:
                i = episode["env"]
                bootstrap = 0.0
                if not episode["terminated"] and self.value is not None:
                    with torch.no_grad():
                        bootstrap = float(
                            self._values(self.obs_to_tensor(step.next_obs[i : i + 1]))[0]
                        )
                self.episode_buffer.finish(i, bootstrap)
                returns.append(episode["return"])
                self._episode_finished(episode)
            if self._session is not None:
                self._session.progress.update(self.num_timesteps - self._session.start)
        batch = self.episode_buffer.take(self.device)
        batch.episode_returns = returns
        return batch

    def losses(self, batch: EpisodeBatch) -> dict[str, torch.Tensor]:
        """Policy loss (whose gradient is minus the policy-gradient estimate) and value loss."""
        cfg = self.config
        obs = self.preprocess(batch.obs)
        dist = self.distribution(obs)
        if self.discrete:
            log_prob = dist.log_prob(batch.actions.long())
        else:
            log_prob = dist.log_prob(batch.actions.float()).sum(dim=-1)
        returns = batch.returns
        out: dict[str, torch.Tensor] = {}
        if cfg.baseline == "value":
            values = self._values(obs)
            weights = returns - values.detach()
            out["value_loss"] = F.mse_loss(values, returns)
        elif cfg.baseline == "mean":
            weights = returns - returns.mean()
        else:
            weights = returns
        if cfg.normalize_returns and len(weights) > 1:
            weights = (weights - weights.mean()) / (weights.std() + 1e-8)
        policy_loss = -(log_prob * weights).sum() / batch.n_episodes
        entropy = dist.entropy()
        if not self.discrete:
            entropy = entropy.sum(dim=-1)
        if cfg.ent_coef > 0:
            policy_loss = policy_loss - cfg.ent_coef * entropy.sum() / batch.n_episodes
        out["policy_loss"] = policy_loss
        out["entropy"] = entropy.mean().detach()
        return out

    def _update(self, batch: EpisodeBatch) -> dict[str, float]:
        cfg = self.config
        losses = self.losses(batch)
        self.optimizer.zero_grad()
        losses["policy_loss"].backward()
        if cfg.max_grad_norm is not None:
            clip_grad_norm(self.optimizer.flat, cfg.max_grad_norm)
        self.optimizer.step()
        if self.value is not None:
            obs = self.preprocess(batch.obs)
            for _ in range(cfg.value_steps):
                value_loss = F.mse_loss(self._values(obs), batch.returns)
                self.value_optimizer.zero_grad()
                value_loss.backward()
                self.value_optimizer.step()
        self.num_updates += 1
        metrics = {k: float(v.item()) for k, v in losses.items()}
        for name, value in metrics.items():  # synced every update already: free to check
            check_metric(name, value, self.num_timesteps, self.algorithm)
        return metrics

    def _learn_loop(self, session: LearnSession) -> None:
        next_log = (self.num_timesteps // self.config.log_interval + 1) * self.config.log_interval
        running = self.num_timesteps < session.target
        while running:
            batch = self.collect_episodes(self.config.batch_episodes)
            metrics = self._update(batch)
            if self.num_timesteps >= next_log:
                self.logger.record(self._metrics_row(metrics))
                self._check_finite()
                next_log = (
                    self.num_timesteps // self.config.log_interval + 1
                ) * self.config.log_interval
            running = session.after_step()

    def _state_objects(self) -> dict[str, Any]:
        objects: dict[str, Any] = {"actor": self.actor, "optimizer": self.optimizer}
        if self.value is not None:
            objects["value"] = self.value
            objects["value_optimizer"] = self.value_optimizer
        return objects
