"""Flat parameters and the optimiser that works on them: Adam and gradient clipping.

Small networks train at the speed of PyTorch's per-op dispatch, not of their FLOPs: Adam,
gradient clipping and the Polyak update each cost one kernel launch per parameter tensor
(six for a [64, 64] MLP). `FlatParameters` re-homes all parameters of a network as views
of one contiguous tensor, and their gradients as views of one gradient tensor, so each of
those steps is one kernel on one tensor. The modules are unchanged to their users:
`state_dict()`, `load_state_dict()` and autograd see ordinary parameters.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


class FlatParameters:
    """All parameters of `module` as views of one 1-D tensor `data` (gradients: of `grad`).

    With `grads=True` every parameter's `.grad` is a view of `grad` and stays one: zero it
    with `zero_grad()` (never set it to None), and backward() accumulates into the views in
    place. Build it after the module is on its device: `.to()` would replace the views.
    """

    def __init__(self, module: nn.Module, *, grads: bool = True) -> None:
        params = list(module.parameters())
        if not params:
            raise ValueError(f"FlatParameters: {type(module).__name__} has no parameters")
        dtypes = {p.dtype for p in params}
        devices = {p.device for p in params}
        if len(dtypes) > 1 or len(devices) > 1:
            raise ValueError(
                f"FlatParameters: parameters of {type(module).__name__} must share one dtype "
                f"and device, got {sorted(map(str, dtypes))} on {sorted(map(str, devices))}"
            )
        self.params = params
        self.numel = sum(p.numel() for p in params)
        self.data = torch.empty(self.numel, dtype=params[0].dtype, device=params[0].device)
        self.grad = torch.zeros_like(self.data) if grads else None
        self._views: list[torch.Tensor] = []
        self._grad_views: list[torch.Tensor] = []
        offset = 0
        with torch.no_grad():
            for p in params:
                n = p.numel()
                view = self.data[offset : offset + n].view_as(p)
                view.copy_(p)
                p.data = view
                self._views.append(view)
                if self.grad is not None:
                    p.grad = self.grad[offset : offset + n].view_as(p)
                    self._grad_views.append(p.grad)
                offset += n

    @torch.no_grad()
    def rehome(self, data: torch.Tensor, grad: torch.Tensor | None = None) -> None:
        """Move the parameters (and gradients) into `data` (and `grad`): 1-D tensors of
        `numel` elements, e.g. one member's row of rlcore.population's stacked storage.

        `self.data` and `self.grad` keep their identity (`Tensor.set_`), so whoever holds
        them (an agent's soft-update lists) still sees the parameters.
        """
        if data.shape != self.data.shape or (grad is not None and grad.shape != self.data.shape):
            raise ValueError(f"FlatParameters.rehome: needs 1-D tensors of {self.numel} elements")
        data.copy_(self.data)
        self.data.set_(data)
        if grad is not None and self.grad is not None:
            grad.copy_(self.grad)
            self.grad.set_(grad)
        offset = 0
        for k, p in enumerate(self.params):
            n = p.numel()
            p.data = self._views[k] = self.data[offset : offset + n].view_as(p)
            if self._grad_views:
                p.grad = self._grad_views[k] = self.grad[offset : offset + n].view_as(p)
            offset += n

    def zero_grad(self) -> None:
        if self.grad is None:
            raise RuntimeError("FlatParameters: built with grads=False")
        self.grad.zero_()

    def check(self) -> None:
        """Raise if a parameter or gradient was replaced and no longer lives in the flat tensors
        (`module.to()`, `module.zero_grad()` or `p.grad = None` do that)."""
        for p, view in zip(self.params, self._views, strict=True):
            if p.data_ptr() != view.data_ptr():
                raise RuntimeError(
                    "FlatParameters: a parameter was replaced (moved with .to()?); "
                    "build the optimiser after the module is on its device"
                )
        if self.grad is not None:
            for p, view in zip(self.params, self._grad_views, strict=True):
                if p.grad is not view:
                    raise RuntimeError(
                        "FlatParameters: a parameter's .grad was replaced or set to None "
                        "(module.zero_grad() does that); zero gradients with the optimiser's "
                        "zero_grad()"
                    )


def _fused_adam_available(device: torch.device) -> bool:
    if not hasattr(torch, "_fused_adam_"):
        return False
    probe = [torch.zeros(1, device=device) for _ in range(4)]
    try:
        torch._fused_adam_(
            [probe[0]], [probe[1]], [probe[2]], [probe[3]], [], [torch.ones(1, device=device)],
            amsgrad=False, lr=0.0, beta1=0.9, beta2=0.999, weight_decay=0.0, eps=1e-8,
            maximize=False, grad_scale=None, found_inf=None,
        )  # fmt: skip
    except (RuntimeError, NotImplementedError):
        return False
    return True


class Adam:
    """Adam (Kingma & Ba 2015) on the flattened parameters of `module` (L2 weight decay as in
    torch's Adam). `self.flat` is the module's `FlatParameters`.

    The same update as `torch.optim.Adam(weight_decay=wd)`: g <- g + wd p; m <- b1 m + (1-b1) g;
    v <- b2 v + (1-b2) g^2; p <- p - lr m / (1 - b1^t) / (sqrt(v / (1 - b2^t)) + eps).
    One call of PyTorch's fused kernel per step where the device has one, else the same
    formula in five in-place ops. Not a `torch.optim.Optimizer` subclass on purpose: that
    base class wraps every step() in profiler and hook scopes costing more than the kernel.
    """

    def __init__(
        self,
        module: nn.Module,
        lr: float,
        *,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        if not lr > 0.0:
            raise ValueError(f"Adam: lr must be > 0, got {lr}")
        self.flat = flat = FlatParameters(module)
        self.lr, self.betas, self.eps, self.weight_decay = float(lr), betas, eps, weight_decay
        self.exp_avg = torch.zeros_like(flat.data)
        self.exp_avg_sq = torch.zeros_like(flat.data)
        # float32 step counter on the parameters' device, as the fused kernel wants it.
        self.step_count = torch.zeros((), dtype=torch.float32, device=flat.data.device)
        self._one = torch.ones((), device=flat.data.device)  # add_(1) would convert a scalar
        self._fused = _fused_adam_available(flat.data.device)

    def zero_grad(self) -> None:
        self.flat.zero_grad()

    @torch.no_grad()
    def step(self) -> None:
        self.flat.check()
        beta1, beta2 = self.betas
        self.step_count.add_(self._one)
        if self._fused:
            torch._fused_adam_(
                [self.flat.data], [self.flat.grad], [self.exp_avg], [self.exp_avg_sq], [],
                [self.step_count], amsgrad=False, lr=self.lr, beta1=beta1, beta2=beta2,
                weight_decay=self.weight_decay, eps=self.eps, maximize=False,
                grad_scale=None, found_inf=None,
            )  # fmt: skip
            return
        grad = self.flat.grad
        if self.weight_decay:
            grad = grad.add(self.flat.data, alpha=self.weight_decay)
        t = float(self.step_count)
        self.exp_avg.lerp_(grad, 1.0 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
        denom = (self.exp_avg_sq / (1.0 - beta2**t)).sqrt_().add_(self.eps)
        self.flat.data.addcdiv_(self.exp_avg, denom, value=-self.lr / (1.0 - beta1**t))

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step_count.clone(),
            "exp_avg": self.exp_avg.clone(),
            "exp_avg_sq": self.exp_avg_sq.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key in ("step", "exp_avg", "exp_avg_sq"):
            if key not in state:
                raise ValueError(f"Adam state has no {key!r} (saved by another optimiser?)")
        if state["exp_avg"].shape != self.exp_avg.shape:
            raise ValueError(
                f"Adam state holds {state['exp_avg'].numel()} parameters, this network has "
                f"{self.exp_avg.numel()}"
            )
        self.step_count.copy_(state["step"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])


@torch.no_grad()
def step_all(optimizers: list[Adam]) -> None:
    """`opt.step()` for every optimiser of the list (a population's members, one network
    each), in one fused kernel call where the device has it: the same result, element for
    element, as stepping each alone."""
    first = optimizers[0]
    same = all(
        (o.lr, o.betas, o.eps, o.weight_decay)
        == (first.lr, first.betas, first.eps, first.weight_decay)
        for o in optimizers
    )
    if not (first._fused and same):
        for opt in optimizers:
            opt.step()
        return
    torch._foreach_add_([o.step_count for o in optimizers], first._one)
    beta1, beta2 = first.betas
    torch._fused_adam_(
        [o.flat.data for o in optimizers], [o.flat.grad for o in optimizers],
        [o.exp_avg for o in optimizers], [o.exp_avg_sq for o in optimizers], [],
        [o.step_count for o in optimizers], amsgrad=False, lr=first.lr, beta1=beta1,
        beta2=beta2, weight_decay=first.weight_decay, eps=first.eps, maximize=False,
        grad_scale=None, found_inf=None,
    )  # fmt: skip


@torch.no_grad()
def clip_grad_norm(flat: FlatParameters, max_norm: float) -> None:
    """Scale the gradients so their global L2 norm is at most `max_norm` (no host sync).

    torch.nn.utils.clip_grad_norm_'s maths (scale = min(1, max_norm / (norm + 1e-6))) on the
    one flat gradient tensor.
    """
    if flat.grad is None:
        raise ValueError("clip_grad_norm needs FlatParameters built with grads=True")
    norm = torch.linalg.vector_norm(flat.grad)
    flat.grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
