"""Analytic toy MDPs with known solutions, for algorithm unit tests.

Four batched cores, each with its exact answer exposed:

- `ChainCore` (`rlcore/Chain-v0`): deterministic chain, Q* by value iteration (`optimal_q`).
- `BanditCore` (`rlcore/Bandit-v0`): Gaussian k-armed bandit, exact softmax policy gradient.
- `LQRCore` (`rlcore/LQR-v0`): discounted linear-quadratic regulator, gain and cost from the
  discounted Riccati equation (`optimal_gain`, `optimal_cost`).
- `MaxBiasCore` (`rlcore/MaxBias-v0`): Sutton & Barto Example 6.7 / van Hasselt (2010)
  maximisation-bias MDP (`true_q`, `true_value`).

The analytic helpers are plain module functions too, so tests can call them without an env;
from a made env reach the core with `gym.make(id).unwrapped.core`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from envs.batched import BatchedCore

# ---------------------------------------------------------------------------------------------
# drawing helpers (tiny numpy rasteriser: rendering must not need a display or matplotlib)


def _canvas(height: int = 64, width: int = 256) -> np.ndarray:
    return np.full((height, width, 3), 255, dtype=np.uint8)


def _draw_cells(n: int, active: int, height: int = 64, cell: int = 48) -> np.ndarray:
    """A row of `n` grey cells with cell `active` filled blue (used by the discrete MDPs)."""
    img = _canvas(height, n * cell)
    for i in range(n):
        x0, x1 = i * cell + 2, (i + 1) * cell - 2
        img[8 : height - 8, x0:x1] = (60, 110, 220) if i == active else (200, 200, 200)
    return img


# ---------------------------------------------------------------------------------------------
# Chain


def chain_optimal_q(
    gamma: float,
    n: int = 5,
    right_reward: float = 1.0,
    left_reward: float = 0.0,
    step_reward: float = 0.0,
    tol: float = 1e-12,
    max_iter: int = 100_000,
) -> np.ndarray:
    """Q* of the chain by value iteration, Q(s,a) = r(s,a) + gamma (1 - done(s,a)) max_a' Q(s',a').

    Returns shape `(n, 2)` (actions 0 = left, 1 = right); the terminal row (state n-1) is 0.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    next_s, reward, done = _chain_tables(n, right_reward, left_reward, step_reward)
    q = np.zeros((n, 2))
    for _ in range(max_iter):
        new = reward + gamma * (~done) * q[next_s].max(axis=-1)
        new[n - 1] = 0.0
        if np.max(np.abs(new - q)) < tol:
            return new
        q = new
    raise RuntimeError(f"value iteration did not converge in {max_iter} sweeps (gamma={gamma})")


