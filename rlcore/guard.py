"""The divergence guard: a NaN or Inf in training stops it with an error that says where.

A diverged run otherwise keeps going, logs NaN losses, writes NaN checkpoints and reports
a meaningless return. The checks run off the hot path: logged metrics when they are
reduced at logging time, parameters once per network per logging interval (and before a
periodic checkpoint is written, so the last checkpoint on disk stays a finite one), and
the small batch of actions sent to the env.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch


class DivergenceError(RuntimeError):
    """Training produced a NaN or Inf (a loss, a parameter or an action)."""


def check_metric(name: str, value: float, step: int, algorithm: str) -> None:
    """DivergenceError when a logged metric is not finite (off-policy agents: its mean over
    the updates since the previous log, so one NaN update is enough)."""
    if not math.isfinite(value):
        raise DivergenceError(
            f"{algorithm}: metric {name!r} is {value} at step {step}: training diverged "
            "(lower the learning rate, clip gradients with max_grad_norm, or check the "
            "rewards' scale)"
        )


def check_parameters(modules: Mapping[str, torch.nn.Module], step: int, algorithm: str) -> None:
    """DivergenceError naming the first network with a NaN or Inf parameter or buffer.

    One device sync per network: the per-tensor checks are stacked before `.item()`.
    """
    for name, module in modules.items():
        tensors = [t for t in (*module.parameters(), *module.buffers()) if t.is_floating_point()]
        if not tensors:
            continue
        if bool(torch.stack([torch.isfinite(t).all() for t in tensors]).all()):
            continue
        named = (*module.named_parameters(), *module.named_buffers())
        pname = next(
            (n for n, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())),
            "?",
        )
        raise DivergenceError(
            f"{algorithm}: network {name!r} has a NaN or Inf in {pname!r} at step {step}: "
            "training diverged (the last periodic checkpoint written is still finite)"
        )


def check_actions(actions: np.ndarray, step: int, algorithm: str) -> None:
    """DivergenceError when a float action batch holds a NaN or Inf (integer ones cannot)."""
    if actions.dtype.kind == "f" and not np.isfinite(actions).all():
        where = np.argwhere(~np.isfinite(actions))[0].tolist()
        raise DivergenceError(
            f"{algorithm}: the policy gave a NaN or Inf action at step {step} (env, element "
            f"{where}): training diverged"
        )
