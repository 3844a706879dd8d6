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


def td_loss(error: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean loss of the TD errors Q(s, a) - y: "huber" (delta 1, as Mnih et al. 2015 clip
    the error term) or "mse"."""
    if kind == "huber":
        return F.smooth_l1_loss(error, torch.zeros_like(error))
    return error.pow(2).mean()


# --- the one seam: where the update's gradients come from ------------------------------------
# forward() runs the online net on a batch and keeps what backward() needs; backward() writes
# d td_loss(Q(s, a) - y) / d parameters into the net's .grad (the flat gradient of
# rlcore.optim). DQN._build picks one (`manual_backward`).


class AutogradGradients:
    """td_loss differentiated by torch.autograd: works for every network (dueling too)."""

    hand_written = False

    def __init__(self, q_net: QNetwork, optimizer: Adam, loss: str) -> None:
        self.q_net, self.optimizer, self.loss = q_net, optimizer, loss

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, None]:
        return self.q_net(obs), None

    def backward(self, cache, q_all, error: torch.Tensor, actions) -> None:
        self.optimizer.zero_grad()
        td_loss(error, self.loss).backward()


class HandWrittenGradients:
    """The same gradients from rlcore.nn's backward pass, without building a graph (MLP
    Q-networks with ReLU or Tanh; bit-identical to autograd on CPU, checked by
    tests/test_manual_backward.py and benchmarks/digests.py)."""

    hand_written = True

    def __init__(self, q_net: QNetwork, batch_size: int, loss: str, device) -> None:
        self.q_net, self.loss = q_net, loss
        # d td_loss / d error, per sample: clip(error, -1, 1) / n (Huber), 2 error / n (MSE)
        n = batch_size
        self._factor = torch.tensor(1.0 / n if loss == "huber" else 2.0 / n, device=device)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        return self.q_net.forward_cached(obs)

    def backward(self, inputs, q_all: torch.Tensor, error: torch.Tensor, actions) -> None:
        """`q_all` = Q(s, .) of the batch (the first rows of the forward pass): the gradient
        goes into the taken action's column, backward over those rows only."""
        if self.loss == "huber":
            grad_q = error.clamp(-1.0, 1.0).mul_(self._factor)
        else:
            grad_q = error * self._factor
        grad_all = torch.zeros_like(q_all).scatter_(1, actions, grad_q[:, None])
        n = len(q_all)
        self.q_net.backward_cached([x[:n] for x in inputs], grad_all)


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
        self.target_flats = [FlatParameters(self.q_target, grads=False)]
        self._target_params = [flat.data for flat in self.target_flats]
        # Where the gradients come from: hand-written (rlcore.nn) where the network allows.
        self.manual_backward = self.q_net.has_manual_backward()
        self._build_buffer((), discrete=True)
        self._target_updates = 0

    @property
    def policy(self) -> torch.nn.Module:
        return self.q_net

    @property
    def manual_backward(self) -> bool:
        """True: the update uses hand-written gradients (HandWrittenGradients), the default
        where the network allows; set False to force autograd (AutogradGradients)."""
        return self._gradients.hand_written

    @manual_backward.setter
    def manual_backward(self, on: bool) -> None:
        loss = self.config.loss
        if on and not self.q_net.has_manual_backward():
            raise ValueError(
                "DQN: this Q-network has no hand-written backward (dueling, or an activation "
                "other than relu/tanh); manual_backward must stay False"
            )
        if on:
            self._gradients = HandWrittenGradients(
                self.q_net, self.config.batch_size, loss, self.device
            )
        else:
            self._gradients = AutogradGradients(self.q_net, self.optimizer, loss)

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

        def greedy() -> np.ndarray:
            with torch.no_grad():
                return self.q_net(self.obs_to_tensor(obs)).argmax(dim=1).cpu().numpy()

        return self._epsilon_greedy(len(obs), greedy)

    def explore_from(self, greedy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Epsilon-greedy around greedy actions argmax_a Q(s, a) computed by the caller
        (rlcore.population, for all its members in one batched pass)."""
        return self._epsilon_greedy(len(greedy), lambda: greedy)

    def _epsilon_greedy(self, n: int, greedy) -> tuple[np.ndarray, np.ndarray]:
        pick_random = self.rng.random(n) < self.exploration_rate
        a = self.rng.integers(0, self.n_actions, n)
        if not pick_random.all():
            a = np.where(pick_random, a, greedy())
        return a + self.action_start, a

    def _train(self, gradient_steps: int) -> None:
        """The update of Mnih et al. 2015 with the Double DQN target, `gradient_steps` times."""
        cfg = self.config
        n = cfg.batch_size
        for _ in range(gradient_steps):
            batch = self.buffer.sample(n)
            obs = self.preprocess(batch.obs)
            next_obs = self.preprocess(batch.next_obs)
            # Double DQN: one online pass over [s; s'] serves Q(s, a) and the argmax at s'.
            online_in = torch.cat([obs, next_obs]) if cfg.double else obs
            q_online, cache = self._gradients.forward(online_in)
            q_all = q_online[:n]
            q_next_online = q_online[n:] if cfg.double else None
            # y = r + gamma (1 - d) Q'(s', argmax_a Q(s', a))
            y = self.td_target(batch.rewards, next_obs, batch.terminated, q_next_online)
            q = q_all.gather(1, batch.actions).squeeze(1)
            # minimise td_loss(Q(s, a) - y)
            error = q - y
            self._gradients.backward(cache, q_all, error, batch.actions)
            self._log_metric("loss", error, self._td_loss)  # reduced when logged
            if cfg.max_grad_norm is not None:
                clip_grad_norm(self.optimizer.flat, cfg.max_grad_norm)
            self.optimizer.step()
            self.num_updates += 1
            self._log_metric("q_mean", q, torch.mean)

    def _td_loss(self, error: torch.Tensor) -> torch.Tensor:
        return td_loss(error, self.config.loss)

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
