"""The robot interface every plant of the simulator implements (SPEC §1, §8).

A :class:`RobotModel` is an n-joint manipulator with the equation of motion (paper eq. 1)

    M(q) q̈ + C(q, q̇) q̇ + G(q) + F(q̇) + u = τ,

F(q̇) = viscous ⊙ q̇ + coulomb ⊙ sgn q̇ (eq. 28's form) and u an external disturbance. Every
method is batched over arbitrary leading dimensions: ``q``, ``qd``, ``qdd``, ``tau`` are
``[..., n]``. ``payload`` is an extra point mass (kg) at the origin of ``payload_link``: a float
or a tensor broadcastable to ``q[..., 0]`` (each robot of a batch, or each step, its own value);
``None`` or 0 means none (the paper's m2: 1 → 1.5 kg is a payload of 0.5 kg at the tip).

Subclasses implement the abstract methods; this module derives the rest once: the bias
C q̇ + G (+ F), inverse and forward dynamics (Cholesky solve of M q̈ = τ − bias − u), the
friction law, and the Coriolis *matrix* C(q, q̇) from the Christoffel symbols of ∂M/∂q (by
forward-mode autograd; off the hot path, for plots and property tests: Ṁ − 2C is skew).
"""

from __future__ import annotations

import abc

import torch
from torch import Tensor

Mass = float | Tensor


def net_torque(tau: Tensor, bias: Tensor, disturbance: Tensor | None = None) -> Tensor:
    """τ − (C q̇ + G (+ F)) (− u): what M(q) q̈ equals in eq. 1 (u: the disturbance of eq. 30).

    The one statement of the forward dynamics' right-hand side; every model passes its own bias
    torque (closed form, or RNEA sharing the kinematics pass with CRBA)."""
    rhs = tau - bias
    return rhs if disturbance is None else rhs - disturbance


