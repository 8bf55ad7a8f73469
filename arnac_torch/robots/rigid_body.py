"""``RigidBodyRobot``: a serial arm from a URDF as a :class:`~arnac_torch.robots.base.RobotModel`
(SPEC §8), its dynamics those of ``dynamics.py`` over the immutable ``model.py``.

The robot owns what is not dynamics (friction, limits, the copy methods, broadcasting of its
inputs) and picks the layout of each call by one rule on the work: one robot (B = 1) the
joint-major layout (``joint_major.py``, a single robot is bound by its kernel count), any batch
the batch-major one (``dynamics.py``); eager and compiled calls alike, so a call does the same
arithmetic either way. ``algorithm`` ("crba" or "aba") is the model's (config key
``robot.algorithm``), never the batch size's.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .. import names
from .base import Mass, RobotModel
from .dynamics import BatchMajor, Layout, homogeneous
from .joint_major import JointMajor
from .model import build_model, check_gravity
from .urdf import ChainData, RobotError, parse_chain

#: forward dynamics: RNEA bias + CRBA + Cholesky ("crba"), or the articulated-body algorithm
#: ("aba"); a choice of the model (config key robot.algorithm), never of the batch size.
#: Measured (2 shared cores; µs per eager forward_dynamics call, molecule-steps/s compiled,
#: CRBA vs ABA): Panda B = 1 eager 167 vs 314 µs; n = 14 chain B = 1 189 vs 556 µs, B = 500
#: 10.7 vs 8.5 ms; Panda B = 500 compiled 1.2e5 vs 5.5e4 /s: CRBA but for long chains in large
#: eager batches.
ALGORITHMS = names.ALGORITHMS
#: "auto": one robot joint-major, a batch batch-major; the others force one (tests, benchmarks)
LAYOUTS = ("auto", "batch_major", "joint_major")


def _as_list(where: str, what: str, value, n: int, default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    if isinstance(value, Tensor):
        value = value.detach().cpu().tolist()
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.ndim != 1 or arr.size not in (1, n):
        raise RobotError(
            f"{where}: {what} needs 1 or {n} values (one per joint), got {arr.size}: {value!r}"
        )
    if not np.all(np.isfinite(arr)):
        raise RobotError(f"{where}: {what} has a non-finite value: {value!r}")
    return np.broadcast_to(arr, (n,)).astype(float)


@dataclass(frozen=True)
class PerRobot:
    """What differs between the P arms of one geometry in a batch (the K draws of a model
    error, robot b on the inputs' leading dimension): float64 link masses ``[P, n]``, centres
    of mass ``[P, n, 3]``, rotational inertias about the COM ``[P, n, 3, 3]`` and friction
    coefficients ``[P, n]``."""

    mass: np.ndarray
    com: np.ndarray
    inertia_com: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray

    @property
    def robots(self) -> int:
        return self.mass.shape[0]


class RigidBodyRobot(RobotModel):
    """A serial arm from a URDF: RNEA, CRBA and Cholesky (or ABA) forward dynamics, batched.

    Build it with :func:`load_robot`. Body i is the child link of moving joint i with all
    links rigidly attached to it (fixed joints, and branches off the chain locked at 0);
    the root link's frame is the world frame (gravity ``gravity_vector`` in it).
    """

    def __init__(
        self,
        chain: ChainData,
        gravity: Sequence[float] | Tensor = (0.0, 0.0, -9.81),
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        viscous=None,
        coulomb=None,
        algorithm: str = "crba",
        layout: str = "auto",
        per_robot: PerRobot | None = None,
    ) -> None:
        if layout not in LAYOUTS:
            raise RobotError(
                f"{chain.path}: layout must be one of {', '.join(LAYOUTS)}, got {layout!r}"
            )
        if algorithm not in ALGORITHMS:
            raise RobotError(
                f"{chain.path}: algorithm must be one of {', '.join(ALGORITHMS)}, got {algorithm!r}"
            )
        #: forward dynamics: "crba" (RNEA bias + CRBA + Cholesky) or "aba" (articulated body)
        self.algorithm = algorithm
        self.chain = chain
        self.name = chain.name
        self.urdf = chain.source
        self.dof = chain.dof
        self.joint_names = chain.joint_names
        self.joint_types = chain.joint_types
        self.end_link = chain.end_link
        self.payload_link = chain.payload_link
        where, n = chain.path, chain.dof
        self._gravity_np = check_gravity(where, gravity)
        self._viscous_np = _as_list(where, "viscous", viscous, n, chain.damping)
        self._coulomb_np = _as_list(where, "coulomb", coulomb, n, chain.friction)
        if per_robot is not None and layout == "joint_major":
            raise RobotError(f"{where}: a batch of arms (per_robot) takes the batch-major layout")
        #: each robot's own links and friction (a batch of draws), or None: one arm
        self.per_robot = per_robot
        self._dtype = dtype
        self._device = torch.device(device)
        #: the immutable model the dynamics are functions of
        self.model = build_model(chain, self._gravity_np, dtype, self._device)
        #: "auto" (:meth:`layout_of`'s rule), or one layout for every call
        self.layout = layout
        self._batch_major = BatchMajor(self.model)
        self._joint_major = JointMajor(self.model, chain)

        def t(x) -> Tensor:
            return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=self._device)

        self._limits = t(chain.limits)
        self._velocity_limits = t(chain.velocity_limits)
        self._viscous = t(self._viscous_np)
        self._coulomb = t(self._coulomb_np)
        self._has_coulomb = bool(np.any(self._coulomb_np != 0.0))
        self._links = None  # (mass, com, inertia_com) per robot of a batch of arms
        if per_robot is not None:
            self._viscous, self._coulomb = t(per_robot.viscous), t(per_robot.coulomb)
            self._has_coulomb = bool(np.any(per_robot.coulomb != 0.0))
            self._links = (t(per_robot.mass), t(per_robot.com), t(per_robot.inertia_com))

    def per_robot_tensors(self) -> tuple[Tensor, ...]:
        """Each robot's links and friction (:attr:`per_robot`), or none for one arm."""
        return () if self._links is None else (*self._links, self._viscous, self._coulomb)

    def layout_of(self, batch: int) -> Layout:
        """The layout of a call of ``batch`` robots: with ``layout="auto"`` joint-major for one
        robot, batch-major for a batch (eager or compiled alike) and for a batch of arms."""
        if self.layout == "joint_major" or (
            self.layout == "auto" and batch == 1 and self.per_robot is None
        ):
            return self._joint_major
        return self._batch_major

    # -- data ------------------------------------------------------------------------------
    @property
    def viscous(self) -> Tensor:
        return self._viscous

    @property
    def coulomb(self) -> Tensor:
        return self._coulomb

    @property
    def joint_limits(self) -> Tensor:
        return self._limits

    @property
    def velocity_limits(self) -> Tensor:
        """``[n]`` URDF ``<limit velocity>`` (inf where the file gives none); the ``auto``
        trajectory keeps |q̇_d| below it with a margin."""
        return self._velocity_limits

    @property
    def gravity_vector(self) -> Tensor:
        return self.model.g

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def device(self) -> torch.device:
        return self._device

    def __repr__(self) -> str:
        return (
            f"RigidBodyRobot({self.name!r}, dof={self.dof}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device})"
        )

    def _copy(self, **changes) -> RigidBodyRobot:
        args = {
            "gravity": self._gravity_np,
            "dtype": self._dtype,
            "device": self._device,
            "viscous": self._viscous_np,
            "coulomb": self._coulomb_np,
            "algorithm": self.algorithm,
            "layout": self.layout,
            "per_robot": self.per_robot,
        }
        args.update(changes)
        return RigidBodyRobot(self.chain, **args)

    def to(self, dtype: torch.dtype | None = None, device=None) -> RigidBodyRobot:
        return self._copy(dtype=dtype or self._dtype, device=device or self._device)

    def with_algorithm(self, algorithm: str) -> RigidBodyRobot:
        """A copy whose forward_dynamics uses ``algorithm``: "crba" or "aba"."""
        return self._copy(algorithm=algorithm)

    def with_layout(self, layout: str) -> RigidBodyRobot:
        """A copy whose calls all take ``layout`` ("batch_major", "joint_major"), or "auto"."""
        return self._copy(layout=layout)

    def with_friction(self, viscous=None, coulomb=None) -> RigidBodyRobot:
        n, where = self.dof, self.chain.path
        changes = {
            "viscous": _as_list(where, "viscous", viscous, n, self._viscous_np),
            "coulomb": _as_list(where, "coulomb", coulomb, n, self._coulomb_np),
        }
        if self.per_robot is not None:  # every arm of the batch gets the given coefficients
            asked = {"viscous": viscous, "coulomb": coulomb}
            rows = (self.per_robot.robots, 1)
            given = {k: np.tile(changes[k], rows) for k, v in asked.items() if v is not None}
            changes["per_robot"] = dataclasses.replace(self.per_robot, **given)
        return self._copy(**changes)

    # -- batching ----------------------------------------------------------------------------
    def _flat(self, *tensors: Tensor, payload: Mass | None = None):
        """Broadcast ``[..., n]`` inputs (and ``payload [...]``) and flatten to ``[B, n]``."""
        n = self.dof
        for x in tensors:
            if x.shape[-1:] != (n,):
                raise ValueError(f"{self.name}: expected [..., {n}] inputs, got {tuple(x.shape)}")
        lead = tensors[0].shape
        if (  # the simulator's call: [B, n] states, [n] or [B, n] inputs, a 0-d or [B] payload
            len(lead) == 2
            and all(x.shape == lead or x.dim() == 1 for x in tensors)
            and (not isinstance(payload, Tensor) or payload.shape in ((), lead[:1]))
            and (not isinstance(payload, Tensor) or payload.dtype == self._dtype)
        ):
            flat = [x if x.dim() == 2 else x.expand(lead) for x in tensors]
            if isinstance(payload, Tensor):
                payload = payload.expand(lead[:1])
            elif payload is not None:
                payload = float(payload) or None
            return lead[:1], flat, payload
        shapes = [x.shape[:-1] for x in tensors]
        if isinstance(payload, Tensor):
            shapes.append(payload.shape)
        batch = torch.broadcast_shapes(*shapes)
        flat = [x.expand(*batch, n).reshape(-1, n) for x in tensors]
        if isinstance(payload, Tensor):
            payload = payload.to(dtype=self._dtype).expand(batch).reshape(-1)
        elif payload is not None:
            payload = float(payload)
            if payload == 0.0:
                payload = None
        return batch, flat, payload

    def _rows(self, batch: torch.Size, per_robot: Tensor) -> Tensor:
        """A per-robot ``[P, ...]`` tensor for the flattened rows of inputs of leading shape
        ``batch``: robot b is the inputs' leading dimension (as the rollout records them)."""
        if len(batch) == 0 or batch[0] != per_robot.shape[0]:
            raise ValueError(
                f"{self.name}: a batch of {per_robot.shape[0]} arms takes "
                f"[{per_robot.shape[0]}, ..., {self.dof}] inputs, got a batch of {tuple(batch)}"
            )
        rest = batch[1:].numel()
        return per_robot if rest == 1 else per_robot.repeat_interleave(rest, 0)

    def _state(self, q: Tensor, payload, batch: torch.Size):
        layout = self.layout_of(q.shape[0])
        if self._links is None:
            return (layout, *layout.state(q, payload))
        links = tuple(self._rows(batch, x) for x in self._links)
        return (layout, *layout.state(q, payload, links))

    def _friction_flat(self, qd: Tensor, batch: torch.Size) -> Tensor:
        viscous, coulomb = self._viscous, self._coulomb
        if self.per_robot is not None:
            viscous, coulomb = self._rows(batch, viscous), self._rows(batch, coulomb)
        return viscous * qd + coulomb * torch.sign(qd) if self._has_coulomb else viscous * qd

    def friction(self, qd: Tensor) -> Tensor:
        """F(q̇) = viscous ⊙ q̇ + coulomb ⊙ sgn q̇: ``[..., n]`` (a batch of arms: each its own)."""
        if self.per_robot is None:
            return super().friction(qd)
        batch, (qdf,), _ = self._flat(qd)
        return self._friction_flat(qdf, batch).reshape(*batch, self.dof)

    # -- public API --------------------------------------------------------------------------
    def mass_matrix(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """M(q) by CRBA: ``[..., n, n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        return layout.crba(s, inert).reshape(*batch, self.dof, self.dof)

    def gravity(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """G(q) = RNEA(q, 0, 0): ``[..., n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        return layout.rnea(s, inert, None, None, True).reshape(*batch, self.dof)

    def coriolis_torque(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ = RNEA(q, q̇, 0) without gravity: ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        return layout.rnea(s, inert, qdf, None, False).reshape(*batch, self.dof)

    def bias_torque(
        self, q: Tensor, qd: Tensor, payload: Mass | None = None, friction: bool = True
    ) -> Tensor:
        """C q̇ + G (+ F) = RNEA(q, q̇, 0) (+ F): ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        tau = layout.rnea(s, inert, qdf, None, True)
        if friction:
            tau = tau + self._friction_flat(qdf, batch)
        return tau.reshape(*batch, self.dof)

    def inverse_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        qdd: Tensor,
        payload: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """τ = RNEA(q, q̇, q̈) (+ F) (+ u): ``[..., n]``."""
        batch, (qf, qdf, qddf), payload = self._flat(q, qd, qdd, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        tau = layout.rnea(s, inert, qdf, qddf, True)
        if friction:
            tau = tau + self._friction_flat(qdf, batch)
        tau = tau.reshape(*batch, self.dof)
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
        """q̈ = M⁻¹ (τ − C q̇ − G − F − u), one kinematics pass: RNEA bias + CRBA + SPD solve,
        or the articulated-body algorithm (:attr:`algorithm`)."""
        extra = () if disturbance is None else (disturbance,)
        batch, (qf, qdf, tauf, *uf), payload = self._flat(q, qd, tau, *extra, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        fric = self._friction_flat(qdf, batch) if friction else None
        qdd = layout.forward_dynamics(s, inert, qdf, tauf, self.algorithm, fric, *uf)
        return qdd.reshape(*batch, self.dof)

    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic ½ Σ vᵢᵀ Iᵢ vᵢ plus potential −Σ mᵢ gᵀ cᵢ: ``[...]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        layout, s, inert = self._state(qf, payload, batch)
        return layout.energy(s, inert, qdf).reshape(batch)

    def link_pose(self, q: Tensor, link: str) -> Tensor:
        """Homogeneous transform of any URDF link in the root frame: ``[..., 4, 4]``."""
        body, offset = self.chain.frame(link)
        batch, (qf,), _ = self._flat(q)
        offset = torch.as_tensor(offset, dtype=self._dtype, device=self._device)
        if body < 0:
            return offset.expand(*batch, 4, 4)
        pose = self.layout_of(qf.shape[0]).kinematics(qf)[:, body]
        return homogeneous(self.model, pose, offset[:3]).reshape(*batch, 4, 4)

    def end_pose(self, q: Tensor) -> Tensor:
        """Homogeneous transform of ``end_link`` in the root frame: ``[..., 4, 4]``."""
        batch, (qf,), _ = self._flat(q)
        model = self.model
        pose = self.layout_of(qf.shape[0]).kinematics(qf)[:, model.end_body]
        return homogeneous(model, pose, model.end_offset).reshape(*batch, 4, 4)


#: ChainData fields that may differ between the arms of one batch (:func:`stack_arms`)
_PER_ROBOT_FIELDS = ("mass", "com", "inertia_com", "damping", "friction")


def stack_arms(robots: Sequence[RigidBodyRobot], block: int) -> RigidBodyRobot | None:
    """One robot for K blocks of ``block`` arms, block k with ``robots[k]``'s links and
    friction (:class:`PerRobot`); None unless the K arms share their geometry, gravity,
    algorithm and layout (only inertias and friction may differ: a model error's draws)."""
    first = robots[0]

    def same(a, b) -> bool:
        if isinstance(a, np.ndarray):
            return a.shape == b.shape and bool(np.array_equal(a, b))
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, tuple | list):  # link_frames' (body, pose) pairs too
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
        return a == b

    geometry = [f.name for f in dataclasses.fields(first.chain) if f.name not in _PER_ROBOT_FIELDS]
    for r in robots:
        if not isinstance(r, RigidBodyRobot) or r.per_robot is not None:
            return None
        if (r.algorithm, r.layout) != (first.algorithm, first.layout) or r.layout == "joint_major":
            return None
        if not same(r._gravity_np, first._gravity_np):
            return None
        if not all(same(getattr(r.chain, k), getattr(first.chain, k)) for k in geometry):
            return None

    def rows(values) -> np.ndarray:
        return np.repeat(np.stack(values), block, axis=0)

    per_robot = PerRobot(
        mass=rows([r.chain.mass for r in robots]),
        com=rows([r.chain.com for r in robots]),
        inertia_com=rows([r.chain.inertia_com for r in robots]),
        viscous=rows([r._viscous_np for r in robots]),
        coulomb=rows([r._coulomb_np for r in robots]),
    )
    return first._copy(per_robot=per_robot)


def load_robot(
    source: str | os.PathLike,
    end_link: str | None = None,
    *,
    gravity: Sequence[float] | Tensor = (0.0, 0.0, -9.81),
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    payload_link: str | None = None,
    algorithm: str = "crba",
) -> RigidBodyRobot:
    """Load a serial arm from a URDF path or a builtin name (``BUILTIN_ROBOTS``).

    ``end_link`` ends the chain (default: the builtin's, or the tip when the moving joints
    form a single chain); joints off the path root → end_link are locked at 0 and their links
    lumped into the body they hang from. ``gravity`` is in the root link's frame.
    ``payload_link`` (default ``end_link``) is where a ``payload`` point mass attaches.
    ``algorithm``: forward dynamics by "crba" (+ Cholesky) or "aba".
    Raises :class:`RobotError` (a ``ValueError``) with one readable line on any problem.

    >>> import torch
    >>> arm = load_robot("two_link")  # the paper's arm, as a URDF
    >>> arm.dof, arm.joint_names, arm.end_link
    (2, ('joint1', 'joint2'), 'tip')
    >>> arm.mass_matrix(torch.zeros(2, dtype=torch.float64))  # M(q) of Table 1 at q = 0
    tensor([[4.5200, 1.8000],
            [1.8000, 1.0000]], dtype=torch.float64)
    """
    chain = parse_chain(source, end_link, payload_link)
    return RigidBodyRobot(
        chain,
        gravity=gravity,
        dtype=dtype,
        device=device,
        algorithm=algorithm,
    )


__all__ = ["ALGORITHMS", "PerRobot", "RigidBodyRobot", "load_robot", "stack_arms"]
