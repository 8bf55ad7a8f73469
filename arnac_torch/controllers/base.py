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

import copy
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

State = tuple[Tensor, ...]
Gain = float | Sequence[float]


class LinearPart(NamedTuple):
    """The stiffness and damping of a law's linear feedback, per joint (what explains most of a
    PD comparison), and the form they were read from (e.g. ``"K_p, K_d"``)."""

    stiffness: list[float]
    damping: list[float]
    form: str


def gain(name: str, value: Gain, *, positive: bool = True) -> Tensor:
    """A gain as a float64 tensor: a scalar (every joint), a list of n diagonal entries, or a
    population ``[B, n]`` / ``[B, 1]`` (one row per robot of a batch: how gain tuning scores B
    candidate gains in one rollout)."""
    tensor = torch.as_tensor(value, dtype=torch.float64)
    if tensor.dim() > 2 or tensor.numel() == 0:
        raise ValueError(
            f"gain {name} must be a number, a list of numbers or a population (one list per "
            f"robot), got {value!r}"
        )
    shown = tensor.tolist()
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"gain {name} must be finite, got {shown!r}")
    if positive and not bool((tensor > 0).all()):
        raise ValueError(f"gain {name} must be positive (the law needs it), got {shown!r}")
    if not positive and not bool((tensor >= 0).all()):
        raise ValueError(f"gain {name} must be >= 0, got {shown!r}")
    return tensor


def check_gain_length(name: str, tensor: Tensor, dof: int) -> None:
    """A gain list must have one entry per joint (a scalar fits any robot; a population's
    rows have n entries or one)."""
    if tensor.dim() >= 1 and tensor.shape[-1] not in ((dof, 1) if tensor.dim() == 2 else (dof,)):
        raise ValueError(
            f"gain {name} has {tensor.shape[-1]} entries but the robot has {dof} joints "
            f"(give a number or a list of {dof})"
        )


def scalar_gain(name: str, value) -> float | Tensor:
    """A gain that acts as one number (X, k_σ, k_u of the adaptive law), >= 0: a float, or for a
    population of B robots a float64 tensor ``[B, 1]`` (one value per robot)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"gain {name} must be a finite number >= 0, got {value!r}")
        return float(value)
    tensor = gain(name, value, positive=False)
    if tensor.dim() == 0:
        return float(tensor)
    return tensor.reshape(-1, 1)


def _checked(name: str, value, dtype: torch.dtype) -> Tensor:
    """An input of :meth:`Controller.forward` as a tensor of the controller's dtype."""
    if not isinstance(value, Tensor):
        return torch.as_tensor(value, dtype=dtype)
    if value.dtype != dtype:
        raise TypeError(
            f"{name} is {value.dtype} but the controller is {dtype}: move the controller "
            f"with .to({value.dtype}) or cast the inputs"
        )
    return value


