"""The controller interface: everything the closed loop needs from a control law.

A controller is an ``nn.Module`` (gains are buffers, so ``.to(dtype/device)`` moves them) with

* ``init_state(batch, dtype, device) -> state`` — a tuple of tensors with leading dim ``batch``
  (empty for memory-less laws); this is the per-rollout "reset";
* ``step(state, q, qd, reference, dt) -> (tau, state, y_hat)`` — the torque for the current
  sample and the state for the next one. ``q, qd: [B, n]``; ``reference: [B or 1, 3, n]`` stacks
  (q_d, q̇_d, q̈_d); ``y_hat`` is a network estimate of eq. 19 (``None`` for laws without one).

``step`` is plain torch code: the eager loop calls it, and the compiled fast path of
:func:`arnac_torch.simulate` is traced from the very same method (no second copy of a law). A
subclass that keeps to tensor operations (no ``.item()``, no data-dependent Python branches) is
compiled like the built-in ones; one that cannot be traced runs eagerly, with one warning.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

State = tuple[Tensor, ...]
Gain = float | Sequence[float]


def gain(name: str, value: Gain, *, positive: bool = True) -> Tensor:
    """A gain as a float64 tensor: a scalar (every joint) or a list of n diagonal entries."""
    tensor = torch.as_tensor(value, dtype=torch.float64)
    if tensor.dim() > 1 or tensor.numel() == 0:
        raise ValueError(f"gain {name} must be a number or a list of numbers, got {value!r}")
    shown = tensor.tolist()
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"gain {name} must be finite, got {shown!r}")
    if positive and not bool((tensor > 0).all()):
        raise ValueError(f"gain {name} must be positive (the law needs it), got {shown!r}")
    if not positive and not bool((tensor >= 0).all()):
        raise ValueError(f"gain {name} must be >= 0, got {shown!r}")
    return tensor


def check_gain_length(name: str, tensor: Tensor, dof: int) -> None:
    """A gain list must have one entry per joint (a scalar fits any robot)."""
    if tensor.dim() == 1 and tensor.numel() != dof:
        raise ValueError(
            f"gain {name} has {tensor.numel()} entries but the robot has {dof} joints "
            f"(give a number or a list of {dof})"
        )


def tracking_errors(q: Tensor, qd: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
    """ε = q_d − q (eq. 9) and ε̇: two ``[B, n]``."""
    return reference.select(-2, 0) - q, reference.select(-2, 1) - qd


class Controller(nn.Module):
    """Base class: memory-less by default."""

    #: names of the gain buffers; :meth:`check_dof` checks their lengths against a robot.
    gain_names: tuple[str, ...] = ()

    def init_state(self, batch: int, dtype: torch.dtype, device: torch.device | str) -> State:
        return ()

    def step(
        self, state: State, q: Tensor, qd: Tensor, reference: Tensor, dt: float
    ) -> tuple[Tensor, State, Tensor | None]:
        raise NotImplementedError

    def check_dof(self, dof: int) -> None:
        """Raise ValueError if a gain list does not fit a robot with ``dof`` joints."""
        for name in self.gain_names:
            check_gain_length(name, getattr(self, name), dof)
