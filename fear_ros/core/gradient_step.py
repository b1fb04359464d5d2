"""One gradient step for one or more independent losses: backward, gradient clip, optimizer step.

The Q-network's update and the fear model's update (F(s), F(s, u)) are independent losses over
disjoint parameters. :func:`apply_updates` takes every update due at an env step and makes it in one
autograd pass and one Adam call, which is the same arithmetic as making each on its own: the gradient of
a loss with respect to parameters it does not share with the other losses is unchanged by adding them,
each update's gradients are clipped on their own, and Adam is elementwise per parameter.

Why not ``loss.backward(); clip_grad_norm_(); optimizer.step()`` per loss: on CartPole's MLP (two
linear layers, batch 32) torch's per-call machinery (profiler scopes, regrouping tensors by device and
dtype, lazy-state checks, ``backward()``'s argument checks) cost more than the arithmetic. The fast path
gives the autograd engine the same unit gradients and calls the very kernels ``torch.optim.Adam(fused=True)``
and ``clip_grad_norm_`` call, on the same tensors (the clip's float32 CPU coefficient is rounded alike on the
host), so the results are bit for bit those of the plain calls (``tests/test_gradient_step.py``); any
other optimizer (RMSprop for Atari, or an Adam configured otherwise) takes its own ``step()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.autograd.graph import _engine_run_backward


@dataclass
class PendingUpdate:
    """A loss whose gradient step is still to be made.

    Args:
        loss: Scalar loss of one learner (its graph reaches only ``optimizer``'s parameters).
        optimizer: The learner's optimizer.
        max_grad_norm: Clip this learner's gradients to this global L2 norm first; 0 = no clip.
        gradients_ready: The loss's gradients are already in the parameters' ``.grad`` (computed in numpy,
            :mod:`fear_ros.core.numpy_gradients`); ``loss`` is then its value only, with no graph.
    """

    loss: torch.Tensor
    optimizer: torch.optim.Optimizer
    max_grad_norm: float = 0.0
    gradients_ready: bool = False


def apply_updates(updates: Sequence[PendingUpdate]) -> None:
    """Make every update: one backward over all losses, each one's clip, then their optimizer steps.

    The losses must depend on disjoint parameters (separate networks), as the Q-network's and the fear
    models' do; then this equals, update by update, ``zero_grad(set_to_none=True); loss.backward();
    clip_grad_norm_(...); step()``. An update whose gradients are ready skips the backward.
    """
    if not updates:
        return
    losses = tuple(update.loss for update in updates if not update.gradients_ready)
    for update in updates:
        if not update.gradients_ready:
            _clear_gradients(update.optimizer)
    if losses:
        # torch.autograd.backward's argument checks and ones_like per loss took a quarter of the whole
        # backward (~40 of ~180 µs on CartPole); the engine gets the same unit gradients from a cache.
        _engine_run_backward(
            losses,
            tuple(_unit_gradient(loss) for loss in losses),
            False,
            False,
            (),
            allow_unreachable=True,
            accumulate_grad=True,
        )
    for update in updates:
        if update.max_grad_norm > 0:
            clip_gradients(_gradients(update.optimizer), update.max_grad_norm)
    step_optimizers([update.optimizer for update in updates])


#: d loss / d loss = 1 per (device, dtype): what ``loss.backward()`` builds with ``ones_like`` for a scalar loss.
#: The engine only reads it (each loss's backward function makes new tensors; a parameter's gradient is never
#: this tensor, since accumulation copies a gradient the caller still holds).
_UNIT_GRADIENTS: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}


def _unit_gradient(loss: torch.Tensor) -> torch.Tensor:
    if loss.dim() != 0:
        raise ValueError(f"a pending update's loss must be a scalar, got shape {tuple(loss.shape)}")
    key = (loss.device, loss.dtype)
    if key not in _UNIT_GRADIENTS:
        _UNIT_GRADIENTS[key] = torch.ones((), dtype=loss.dtype, device=loss.device)
    return _UNIT_GRADIENTS[key]


def _clear_gradients(optimizer: torch.optim.Optimizer) -> None:
    # zero_grad(set_to_none=True) without its profiler scope and foreach regrouping.
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


def _gradients(optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
    return [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]


@torch.no_grad()
def clip_gradients(gradients: list[torch.Tensor], max_norm: float) -> None:
    """Scale ``gradients`` in place to a global L2 norm of at most ``max_norm``.

    ``torch.nn.utils.clip_grad_norm_``'s arithmetic (the same norms, coefficient and multiply, so the
    same bits) for gradients on one device and of one dtype, without its regrouping of the tensors. On
    the CPU in float32 the coefficient is computed on the host and the multiply is skipped where the
    clamped coefficient is 1 (most updates).
    """
    if not gradients:
        return
    norms = torch._foreach_norm(gradients, 2.0)
    total_norm = torch.linalg.vector_norm(torch.stack(norms), 2.0)
    if total_norm.device.type != "cpu" or total_norm.dtype != torch.float32:
        # No host read on an accelerator: it would wait for the device every update.
        clip_coef = max_norm / (total_norm + 1e-6)
        torch._foreach_mul_(gradients, torch.clamp(clip_coef, max=1.0))
        return
    clip_coef = clip_coefficient(total_norm.item(), max_norm)
    # A gradient times a clamped coefficient of 1 is that gradient: the multiply only matters below 1
    # (and for NaN, which it spreads as clip_grad_norm_ does).
    if not clip_coef >= 1.0:
        torch._foreach_mul_(gradients, torch.tensor(clip_coef, dtype=torch.float32))


def clip_coefficient(total_norm: float, max_norm: float) -> np.float32:
    """``max_norm / (total_norm + 1e-6)`` as ``clip_grad_norm_`` computes it on a float32 CPU tensor, on the host.

    torch rounds each step to float32: ``total_norm + 1e-6``, its reciprocal, then the product with
    ``max_norm`` (``Tensor.__rtruediv__`` is ``reciprocal() * other``); numpy float32 scalars round alike.
    """
    shifted = np.float32(total_norm) + np.float32(1e-6)
    return np.float32(1.0) / shifted * np.float32(max_norm)


def is_plain_fused_adam(optimizer: torch.optim.Optimizer) -> bool:
    """Whether :func:`step_optimizers` can make ``optimizer``'s step with the fused Adam kernel itself.

    That is ``torch.optim.Adam(fused=True)`` with a float learning rate and none of amsgrad, maximize,
    capturable, differentiable or decoupled weight decay (each would change the kernel's arguments).
    """
    if type(optimizer) is not torch.optim.Adam:
        return False
    return all(
        group["fused"]
        and not isinstance(group["lr"], torch.Tensor)
        and not (
            group["amsgrad"]
            or group["maximize"]
            or group["capturable"]
            or group["differentiable"]
            or group.get("decoupled_weight_decay", False)
        )
        for group in optimizer.param_groups
    )


@dataclass
class _FusedAdamPlan:
    """One plain fused Adam's tensors, gathered once (per-step regrouping was a third of its cost)."""

    state: dict  # the optimizer's ``state`` it was gathered from: load_state_dict replaces that dict
    parameters: list[torch.Tensor]
    exp_avgs: list[torch.Tensor]
    exp_avg_sqs: list[torch.Tensor]
    steps: list[torch.Tensor]  # each parameter's step count: the elements of ``step_counts``
    step_counts: torch.Tensor  # all of them in one tensor: one add per step instead of a foreach add (2 vs 11 µs)
    group: dict  # its one parameter group (read each step: its lr may change)

    def settings(self) -> tuple:
        """Device, dtype, lr, beta1, beta2, eps, weight decay: plans with equal settings share a kernel call."""
        group, first = self.group, self.parameters[0]
        return (first.device, first.dtype, group["lr"], *group["betas"], group["eps"], group["weight_decay"])


def _fused_adam_plan(optimizer: torch.optim.Optimizer) -> _FusedAdamPlan | None:
    """``optimizer``'s plan, (re)built when missing or stale; None when it cannot take the fast path."""
    plan = getattr(optimizer, "_fear_ros_fused_adam_plan", None)
    if plan is not None and plan.state is optimizer.state:
        return plan
    if not is_plain_fused_adam(optimizer) or len(optimizer.param_groups) != 1:
        return None
    group = optimizer.param_groups[0]
    parameters = list(group["params"])
    if len({(p.device, p.dtype) for p in parameters}) != 1:
        return None
    for p in parameters:
        if not optimizer.state[p]:
            _initial_adam_state(optimizer.state[p], p)
    states = [optimizer.state[p] for p in parameters]
    step_counts = torch.stack([state["step"] for state in states])
    for index, state in enumerate(states):
        # The same counts, now views of one tensor; state_dict and checkpoints read them as before.
        state["step"] = step_counts[index]
    plan = _FusedAdamPlan(
        optimizer.state,
        parameters,
        [state["exp_avg"] for state in states],
        [state["exp_avg_sq"] for state in states],
        [state["step"] for state in states],
        step_counts,
        group,
    )
    optimizer._fear_ros_fused_adam_plan = plan
    return plan


@torch.no_grad()
def step_optimizers(optimizers: Sequence[torch.optim.Optimizer]) -> None:
    """``optimizer.step()`` for each; plain fused Adams share fused-kernel calls (one per set of settings).

    The kernel is elementwise, so stepping several parameter lists in one call changes no result; each
    parameter keeps its own step count and moments in its optimizer's ``state`` (state_dict and
    checkpoints are unchanged). A fused Adam whose parameters do not all have gradients, or that has
    several parameter groups, takes its own ``step()`` (it skips the ones without, as here).
    """
    batches: dict[tuple, tuple[list[torch.Tensor], ...]] = {}
    for optimizer in optimizers:
        plan = _fused_adam_plan(optimizer)
        grads = None if plan is None else [p.grad for p in plan.parameters]
        if plan is None or any(grad is None for grad in grads):
            optimizer.step()
            continue
        batch = batches.setdefault(plan.settings(), ([], [], [], [], [], []))
        plan_tensors = (plan.parameters, grads, plan.exp_avgs, plan.exp_avg_sqs, plan.steps, [plan.step_counts])
        for tensors, values in zip(batch, plan_tensors, strict=True):
            tensors.extend(values)
    for settings, (params, grads, exp_avgs, exp_avg_sqs, steps, step_counts) in batches.items():
        _, _, lr, beta1, beta2, eps, weight_decay = settings
        # What torch.optim.adam._fused_adam does for one device and dtype (its foreach add of 1 to each
        # step count, here one add per optimizer).
        for counts in step_counts:
            counts.add_(1)
        torch._fused_adam_(
            params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=weight_decay,
            eps=eps,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )


def _initial_adam_state(state: dict, parameter: torch.Tensor) -> None:
    """Adam's lazy state for a fused group (``torch.optim.Adam._init_group``): step 0 on the device, zero moments."""
    state["step"] = torch.zeros((), dtype=torch.float32, device=parameter.device)
    state["exp_avg"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)
    state["exp_avg_sq"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)