def tracking_errors(q: Tensor, qd: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
    """ε = q_d − q (eq. 9) and ε̇: two ``[B, n]``."""
    return reference.select(-2, 0) - q, reference.select(-2, 1) - qd


class Controller(nn.Module):
    """A joint-torque control law for the closed loop of :func:`arnac_torch.simulate`.

    Subclasses implement :meth:`step` (and :meth:`init_state` if the law has memory),
    :meth:`settings` (the constructor arguments a checkpoint stores to rebuild it) and
    :meth:`linear_part`. Gains are float64 buffers: ``.to(dtype/device)`` moves them.
    Register a new law under a name with :func:`arnac_torch.controllers.registry.register`.
    """

    #: names of the gain buffers; :meth:`check_dof` checks their lengths against a robot.
    gain_names: tuple[str, ...] = ()

    def init_state(self, batch: int, dtype: torch.dtype, device: torch.device | str) -> State:
        """The law's state at reset, for ``batch`` robots: a tuple of tensors, each with
        leading dimension ``batch`` (``()`` for a memory-less law; ``(Ŵ [B, r, n],)`` for the
        adaptive law of eq. 22)."""
        return ()

    def step(
        self, state: State, q: Tensor, qd: Tensor, reference: Tensor, dt: float
    ) -> tuple[Tensor, State, Tensor | None]:
        """One control period: the torque for the current sample and the state for the next.

        Args:
            state: what :meth:`init_state` (or the previous ``step``) returned.
            q, qd: joint positions and velocities ``[B, n]``.
            reference: ``[B or 1, 3, n]``, the stack (q_d, q̇_d, q̈_d) at this sample.
            dt: the control period in s (the adaptive law's Euler step of eq. 22).

        Returns:
            ``(tau [B, n], next_state, y_hat)``; ``y_hat [B, n]`` is the network's estimate
            Ŵᵀφ of eq. 19, or ``None`` for a law without a network. Outputs have the dtype of
            the inputs (move the controller with ``.to(dtype)`` to match them).
        """
        raise NotImplementedError

    def tiled(self, copies: int) -> Controller:
        """This law for ``copies`` blocks of its batch in one rollout: robot ``c·B + b`` (block
        c) runs as robot b runs here, so a deployed law scores K scenarios in one batch
        (:func:`~arnac_torch.sim.randomize.stack_specs` lays blocks out the same way). A copy:
        population gains (``[B, ·]`` buffers, B > 1) are repeated block after block; gains of
        one value for every robot broadcast as they are. A law holding other per-robot parts
        extends it (:class:`~arnac_torch.controllers.AdaptiveRBF` tiles its network)."""
        if isinstance(copies, bool) or not isinstance(copies, int) or copies < 1:
            raise ValueError(f"copies must be a positive integer, got {copies!r}")
        if copies == 1:
            return self
        out = copy.deepcopy(self)
        for module in out.modules():
            for name, buffer in list(module.named_buffers(recurse=False)):
                if buffer.dim() == 2 and buffer.shape[0] > 1:
                    setattr(module, name, buffer.repeat(copies, 1))
        return out

    def _placement(self) -> tuple[torch.dtype, torch.device]:
        """The dtype and device of the gains (float64 on the CPU for a law without any)."""
        buffer = next(iter(self.buffers()), None)
        if buffer is None:
            return torch.float64, torch.device("cpu")
        return buffer.dtype, buffer.device

    def reset(self, batch: int = 1) -> State:
        """:meth:`init_state` in the controller's own dtype and device."""
        return self.init_state(batch, *self._placement())

    def forward(self, state, q, qd, reference, dt):
        """:meth:`step` with its inputs checked: ``controller(state, q, qd, reference, dt)``.

        NumPy arrays and lists become tensors of the controller's dtype; tensors must already
        have it (outputs follow it); shapes must be ``q, qd [B, n]`` and ``reference [B or 1,
        3, n]``. The closed loop calls :meth:`step` itself (no checks in the hot loop).

        >>> import torch
        >>> from arnac_torch import PD
        >>> pd = PD(kp=100.0, kd=10.0)
        >>> reference = torch.tensor([[[0.1, 0.2], [0.0, 0.0], [0.0, 0.0]]], dtype=torch.float64)
        >>> tau, state, _ = pd(pd.reset(1), [[0.0, 0.0]], [[0.0, 0.0]], reference, 1e-3)
        >>> tau
        tensor([[10., 20.]], dtype=torch.float64)
        """
        dtype, _ = self._placement()
        q, qd, reference = (
            _checked(name, value, dtype)
            for name, value in (("q", q), ("qd", qd), ("reference", reference))
        )
        if q.dim() != 2 or qd.shape != q.shape:
            raise ValueError(
                f"q and qd must be [B, n] of the same shape, got {tuple(q.shape)} and "
                f"{tuple(qd.shape)}"
            )
        n = q.shape[-1]
        dof = getattr(self, "dof", None)
        if dof is not None and n != dof:
            raise ValueError(f"q has {n} joints but the controller has {dof}")
        self.check_dof(n)
        if (
            reference.dim() != 3
            or reference.shape[-2:] != (3, n)
            or reference.shape[0]
            not in (
                1,
                q.shape[0],
            )
        ):
            raise ValueError(
                f"reference must be [B or 1, 3, n] = [{q.shape[0]} or 1, 3, {n}] (q_d, q̇_d, q̈_d "
                f"stacked on dim -2), got {tuple(reference.shape)}"
            )
        return self.step(state, q, qd, reference, float(dt))

    def settings(self) -> dict[str, Any]:
        """The constructor arguments (plain JSON data) that rebuild this law, networks and
        models excluded: what a checkpoint stores (:func:`arnac_torch.save_controller`)."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its settings")

    def linear_part(self, dof: int, nominal_mass: Tensor | None = None) -> LinearPart:
        """Stiffness and damping of the law's linear feedback per joint (``nominal_mass``:
        M̂(q(0)), for a law whose gains act through the inertia, like CTC)."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its linear part")

    def check_dof(self, dof: int) -> None:
        """Raise ValueError if a gain list does not fit a robot with ``dof`` joints."""
        for name in self.gain_names:
            check_gain_length(name, getattr(self, name), dof)