class RobotModel(abc.ABC):
    """Rigid-body dynamics of an n-joint serial manipulator, batched, autograd-friendly.

    Attributes every model provides (plain attributes or properties):

    - ``name``: str; ``urdf``: the path or builtin name it came from (or None);
    - ``dof``: n; ``joint_names``: n names in q order;
    - ``end_link``: the link whose pose :meth:`end_pose` returns;
    - ``payload_link``: where ``payload`` is attached (default the end link);
    - ``viscous``, ``coulomb``: ``[n]`` friction coefficients; ``joint_limits``: ``[n, 2]``;
    - ``gravity_vector``: ``(3,)`` in the root frame; ``dtype``, ``device``.
    """

    name: str
    urdf: str | None = None
    dof: int
    joint_names: tuple[str, ...]
    end_link: str
    payload_link: str

    # -- data ------------------------------------------------------------------------------
    @property
    @abc.abstractmethod
    def viscous(self) -> Tensor:
        """Viscous friction coefficient per joint, ``[n]`` (URDF ``damping``)."""

    @property
    @abc.abstractmethod
    def coulomb(self) -> Tensor:
        """Coulomb friction coefficient per joint, ``[n]`` (URDF ``friction``)."""

    @property
    @abc.abstractmethod
    def joint_limits(self) -> Tensor:
        """``[n, 2]`` (lower, upper); ±inf where the joint has none (continuous)."""

    @property
    def gravity_vector(self) -> Tensor:
        """Gravitational acceleration in the root frame, ``(3,)``."""
        raise NotImplementedError(f"{type(self).__name__} does not define gravity_vector")

    @property
    def dtype(self) -> torch.dtype:
        return torch.float64

    @property
    def device(self) -> torch.device:
        return torch.device("cpu")

    def to(self, dtype: torch.dtype | None = None, device=None) -> RobotModel:
        """A copy in ``dtype`` / on ``device``. The default suits models whose parameters are
        Python floats (they follow their inputs): it returns ``self``."""
        return self

    @abc.abstractmethod
    def with_friction(self, viscous=None, coulomb=None) -> RobotModel:
        """A copy with other friction coefficients (a scalar or n values each; None keeps)."""

    def without_friction(self) -> RobotModel:
        """A copy with F ≡ 0."""
        return self.with_friction(0.0, 0.0)

    def per_robot_tensors(self) -> tuple[Tensor, ...]:
        """The model's own tensors with robot b of a batch on their leading dimension (a batch
        of arms that differ: the draws of a model error); none for one arm."""
        return ()

    @property
    def batched(self) -> bool:
        """Whether the model is a batch of arms (:meth:`per_robot_tensors`)."""
        return bool(self.per_robot_tensors())

    # -- the model ---------------------------------------------------------------------------
    @abc.abstractmethod
    def mass_matrix(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """M(q): ``[..., n] -> [..., n, n]``, symmetric positive definite."""

    @abc.abstractmethod
    def gravity(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """G(q): ``[..., n]``."""

    @abc.abstractmethod
    def coriolis_torque(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ without forming C: ``[..., n]``."""

    @abc.abstractmethod
    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic + potential energy (potential −Σ m gᵀ p_com): ``[...]``."""

    @abc.abstractmethod
    def end_pose(self, q: Tensor) -> Tensor:
        """Homogeneous transform of ``end_link`` in the root frame: ``[..., 4, 4]``."""

    # -- derived once ------------------------------------------------------------------------
    def friction(self, qd: Tensor) -> Tensor:
        """F(q̇) = viscous ⊙ q̇ + coulomb ⊙ sgn q̇ (eq. 28's form): ``[..., n]``."""
        viscous = self.viscous.to(dtype=qd.dtype, device=qd.device)
        coulomb = self.coulomb.to(dtype=qd.dtype, device=qd.device)
        return viscous * qd + coulomb * torch.sign(qd)

    def bias_torque(
        self, q: Tensor, qd: Tensor, payload: Mass | None = None, friction: bool = True
    ) -> Tensor:
        """C(q, q̇) q̇ + G(q) (+ F(q̇) when ``friction``): ``[..., n]``."""
        out = self.coriolis_torque(q, qd, payload) + self.gravity(q, payload)
        return out + self.friction(qd) if friction else out

    def inverse_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        qdd: Tensor,
        payload: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """τ = M q̈ + C q̇ + G (+ F) (+ u): ``[..., n]``."""
        mass = self.mass_matrix(q, payload)
        tau = (mass @ qdd.unsqueeze(-1)).squeeze(-1) + self.bias_torque(q, qd, payload, friction)
        return tau if disturbance is None else tau + disturbance

    def forward_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        tau: Tensor,
        payload: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """q̈ solving M q̈ + C q̇ + G (+ F) + u = τ (Cholesky of M): ``[..., n]``."""
        rhs = net_torque(tau, self.bias_torque(q, qd, payload, friction), disturbance)
        chol = torch.linalg.cholesky(self.mass_matrix(q, payload))
        return torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)

    def coriolis(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """The Coriolis matrix of the Christoffel symbols: ``[..., n, n]``.

        C_ij = Σ_k ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) q̇_k, so that C q̇ is the Coriolis
        torque and Ṁ − 2C is skew-symmetric. ∂M/∂q_k by n forward-mode products (jvp);
        meant for analysis and tests, not for the simulation loop.
        """
        q, qd = torch.broadcast_tensors(q, qd)
        n = q.shape[-1]
        eye = torch.eye(n, dtype=q.dtype, device=q.device)

        def mass(x: Tensor) -> Tensor:
            return self.mass_matrix(x, payload)

        # dm[..., k, i, j] = ∂M_ij / ∂q_k
        dm = torch.stack(
            [torch.func.jvp(mass, (q,), (eye[k].expand_as(q),))[1] for k in range(n)], dim=-3
        )
        mdot = torch.einsum("...kij,...k->...ij", dm, qd)
        second = torch.einsum("...jik,...k->...ij", dm, qd)  # Σ_k ∂M_ik/∂q_j q̇_k
        third = torch.einsum("...ijk,...k->...ij", dm, qd)  # Σ_k ∂M_jk/∂q_i q̇_k
        return 0.5 * (mdot + second - third)
