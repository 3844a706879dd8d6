"""Double DQN (van Hasselt, Guez & Silver 2016); `double=False` is the DQN of Mnih et al. 2015."""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from rlcore.agent import space_text
from rlcore.config import DQNConfig, schedule_value
from rlcore.nn import QNetwork
from rlcore.off_policy import OffPolicyAgent
from rlcore.optim import Adam, FlatParameters, clip_grad_norm
from rlcore.targets import soft_update


class DQN(OffPolicyAgent):
    """Q-learning with a replay buffer, a target network and epsilon-greedy exploration.

    Target (the Double DQN target of van Hasselt et al. 2016, section "Double DQN"): the online net picks the next
    action, the target net values it:
        y = r + gamma * (1 - terminated) * Q_target(s', argmax_a Q_online(s', a)).
    With `double=False`: y = r + gamma * (1 - terminated) * max_a Q_target(s', a).
    """

    algorithm = "DQN"
    config_class = DQNConfig
    config: DQNConfig

    def _check_spaces(self, obs_space: gym.Space, action_space: gym.Space) -> None:
        self._require_box_obs(obs_space)
        if not isinstance(action_space, gym.spaces.Discrete):
            raise TypeError(f"DQN needs a Discrete action space, got {space_text(action_space)}")

    def _build(self) -> None:
        cfg = self.config
        self.n_actions = int(self.action_space.n)
        self.action_start = int(self.action_space.start)
        self.q_net = QNetwork(self.obs_dim, self.n_actions, cfg.hidden, dueling=cfg.dueling).to(
            self.device
        )
        self.q_target = copy.deepcopy(self.q_net)
        self.q_target.requires_grad_(False)
        self.optimizer = Adam(self.q_net, cfg.learning_rate)  # flat parameters: rlcore.optim
        self._online_params = [self.optimizer.flat.data]
        self._target_params = [FlatParameters(self.q_target, grads=False).data]
        # Hand-written gradients (rlcore.nn) where the network allows; False forces autograd.
        self.manual_backward = self.q_net.has_manual_backward()
        self._build_buffer((), discrete=True)
        self._target_updates = 0

    @property
    def policy(self) -> torch.nn.Module:
        return self.q_net

    @property
    def exploration_rate(self) -> float:
        return schedule_value(self.config.exploration_schedule, self.num_timesteps)

    def _predict(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        greedy = self.q_net(obs).argmax(dim=1) + self.action_start
        if deterministic:
            return greedy
        eps = self.exploration_rate
        random = torch.as_tensor(
            self.act_rng.integers(0, self.n_actions, len(greedy)) + self.action_start,
            device=greedy.device,
        )
        pick = torch.as_tensor(self.act_rng.random(len(greedy)) < eps, device=greedy.device)
        return torch.where(pick, random, greedy)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q(s, .) of the online network, shape (batch, n_actions)."""
        obs = np.asarray(obs)
        batch = obs[None] if obs.shape == self.observation_space.shape else obs
        with torch.no_grad():
            return self.q_net(self.obs_to_tensor(batch)).cpu().numpy()

    # --- the loop's hooks -------------------------------------------------------------------

    def _random_actions(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        a = self.rng.integers(0, self.n_actions, n)
        return a + self.action_start, a

    def _explore(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Epsilon-greedy; the Q-network runs only if some env acts greedily this step."""
        n = len(obs)
        pick_random = self.rng.random(n) < self.exploration_rate
        a = self.rng.integers(0, self.n_actions, n)
        if not pick_random.all():
            with torch.no_grad():
                greedy = self.q_net(self.obs_to_tensor(obs)).argmax(dim=1).cpu().numpy()
            a = np.where(pick_random, a, greedy)
        return a + self.action_start, a

    def _train(self, gradient_steps: int) -> None:
        cfg = self.config
        n = cfg.batch_size
        for _ in range(gradient_steps):
            batch = self.buffer.sample(n)
            obs = self.preprocess(batch.obs)
            next_obs = self.preprocess(batch.next_obs)
            # Double DQN: one online pass over [s; s'] serves Q(s, a) and the argmax at s'.
            online_in = torch.cat([obs, next_obs]) if cfg.double else obs
            if self.manual_backward:
                q_online, inputs = self.q_net.forward_cached(online_in)
            else:
                q_online = self.q_net(online_in)
            q_all = q_online[:n]
            q_next_online = q_online[n:] if cfg.double else None
            target = self.td_target(batch.rewards, next_obs, batch.terminated, q_next_online)
            q = q_all.gather(1, batch.actions).squeeze(1)
            if self.manual_backward:
                # d loss / d q: clip(q - y, -1, 1) / n for Huber, 2 (q - y) / n for MSE,
                # placed in the taken action's column; backward over the first n rows only.
                error = q - target
                if cfg.loss == "huber":
                    grad_q = error.clamp(-1.0, 1.0).mul_(self._const(1.0 / n))
                else:
                    grad_q = error * self._const(2.0 / n)
                grad_all = torch.zeros_like(q_all).scatter_(1, batch.actions, grad_q[:, None])
                self.q_net.backward_cached([x[:n] for x in inputs], grad_all)
                self._log_metric("loss", error, self._loss_of_error)  # reduced when logged
            else:
                loss = self._loss_of_error(q - target)
                self.optimizer.zero_grad()
                loss.backward()
                self._log_metric("loss", loss)
            if cfg.max_grad_norm is not None:
                clip_grad_norm(self.optimizer.flat, cfg.max_grad_norm)
            self.optimizer.step()
            self.num_updates += 1
            self._log_metric("q_mean", q, torch.mean)

    def _loss_of_error(self, error: torch.Tensor) -> torch.Tensor:
        """The configured loss of the TD errors Q(s, a) - y: Huber (delta 1) or MSE, mean."""
        if self.config.loss == "huber":
            return F.smooth_l1_loss(error, torch.zeros_like(error))
        return error.pow(2).mean()

    @torch.no_grad()
    def td_target(
        self,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        terminated: torch.Tensor,
        q_next_online: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """r + gamma * (1 - terminated) * Q_target(s', a*), a* by the online net if double.

        `q_next_online`: the online net's Q(s', .) if already computed.
        """
        q_next_target = self.q_target(next_obs)
        if self.config.double:
            if q_next_online is None:
                q_next_online = self.q_net(next_obs)
            best = q_next_online.argmax(dim=1, keepdim=True)
            q_next = q_next_target.gather(1, best).squeeze(1)
        else:
            q_next = q_next_target.max(dim=1).values
        not_done = self._const(1.0) - terminated
        return rewards + self._const(self.config.gamma) * not_done * q_next

    def _on_step(self) -> None:
        """Every `target_update_interval` env steps: a hard copy (tau = 1) or a Polyak step
        with tau (as in Stable-Baselines3)."""
        cfg = self.config
        due = self.num_timesteps // cfg.target_update_interval
        if due > self._target_updates:
            soft_update(self._target_params, self._online_params, cfg.tau)  # tau 1: a copy
            self._target_updates = due

    def _state_objects(self) -> dict[str, Any]:
        return {"q_net": self.q_net, "q_target": self.q_target, "optimizer": self.optimizer}

    def state_dict(self, *, include_buffer: bool = False) -> dict[str, Any]:
        state = super().state_dict(include_buffer=include_buffer)
        state["meta"]["counters"]["target_updates"] = self._target_updates
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._target_updates = int(state["meta"]["counters"]["target_updates"])
