"""DDPG (Lillicrap et al. 2016) and, with three switches, TD3 (Fujimoto et al. 2018).

One implementation. TD3 is this class with its config's defaults:
- clipped double-Q: `n_critics=2`, the target takes the min of the twin target critics;
- delayed policy and target updates: `policy_delay=2`;
- target-policy smoothing: `target_policy_noise=0.2` clipped to `target_noise_clip=0.5`.
Actions are handled in the actor's normalised units [-1, 1] (the replay buffer stores them
so); the env sees them mapped affinely to its Box.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rlcore.agent import is_image_space, space_text
from rlcore.config import DDPGConfig
from rlcore.exploration import current_scale, make_noise
from rlcore.nn import Actor, ConvActor, ConvCritic, EnsembleCritic, unit_to_box
from rlcore.off_policy import OffPolicyAgent
from rlcore.optim import Adam, FlatParameters, clip_grad_norm
from rlcore.targets import soft_update


def critic_loss(error: torch.Tensor) -> torch.Tensor:
    """sum over critics of the mean squared TD error; error = Q(s, a) - y, (n_critics, B)."""
    return error.pow(2).mean(dim=1).sum()


def actor_loss(q1: torch.Tensor) -> torch.Tensor:
    """-mean_b Q_1(s_b, mu(s_b)): its gradient is minus the deterministic policy gradient."""
    return -q1.mean()


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """DrQ's augmentation (Kostrikov et al. 2021) of a uint8 batch (B, C, H, W): each stack
    padded by `pad` pixels (edge pixels repeated) and cropped back to H x W at its own
    random offset in [0, 2 pad]^2, all its frames alike."""
    b, _, h, w = images.shape
    dev = images.device
    shift = torch.randint(0, 2 * pad + 1, (b, 2), generator=generator, device=dev) - pad
    rows = (torch.arange(h, device=dev) + shift[:, :1]).clamp_(0, h - 1)  # (B, H)
    cols = (torch.arange(w, device=dev) + shift[:, 1:]).clamp_(0, w - 1)  # (B, W)
    picked = images[torch.arange(b, device=dev)[:, None, None], :, rows[:, :, None], cols[:, None]]
    return picked.permute(0, 3, 1, 2).contiguous()  # (B, H, W, C) -> (B, C, H, W)


# --- the one seam: where the update's gradients come from ------------------------------------
# Both classes write d loss / d parameters into the networks' .grad (the flat gradient of
# rlcore.optim) and return what the update logs; DDPG._build picks one (`manual_backward`).


class AutogradGradients:
    """critic_loss and actor_loss differentiated by torch.autograd: works for every network."""

    hand_written = False

    def __init__(
        self,
        actor: Actor,
        critic: EnsembleCritic,
        actor_opt: Adam,
        critic_opt: Adam,
        pre_tanh_penalty: float = 0.0,
    ):
        self.actor, self.critic = actor, critic
        self.actor_optimizer, self.critic_optimizer = actor_opt, critic_opt
        self.pre_tanh_penalty = float(pre_tanh_penalty)

    def critic_grads(self, obs, actions, target) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradient of critic_loss(Q(s, a) - y); returns (Q(s, a), Q(s, a) - y)."""
        q = self.critic(obs, actions)
        error = q - target
        self.critic_optimizer.zero_grad()
        critic_loss(error).backward()
        return q, error

    def actor_grads(self, obs: torch.Tensor) -> torch.Tensor:
        """Gradient of actor_loss (+ pre_tanh_penalty * mean(u^2), u = mu(s) before its
        tanh) for the actor only; returns Q_1(s, mu(s))."""
        if self.pre_tanh_penalty > 0.0:
            u = self.actor.pre_tanh(obs)
            q1 = self.critic.q1(obs, torch.tanh(u))
            loss = actor_loss(q1) + self.pre_tanh_penalty * u.pow(2).mean()
        else:
            q1 = self.critic.q1(obs, self.actor.forward_normalized(obs))
            loss = actor_loss(q1)
        self.actor_optimizer.zero_grad()
        # inputs=: the critic's weight gradients are never needed here.
        loss.backward(inputs=self.actor_optimizer.flat.params)
        return q1