def _chain_tables(
    n: int, right_reward: float, left_reward: float, step_reward: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic transition tables `(next_state, reward, done)`, each `(n, 2)`."""
    states = np.arange(n)
    next_s = np.stack([np.maximum(states - 1, 0), np.minimum(states + 1, n - 1)], axis=1)
    reward = np.full((n, 2), float(step_reward))
    reward[0, 0] += left_reward  # bumping into the left wall
    reward[n - 2, 1] += right_reward  # stepping onto the goal
    done = next_s == n - 1
    # The terminal state is absorbing with no reward (only reached by stepping past the end).
    next_s[n - 1] = n - 1
    reward[n - 1] = 0.0
    done[n - 1] = True
    return next_s, reward, done


class ChainCore(BatchedCore):
    """Deterministic chain of `n` states: start at `start_state`, action 0 = left, 1 = right.

    Moving right from state n-2 onto state n-1 pays `right_reward` and terminates; moving
    left in state 0 stays there and pays `left_reward`; every step also pays `step_reward`.
    Observation: one-hot float32 of the state. With the defaults Q*(s, right) = gamma^(n-2-s),
    Q*(s, left) = gamma^(n-1-s) for s >= 1 and Q*(0, left) = gamma^(n-1) (= Q*(1, left)):
    V* differs across states and the action gap at s is gamma^(n-2-s) (1 - gamma) > 0.
    """

    def __init__(
        self,
        num_envs: int = 1,
        n: int = 5,
        right_reward: float = 1.0,
        left_reward: float = 0.0,
        step_reward: float = 0.0,
        start_state: int = 0,
        max_episode_steps: int | None = 20,
    ) -> None:
        super().__init__(num_envs)
        if n < 2:
            raise ValueError(f"n must be >= 2, got {n}")
        if not 0 <= start_state < n - 1:
            raise ValueError(f"start_state must be in [0, {n - 2}], got {start_state}")
        self.n = int(n)
        self.right_reward = float(right_reward)
        self.left_reward = float(left_reward)
        self.step_reward = float(step_reward)
        self.start_state = int(start_state)
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (self.n,), np.float32)
        self.single_action_space = gym.spaces.Discrete(2)
        self._next, self._reward, self._done = _chain_tables(
            self.n, self.right_reward, self.left_reward, self.step_reward
        )
        self.state = np.full(self.num_envs, self.start_state, dtype=np.int64)

    def reset_envs(
        self, mask: np.ndarray, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> None:
        start = self.start_state if not options else int(options.get("state", self.start_state))
        self.state[mask] = start

    def observe(self) -> np.ndarray:
        return np.eye(self.n, dtype=np.float32)[self.state]

    def step(self, actions: np.ndarray, rng: np.random.Generator):
        s, a = self.state, actions
        rewards = self._reward[s, a].copy()
        terminated = self._done[s, a].copy()
        self.state = self._next[s, a]
        return rewards, terminated, {}

    def optimal_q(self, gamma: float) -> np.ndarray:
        """Q* of this chain, shape `(n, 2)`; see `chain_optimal_q`."""
        return chain_optimal_q(gamma, self.n, self.right_reward, self.left_reward, self.step_reward)

    def optimal_value(self, gamma: float) -> np.ndarray:
        """V*(s) = max_a Q*(s, a), shape `(n,)`."""
        return self.optimal_q(gamma).max(axis=1)

    def render_frame(self, index: int) -> np.ndarray:
        return _draw_cells(self.n, int(self.state[index]))


# ---------------------------------------------------------------------------------------------
# Bandit


def _softmax(logits: np.ndarray) -> np.ndarray:
    z = np.asarray(logits, dtype=np.float64)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


def expected_reward(logits: np.ndarray, means: Sequence[float] | np.ndarray) -> np.ndarray:
    """J(logits) = sum_a pi_a mu_a for the softmax policy pi = softmax(logits) (batched on axis -1)."""
    return (_softmax(logits) * np.asarray(means, dtype=np.float64)).sum(axis=-1)


def analytic_policy_gradient(logits: np.ndarray, means: Sequence[float] | np.ndarray) -> np.ndarray:
    """dJ/dlogits_a = pi_a (mu_a - sum_b pi_b mu_b) for J = E_{a~softmax(logits)}[mu_a]."""
    pi = _softmax(logits)
    mu = np.asarray(means, dtype=np.float64)
    return pi * (mu - (pi * mu).sum(axis=-1, keepdims=True))


def optimal_arm(means: Sequence[float] | np.ndarray) -> int:
    """Index of the arm with the largest mean reward."""
    return int(np.argmax(np.asarray(means)))


class BanditCore(BatchedCore):
    """k-armed Gaussian bandit: one-step episodes, reward ~ N(means[a], std^2), observation [1.0]."""

    def __init__(
        self,
        num_envs: int = 1,
        means: Sequence[float] = (0.2, -0.3, 0.8, 0.0, 0.5),
        std: float = 0.5,
    ) -> None:
        super().__init__(num_envs)
        self.means = np.asarray(means, dtype=np.float64)
        if self.means.ndim != 1 or self.means.size < 2:
            raise ValueError(f"means must be a 1-D sequence of >= 2 arms, got {means!r}")
        if std < 0:
            raise ValueError(f"std must be >= 0, got {std}")
        self.std = float(std)
        self.k = self.means.size
        self.max_episode_steps = None  # every episode terminates after one step
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.single_action_space = gym.spaces.Discrete(self.k)
        self.last_action = np.full(self.num_envs, -1, dtype=np.int64)

    def reset_envs(
        self, mask: np.ndarray, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> None:
        self.last_action[mask] = -1

    def observe(self) -> np.ndarray:
        return np.ones((self.num_envs, 1), dtype=np.float32)

    def step(self, actions: np.ndarray, rng: np.random.Generator):
        rewards = self.means[actions] + self.std * rng.standard_normal(self.num_envs)
        self.last_action = actions.astype(np.int64).copy()
        return rewards, np.ones(self.num_envs, dtype=bool), {}

    def optimal_arm(self) -> int:
        """The arm with the largest mean."""
        return optimal_arm(self.means)

    def expected_reward(self, logits: np.ndarray) -> np.ndarray:
        """Expected reward of the softmax policy over `logits`."""
        return expected_reward(logits, self.means)

    def analytic_policy_gradient(self, logits: np.ndarray) -> np.ndarray:
        """Exact gradient of the expected reward wrt `logits`; see `analytic_policy_gradient`."""
        return analytic_policy_gradient(logits, self.means)

    def render_frame(self, index: int) -> np.ndarray:
        return _draw_cells(self.k, int(self.last_action[index]))


# ---------------------------------------------------------------------------------------------
# LQR


def discounted_riccati(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    gamma: float,
    tol: float = 1e-12,
    max_iter: int = 1_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the discounted Riccati equation by fixed-point iteration; return `(P, K)`.

    P = Q + g A'PA - g^2 A'PB (R + g B'PB)^-1 B'PA,   K = g (R + g B'PB)^-1 B'PA,
    for cost sum_t g^t (x_t'Q x_t + u_t'R u_t) with x_{t+1} = A x_t + B u_t. The optimal
    policy is u = -K x and the optimal cost from x0 is x0'P x0 (value V*(x0) = -x0'P x0).
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (A, B, Q, R))
    P = Q.copy()
    for _ in range(max_iter):
        S = R + gamma * B.T @ P @ B
        K = gamma * np.linalg.solve(S, B.T @ P @ A)
        new = Q + gamma * A.T @ P @ A - gamma * A.T @ P @ B @ K
        new = 0.5 * (new + new.T)  # keep P symmetric against round-off
        if np.max(np.abs(new - P)) < tol * max(1.0, np.max(np.abs(new))):
            P = new
            break
        P = new
        if not np.all(np.isfinite(P)):
            raise RuntimeError("Riccati iteration diverged: (A, sqrt(gamma)B) not stabilisable?")
    else:
        raise RuntimeError(f"Riccati iteration did not converge in {max_iter} iterations")
    S = R + gamma * B.T @ P @ B
    K = gamma * np.linalg.solve(S, B.T @ P @ A)
    return P, K


_LQR_PRESETS = {
    # x' = x + u, cost x^2 + u^2: at gamma = 1, P is the golden ratio and K = 1/golden ratio.
    1: dict(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]]),
    # double integrator (position, velocity), dt = 0.5, acceleration = 2.5 u: the input is
    # scaled (B by 2.5, R by 2.5^2: the same problem in u_phys = 2.5 u) so that -K x fits in a [-1, 1] action box.
    2: dict(
        A=[[1.0, 0.5], [0.0, 1.0]],
        B=[[0.3125], [1.25]],
        Q=[[1.0, 0.0], [0.0, 0.1]],
        R=[[6.25]],
    ),
}


class LQRCore(BatchedCore):
    """Discounted LQR: x' = clip(A x + B u, +-state_bound), reward -(x'Qx + u'Ru) on the current x.

    `dim` picks a preset (1: scalar A = B = Q = R = 1; 2: double integrator, dt = 0.5, input scaled by 2.5);
    explicit `A, B, Q, R` override it. x0 ~ U[-init_bound, init_bound]^d. The action box is
    [-action_bound, action_bound]^m; the defaults keep -K x (gamma <= 0.999) strictly inside
    for every state reached from the initial box, so the box constraint is inactive and the
    Riccati solution is the true optimum. The state clip only guards against bad policies;
    the optimal closed loop never reaches it.
    """

    def __init__(
        self,
        num_envs: int = 1,
        dim: int = 1,
        A: Sequence | np.ndarray | None = None,
        B: Sequence | np.ndarray | None = None,
        Q: Sequence | np.ndarray | None = None,
        R: Sequence | np.ndarray | None = None,
        init_bound: float = 1.0,
        action_bound: float = 1.0,
        state_bound: float = 10.0,
        max_episode_steps: int | None = 50,
    ) -> None:
        super().__init__(num_envs)
        if dim not in _LQR_PRESETS:
            raise ValueError(f"dim must be one of {sorted(_LQR_PRESETS)}, got {dim}")
        preset = _LQR_PRESETS[dim]
        given = {"A": A, "B": B, "Q": Q, "R": R}
        mats = {
            k: np.atleast_2d(np.asarray(preset[k] if v is None else v, dtype=np.float64))
            for k, v in given.items()
        }
        self.A, self.B, self.Q, self.R = mats["A"], mats["B"], mats["Q"], mats["R"]
        d, m = self.B.shape
        if self.A.shape != (d, d) or self.Q.shape != (d, d) or self.R.shape != (m, m):
            raise ValueError(
                f"inconsistent shapes A{self.A.shape} B{self.B.shape} Q{self.Q.shape} R{self.R.shape}"
            )
        self.state_dim, self.action_dim = d, m
        if not (action_bound > 0 and state_bound > 0 and 0 <= init_bound <= state_bound):
            raise ValueError(
                "LQRCore needs action_bound > 0, state_bound > 0 and 0 <= init_bound <= "
                f"state_bound, got {action_bound}, {state_bound}, {init_bound}"
            )
        self.init_bound = float(init_bound)
        self.action_bound = float(action_bound)
        self.state_bound = float(state_bound)
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = gym.spaces.Box(
            -self.state_bound, self.state_bound, (d,), np.float32
        )
        self.single_action_space = gym.spaces.Box(
            -self.action_bound, self.action_bound, (m,), np.float32
        )
        self.x = np.zeros((self.num_envs, d))

    def reset_envs(
        self, mask: np.ndarray, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> None:
        n = int(mask.sum())
        if options and "x0" in options:
            x0 = np.broadcast_to(np.asarray(options["x0"], dtype=np.float64), (n, self.state_dim))
        else:
            x0 = rng.uniform(-self.init_bound, self.init_bound, (n, self.state_dim))
        self.x[mask] = x0

    def observe(self) -> np.ndarray:
        return self.x.astype(np.float32)

    def step(self, actions: np.ndarray, rng: np.random.Generator):
        x, u = self.x, actions.astype(np.float64)
        cost = np.einsum("ni,ij,nj->n", x, self.Q, x) + np.einsum("ni,ij,nj->n", u, self.R, u)
        self.x = np.clip(x @ self.A.T + u @ self.B.T, -self.state_bound, self.state_bound)
        return -cost, np.zeros(self.num_envs, dtype=bool), {}

    def riccati(self, gamma: float) -> tuple[np.ndarray, np.ndarray]:
        """`(P, K)` of the discounted Riccati equation; see `discounted_riccati`."""
        return discounted_riccati(self.A, self.B, self.Q, self.R, gamma)

    def optimal_gain(self, gamma: float) -> np.ndarray:
        """K, shape `(m, d)`: the optimal policy is u = -K x."""
        return self.riccati(gamma)[1]

    def optimal_action(self, x: np.ndarray, gamma: float) -> np.ndarray:
        """u*(x) = -K x for a state or a batch of states `(..., d)`."""
        return -np.asarray(x, dtype=np.float64) @ self.optimal_gain(gamma).T

    def optimal_cost(self, x0: np.ndarray, gamma: float) -> np.ndarray:
        """Infinite-horizon discounted optimal cost x0'P x0 (batched over leading axes)."""
        P = self.riccati(gamma)[0]
        x0 = np.asarray(x0, dtype=np.float64)
        return np.einsum("...i,ij,...j->...", x0, P, x0)

    def optimal_value(self, x: np.ndarray, gamma: float) -> np.ndarray:
        """V*(x) = -x'P x: the optimal expected discounted return (rewards are negative costs)."""
        return -self.optimal_cost(x, gamma)

    def optimal_q(self, x: np.ndarray, u: np.ndarray, gamma: float) -> np.ndarray:
        """Q*(x, u) = -(x'Qx + u'Ru) - gamma (Ax + Bu)'P(Ax + Bu) (no state clip)."""
        x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
        P = self.riccati(gamma)[0]
        nxt = x @ self.A.T + u @ self.B.T
        return -(
            np.einsum("...i,ij,...j->...", x, self.Q, x)
            + np.einsum("...i,ij,...j->...", u, self.R, u)
            + gamma * np.einsum("...i,ij,...j->...", nxt, P, nxt)
        )

    def expected_optimal_cost(self, gamma: float) -> float:
        """E[x0'P x0] over x0 ~ U[-b, b]^d: trace(P) b^2 / 3."""
        return float(np.trace(self.riccati(gamma)[0]) * self.init_bound**2 / 3.0)

    def linear_policy_return(
        self, K: np.ndarray, x0: np.ndarray, gamma: float, horizon: int | None = None
    ) -> np.ndarray:
        """Exact discounted return of u = -K x (clipped to the action box) over `horizon` steps.

        Uses this env's dynamics, clips included; `horizon` defaults to `max_episode_steps`.
        Compare a learned policy's episode return with the optimum's over the same horizon.
        """
        horizon = self.max_episode_steps if horizon is None else horizon
        if horizon is None:
            raise ValueError("horizon is required when the env has no time limit")
        x = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        ret = np.zeros(x.shape[0])
        for t in range(horizon):
            u = np.clip(-x @ K.T, -self.action_bound, self.action_bound)
            cost = np.einsum("ni,ij,nj->n", x, self.Q, x) + np.einsum("ni,ij,nj->n", u, self.R, u)
            ret -= gamma**t * cost
            x = np.clip(x @ self.A.T + u @ self.B.T, -self.state_bound, self.state_bound)
        return ret

    def render_frame(self, index: int) -> np.ndarray:
        img = _canvas(128, 128)
        img[64, :] = (180, 180, 180)
        img[:, 64] = (180, 180, 180)
        x = self.x[index]
        px = 64 + round(np.clip(x[0] / self.state_bound, -1, 1) * 60)
        py = 64 - round(np.clip((x[1] if x.size > 1 else 0.0) / self.state_bound, -1, 1) * 60)
        img[max(py - 3, 0) : py + 4, max(px - 3, 0) : px + 4] = (220, 60, 60)
        return img


# ---------------------------------------------------------------------------------------------
# Maximisation bias (Sutton & Barto Example 6.7)

_STATE_A, _STATE_B, _TERMINAL = 0, 1, 2


class MaxBiasCore(BatchedCore):
    """Sutton & Barto (2018) Example 6.7: A --left--> end (r = 0); A --right--> B (r = 0);
    every action in B ends the episode with r ~ N(mean, std^2) (defaults -0.1, 1).

    One Discrete(n_actions) space serves both states. In A the action's parity decides:
    even = left, odd = right (0 = left, 1 = right, as in the example). Parity keeps a
    uniformly random action going left or right with probability 1/2 each, as in the
    two-action original, so epsilon-greedy exploration visits B as often as in the book.
    Observation: one-hot over (A, B, terminal). Optimal: go left, V*(A) = 0.
    """

    def __init__(
        self, num_envs: int = 1, n_actions: int = 8, mean: float = -0.1, std: float = 1.0
    ) -> None:
        super().__init__(num_envs)
        if n_actions < 2:
            raise ValueError(f"n_actions must be >= 2, got {n_actions}")
        self.n_actions = int(n_actions)
        self.mean, self.std = float(mean), float(std)
        self.max_episode_steps = None  # every episode ends within two steps
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (3,), np.float32)
        self.single_action_space = gym.spaces.Discrete(self.n_actions)
        self.state = np.zeros(self.num_envs, dtype=np.int64)

    def reset_envs(
        self, mask: np.ndarray, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> None:
        self.state[mask] = _STATE_A

    def observe(self) -> np.ndarray:
        return np.eye(3, dtype=np.float32)[self.state]

    def step(self, actions: np.ndarray, rng: np.random.Generator):
        noise = rng.standard_normal(self.num_envs)  # drawn for all envs: same RNG use every step
        in_a, in_b = self.state == _STATE_A, self.state == _STATE_B
        right = in_a & (actions % 2 == 1)
        rewards = np.where(in_b, self.mean + self.std * noise, 0.0)
        terminated = ~right  # left from A, anything from B, and the absorbing terminal
        self.state = np.where(right, _STATE_B, _TERMINAL)
        return rewards, terminated, {}

    def true_q(self, gamma: float) -> np.ndarray:
        """Q*, shape `(3, n_actions)` for (A, B, terminal): A even -> 0, A odd -> gamma*mean."""
        q = np.zeros((3, self.n_actions))
        v_b = self.mean  # every action in B has the same expected reward
        q[_STATE_A, 1::2] = gamma * v_b
        q[_STATE_B, :] = v_b
        return q

    def true_value(self, gamma: float) -> float:
        """V*(A) = max(0, gamma*mean): 0 by going left for the default negative mean."""
        return float(self.true_q(gamma)[_STATE_A].max())

    def render_frame(self, index: int) -> np.ndarray:
        return _draw_cells(3, int(self.state[index]))