class HandWrittenGradients:
    """The same gradients from rlcore.nn's backward passes, without building a graph
    (Linear layers with ReLU or Tanh only; bit-identical to autograd on CPU, checked by
    tests/test_manual_backward.py and benchmarks/digests.py)."""

    hand_written = True

    def __init__(self, actor: Actor, critic: EnsembleCritic, batch_size: int, device):
        self.actor, self.critic = actor, critic
        b = batch_size
        self._two_over_b = torch.tensor(2.0 / b, device=device)  # d critic_loss / d error
        self._grad_q1 = torch.full((b, 1), -1.0 / b, device=device)  # d actor_loss / d q1

    def critic_grads(self, obs, actions, target) -> tuple[torch.Tensor, torch.Tensor]:
        q, inputs = self.critic.forward_cached(obs, actions)  # (n_critics, B)
        error = q - target
        self.critic.backward_cached(inputs, error * self._two_over_b)
        return q, error

    def actor_grads(self, obs: torch.Tensor) -> torch.Tensor:
        action, cache = self.actor.forward_cached(obs)
        q1, grad_action = self.critic.q1_action_grad(obs, action, self._grad_q1)
        self.actor.backward_cached(cache, grad_action)
        return q1


class DDPG(OffPolicyAgent):
    """Deterministic actor-critic with replay and Polyak-averaged target networks."""

    algorithm = "DDPG"
    config_class = DDPGConfig

    def _check_spaces(self, obs_space: gym.Space, action_space: gym.Space) -> None:
        self._require_box_obs(obs_space)
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(
                f"{self.algorithm} needs a Box action space, got {space_text(action_space)}"
            )
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise TypeError(
                f"{self.algorithm} needs a bounded Box action space, got {space_text(action_space)}"
            )

    def _build(self) -> None:
        cfg = self.config
        space = self.action_space
        self.action_dim = int(np.prod(space.shape))
        low = space.low.astype(np.float32).reshape(-1)
        high = space.high.astype(np.float32).reshape(-1)
        self._box = (low, 0.5 * (high - low), high)  # unit_to_box's (low, half_range, high)
        # Image observations (3-d uint8 Box, channel-first): the CNN nets of rlcore.nn, which
        # take the raw uint8 batch (preprocess passes it through) and train with autograd.
        self._image_obs = is_image_space(self.observation_space)
        actor_cls, critic_cls = (
            (ConvActor, ConvCritic) if self._image_obs else (Actor, EnsembleCritic)
        )
        obs_in = self.observation_space.shape if self._image_obs else self.obs_dim
        self.actor = actor_cls(
            obs_in,
            low,
            high,
            cfg.actor_hidden,
            batch_norm=cfg.batch_norm,
            final_layer_init=cfg.final_layer_init,
        ).to(self.device)
        self.critic = critic_cls(
            obs_in,
            self.action_dim,
            cfg.critic_hidden,
            n_critics=cfg.n_critics,
            batch_norm=cfg.batch_norm,
            final_layer_init=cfg.final_layer_init,
            action_layer=cfg.critic_action_layer,
        ).to(self.device)
        for name in ("shared_encoder", "image_shift"):
            if getattr(cfg, name) and not self._image_obs:
                raise ValueError(
                    f"{self.algorithm}: {name}={getattr(cfg, name)!r} needs image "
                    f"observations, got {space_text(self.observation_space)}"
                )
        if cfg.shared_encoder:  # the actor drops its own encoder for the critic's
            self.actor.share_encoder(self.critic.encoders[0])
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        if cfg.shared_encoder:
            self.actor_target.share_encoder(self.critic_target.encoders[0])
        self.actor_target.eval()
        self.critic_target.eval()
        # Each network's parameters live in one flat tensor (rlcore.optim): Adam, clipping
        # and the Polyak update are one kernel per network.
        self.actor_optimizer = Adam(self.actor, cfg.actor_lr)
        self.critic_optimizer = Adam(
            self.critic, cfg.critic_lr, weight_decay=cfg.critic_weight_decay
        )
        self.target_flats = [
            FlatParameters(self.actor_target, grads=False),
            FlatParameters(self.critic_target, grads=False),
        ]
        self._target_params = [flat.data for flat in self.target_flats]
        self._online_params = [self.actor_optimizer.flat.data, self.critic_optimizer.flat.data]
        # Where the gradients come from: hand-written (rlcore.nn) where the networks allow.
        self.manual_backward = self._has_manual_backward()
        # BatchNorm statistics follow the online nets (the action-box buffers never change).
        self._online_buffers, self._target_buffers = [], []
        if cfg.batch_norm:
            self._online_buffers = list(self.actor.buffers()) + list(self.critic.buffers())
            self._target_buffers = list(self.actor_target.buffers()) + list(
                self.critic_target.buffers()
            )
        self.noise = make_noise(
            cfg.noise_type, cfg.action_noise, self.num_envs, self.action_dim, cfg.ou_theta
        )
        self._build_buffer((self.action_dim,), discrete=False)
        self._set_acting_mode()

    @property
    def policy(self) -> torch.nn.Module:
        return self.actor

    def preprocess(self, obs: torch.Tensor) -> torch.Tensor:
        """Images stay raw uint8 (B, C, H, W): the CNN scales them itself, exactly once."""
        if self._image_obs:
            return obs
        return super().preprocess(obs)

    def _has_manual_backward(self) -> bool:
        return (
            self.critic.has_manual_backward()
            and self.actor.has_manual_backward()
            and self.config.pre_tanh_penalty == 0.0
        )

    @property
    def manual_backward(self) -> bool:
        """True: the update uses hand-written gradients (HandWrittenGradients), the default
        where the networks allow; set False to force autograd (AutogradGradients)."""
        return self._gradients.hand_written

    @manual_backward.setter
    def manual_backward(self, on: bool) -> None:
        if on and not self._has_manual_backward():
            raise ValueError(
                f"{self.algorithm}: these networks have no hand-written backward (BatchNorm, "
                "an activation other than relu/tanh, or pre_tanh_penalty > 0); "
                "manual_backward must stay False"
            )
        if on:
            self._gradients = HandWrittenGradients(
                self.actor, self.critic, self.config.batch_size, self.device
            )
        else:
            self._gradients = AutogradGradients(
                self.actor,
                self.critic,
                self.actor_optimizer,
                self.critic_optimizer,
                self.config.pre_tanh_penalty,
            )

    def _set_acting_mode(self) -> None:
        # BatchNorm: act with running statistics; train() only inside the update.
        if self.config.batch_norm:
            self.actor.eval()

    # --- acting -----------------------------------------------------------------------------

    def _to_env(self, normalized: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] (numpy, as stored) -> env actions in the Box."""
        env = unit_to_box(normalized, *self._box)
        return env.reshape(len(normalized), *self.action_space.shape)

    def _predict(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Actor output in the Box; with deterministic=False, plus Gaussian `action_noise`
        drawn from `act_rng` (so acting outside learn() never shifts the training streams)."""
        y = self.actor.forward_normalized(obs)
        if not deterministic:
            sigma = self.config.action_noise * current_scale(
                self.config.noise_schedule, self.num_timesteps
            )
            noise = self.act_rng.normal(0.0, sigma, size=tuple(y.shape))
            y = (y + torch.as_tensor(noise, dtype=y.dtype, device=y.device)).clamp(-1.0, 1.0)
        return self.actor.to_box(y).reshape(len(y), *self.action_space.shape)

    def _random_actions(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        y = self.rng.uniform(-1.0, 1.0, size=(n, self.action_dim)).astype(np.float32)
        return self._to_env(y), y

    def _explore(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            y = self.actor.forward_normalized(self.obs_to_tensor(obs)).cpu().numpy()
        return self.explore_from(y)

    def explore_from(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The behaviour policy around actor outputs y = mu(s) in [-1, 1], (num_envs, A):
        noise and epsilon-random actions from the agent's generator (rlcore.population
        computes y for all its members in one batched pass)."""
        cfg = self.config
        scale = current_scale(cfg.noise_schedule, self.num_timesteps)
        if scale > 0.0 and cfg.action_noise > 0.0:
            y = y + self.noise.sample(self.rng, scale)
            np.minimum(np.maximum(y, -1.0, out=y), 1.0, out=y)
        if cfg.epsilon_schedule is not None:
            eps = current_scale(cfg.epsilon_schedule, self.num_timesteps)
            pick = self.rng.random(len(y)) < eps
            if pick.any():
                y[pick] = self.rng.uniform(-1.0, 1.0, size=(int(pick.sum()), self.action_dim))
        y = y.astype(np.float32, copy=False)
        return self._to_env(y), y

    def _on_episode_end(self, done: np.ndarray) -> None:
        self.noise.reset(done)

    def q_values(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a) of the first critic for env-space actions, shape (batch,)."""
        obs = np.asarray(obs)
        batch = obs[None] if obs.shape == self.observation_space.shape else obs
        a = torch.as_tensor(np.asarray(actions, dtype=np.float32), device=self.device)
        a = a.reshape(len(batch), self.action_dim)
        with torch.no_grad():
            self.critic.eval()
            q = self.critic.q1(self.obs_to_tensor(batch), self.actor.to_normalized(a))
            self.critic.train()
        return q.cpu().numpy()

    # --- the update ---------------------------------------------------------------------------

    @torch.no_grad()
    def td_target(
        self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor
    ) -> torch.Tensor:
        """y = r + gamma (1 - terminated) min_i Q'_i(s', clip(mu'(s') + clip(eps, -c, c), -1, 1)).

        Clipped double-Q and target smoothing of Fujimoto et al. 2018 (Algorithm 1); with one critic and no noise this is
        the DDPG target of Lillicrap et al. 2016, y = r + gamma Q'(s', mu'(s')).
        """
        cfg = self.config
        next_action = self.actor_target.forward_normalized(next_obs)
        if cfg.target_policy_noise > 0.0:
            noise = torch.randn(
                next_action.shape, generator=self.torch_generator, device=next_action.device
            )
            noise = (noise * self._const(cfg.target_policy_noise)).clamp_(
                -cfg.target_noise_clip, cfg.target_noise_clip
            )
            next_action = (next_action + noise).clamp_(-1.0, 1.0)
        q_next = self.critic_target(next_obs, next_action).min(dim=0).values
        not_done = self._const(1.0) - terminated
        return rewards + self._const(cfg.gamma) * not_done * q_next

    def _train(self, gradient_steps: int) -> None:
        """Algorithm 1 of Fujimoto et al. 2018 (of Lillicrap et al. 2016 with one critic,
        policy_delay 1 and no target smoothing), `gradient_steps` times."""
        cfg = self.config
        if cfg.batch_norm:
            self.actor.train()
        for _ in range(gradient_steps):
            batch = self.buffer.sample(cfg.batch_size)
            obs, next_obs = self.preprocess(batch.obs), self.preprocess(batch.next_obs)
            if cfg.image_shift:  # DrQ: s and s' shifted independently
                obs = random_shift(obs, cfg.image_shift, self.torch_generator)
                next_obs = random_shift(next_obs, cfg.image_shift, self.torch_generator)
            # y = r + gamma (1 - d) min_i Q'_i(s', mu'(s') + clipped noise)
            y = self.td_target(batch.rewards, next_obs, batch.terminated)
            # critic: minimise critic_loss = sum_i mean_b (Q_i(s, a) - y)^2
            q, error = self._gradients.critic_grads(obs, batch.actions, y)
            self._log_metric("critic_loss", error, critic_loss)  # reduced when logged
            self._descend(self.critic_optimizer)
            self.num_updates += 1
            self._log_metric("q_mean", q[0], torch.mean)
            if self.num_updates % cfg.policy_delay == 0:  # delayed policy and target updates
                self._update_actor(obs)
        self._set_acting_mode()

    def _update_actor(self, obs: torch.Tensor) -> None:
        """actor: minimise actor_loss = -mean Q_1(s, mu(s)); targets: Polyak step with tau."""
        cfg = self.config
        if cfg.batch_norm:
            self.critic.eval()  # the actor's batch must not move the critic's statistics
        q1 = self._gradients.actor_grads(obs)
        self._log_metric("actor_loss", q1, actor_loss)
        self._descend(self.actor_optimizer)
        if cfg.batch_norm:
            self.critic.train()
        soft_update(self._target_params, self._online_params, cfg.tau)
        if self._target_buffers:
            torch._foreach_copy_(self._target_buffers, self._online_buffers)

    def _descend(self, optimizer: Adam) -> None:
        """One optimiser step on the gradients just written, clipped if configured."""
        if self.config.max_grad_norm is not None:
            clip_grad_norm(optimizer.flat, self.config.max_grad_norm)
        optimizer.step()

    # --- checkpoint hooks ----------------------------------------------------------------------

    def _state_objects(self) -> dict[str, Any]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
            "actor_optimizer": self.actor_optimizer,
            "critic_optimizer": self.critic_optimizer,
        }

    def state_dict(self, *, include_buffer: bool = False) -> dict[str, Any]:
        state = super().state_dict(include_buffer=include_buffer)
        if include_buffer:  # the exploration noise's state (OU) belongs to exact resume
            state["meta"]["extra"]["noise"] = self.noise.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        meta = state["meta"]
        if meta.get("include_buffer"):
            self.noise.load_state_dict(meta.get("extra", {}).get("noise", {}))
            if not meta.get("at_episode_boundary", True):
                self.noise.reset()  # saved mid-episode: the resumed run restarts it
