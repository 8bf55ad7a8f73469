"""Batched rigid-body dynamics of a serial chain read from a URDF (SPEC §8).

The algorithms are Featherstone's (*Rigid Body Dynamics Algorithms*, 2008, "RBDA"), written
for a **serial** chain in the **root (world) frame** with spatial vectors about the root
origin (RBDA §2 Plücker coordinates): body i's parent is body i−1, so every recursion over the
tree is a prefix sum over joints, and everything but forward kinematics is vectorised over the
joints, the batch dimension leading:

- forward kinematics: per joint a closed-form Rodrigues rotation
  R_i(q) = A_i + sin q_i B_i + cos q_i C_i (constants folded at load) composed root → tip;
- RNEA, the recursive Newton-Euler algorithm (RBDA Table 5.1): v = cumsum(S q̇),
  a = cumsum(S q̈ + v ×ₘ S q̇) − a_g, f = I a + v ×* I v, τ_i = S_iᵀ Σ_{k≥i} f_k;
  with q̈ = 0 it is the bias C(q, q̇) q̇ + G(q);
- CRBA, the composite-rigid-body algorithm (RBDA Table 6.2): Iᶜ_i = Σ_{k≥i} I_k,
  M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (world frame: no transforms in the inner loop);
- forward dynamics: Cholesky of M and two triangular solves of M q̈ = τ − bias (RBDA §6.2).
  Eager uses LAPACK (``torch.linalg.cholesky`` / ``cholesky_solve``); under ``torch.compile``
  an unrolled column Cholesky that fuses into the surrounding kernel.

No Python loop runs over the batch; the loops over joints are static (they unroll under
``torch.compile(fullgraph=True)``), with no data-dependent control flow and no ``.item()``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .base import Mass, RobotModel
from .urdf import ChainData, RobotError, parse_chain


def _compiling() -> bool:
    return torch.compiler.is_compiling()


# -- tiny fixed-size linear algebra: broadcasting products that inductor fuses -------------------
def _mv(mat: Tensor, vec: Tensor) -> Tensor:
    """``[..., 3, 3] @ [..., 3] -> [..., 3]``."""
    return (mat * vec.unsqueeze(-2)).sum(-1)


def _mtv(mat: Tensor, vec: Tensor) -> Tensor:
    """``[..., 3, 3]ᵀ @ [..., 3] -> [..., 3]``."""
    return (mat * vec.unsqueeze(-1)).sum(-2)


def _mm(a: Tensor, b: Tensor) -> Tensor:
    """``[..., 3, 3] @ [..., 3, 3]``."""
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """3-vector cross product over the last dimension (broadcasting)."""
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return torch.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), dim=-1)


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1)


def _cumsum(x: Tensor, dim: int) -> Tensor:
    """Σ_{k ≤ i} x_k along ``dim`` (the outward pass of a serial chain).

    Under ``torch.compile`` an unrolled sum of n slices (fuses; ``cumsum`` is an extern call).
    """
    if not _compiling():
        return x.cumsum(dim)
    parts = list(x.unbind(dim))
    for i in range(1, len(parts)):
        parts[i] = parts[i - 1] + parts[i]
    return torch.stack(parts, dim)


def _rev_cumsum(x: Tensor, dim: int) -> Tensor:
    """Σ_{k ≥ i} x_k along ``dim`` (the inward / composite pass of a serial chain)."""
    if not _compiling():
        return x.flip(dim).cumsum(dim).flip(dim)
    parts = list(x.unbind(dim))
    for i in range(len(parts) - 2, -1, -1):
        parts[i] = parts[i + 1] + parts[i]
    return torch.stack(parts, dim)


def _solve_spd_unrolled(mat: Tensor, rhs: Tensor) -> Tensor:
    """Solve ``mat @ x = rhs`` for SPD ``mat [B, n, n]`` by an unrolled column Cholesky.

    Same arithmetic as LAPACK's potrf/potrs, written as n² broadcasting ops on ``[B, n]``
    columns so that ``torch.compile`` fuses it (a batched LAPACK call is an opaque kernel).
    """
    n = mat.shape[-1]
    rows = torch.arange(n, device=mat.device)
    cols: list[Tensor] = []  # column j of L, zero above the diagonal
    diag: list[Tensor] = []
    for j in range(n):
        col = mat[..., :, j]
        for k in range(j):
            col = col - cols[k] * cols[k][..., j : j + 1]
        pivot = torch.sqrt(col[..., j : j + 1])
        col = torch.where(rows >= j, col / pivot, 0.0)
        cols.append(col)
        diag.append(pivot[..., 0])
    # L y = rhs (forward, column sweep), then Lᵀ x = y (backward, row dots)
    res = rhs
    ys: list[Tensor] = []
    for j in range(n):
        y = res[..., j] / diag[j]
        ys.append(y)
        res = res - cols[j] * y.unsqueeze(-1)
    xs: list[Tensor] = [ys[0]] * n
    for j in range(n - 1, -1, -1):
        acc = ys[j]
        for k in range(j + 1, n):
            acc = acc - cols[j][..., k] * xs[k]
        xs[j] = acc / diag[j]
    return torch.stack(xs, dim=-1)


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


class RigidBodyRobot(RobotModel):
    """A serial arm from a URDF: RNEA, CRBA and Cholesky forward dynamics, batched.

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
    ) -> None:
        self.chain = chain
        self.name = chain.name
        self.urdf = chain.source
        self.dof = chain.dof
        self.joint_names = chain.joint_names
        self.joint_types = chain.joint_types
        self.end_link = chain.end_link
        self.payload_link = chain.payload_link
        where = chain.path

        try:
            if isinstance(gravity, Tensor):
                gravity = gravity.detach().cpu().tolist()
            g = np.asarray(gravity, dtype=float)
            ok = g.shape == (3,) and bool(np.all(np.isfinite(g)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise RobotError(
                f"{where}: gravity must be 3 finite numbers (x, y, z) in the root frame, "
                f"got {gravity!r}"
            )
        self._gravity_np = g
        n = self.dof
        self._viscous_np = _as_list(where, "viscous", viscous, n, chain.damping)
        self._coulomb_np = _as_list(where, "coulomb", coulomb, n, chain.friction)
        self._dtype = dtype
        self._device = torch.device(device)

        def t(x) -> Tensor:
            return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=self._device)

        # per joint: R_tree R_joint(q) = A + sin q B + cos q C (Rodrigues, RBDA eq. 2.x),
        # p_joint(q) = p_tree + q d (prismatic: d = R_tree axis)
        revolute = np.array([jt != "prismatic" for jt in chain.joint_types])
        a_const = np.zeros((n, 3, 3))
        b_const = np.zeros((n, 3, 3))
        c_const = np.zeros((n, 3, 3))
        d_const = np.zeros((n, 3))
        for i in range(n):
            rot, axis = chain.tree_rotations[i], chain.axes[i]
            skew = np.array(
                [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
            )
            if revolute[i]:
                a_const[i] = rot @ (np.eye(3) + skew @ skew)
                b_const[i] = rot @ skew
                c_const[i] = -rot @ skew @ skew
            else:
                a_const[i] = rot
                d_const[i] = rot @ axis
        self._all_revolute = bool(revolute.all())
        self._rodrigues = t(np.stack([a_const, b_const, c_const], axis=0))  # [3, n, 3, 3]
        self._p_tree = t(chain.tree_translations)
        self._d = t(d_const)
        self._axis = t(chain.axes)
        self._revolute = t(revolute.astype(float))
        self._mass = t(chain.mass)
        self._com = t(chain.com)
        self._inertia_com = t(chain.inertia_com)
        self._g = t(g)
        body, pose = chain.frame(chain.end_link, role="end_link")
        self._end_body, self._end_rot, self._end_pos = body, t(pose[:3, :3]), t(pose[:3, 3])
        body, pose = chain.frame(chain.payload_link, role="payload_link")
        self._payload_body, self._payload_pos = body, t(pose[:3, 3])
        self._payload_onehot = t(np.eye(n)[body])
        self._limits = t(chain.limits)
        self._viscous = t(self._viscous_np)
        self._coulomb = t(self._coulomb_np)
        self._eye3 = t(np.eye(3))
        self._lower = t(np.tril(np.ones((n, n))))
        self._strict_lower = t(np.tril(np.ones((n, n)), -1))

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
    def gravity_vector(self) -> Tensor:
        return self._g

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
        }
        args.update(changes)
        return RigidBodyRobot(self.chain, **args)

    def to(self, dtype: torch.dtype | None = None, device=None) -> RigidBodyRobot:
        return self._copy(dtype=dtype or self._dtype, device=device or self._device)

    def with_friction(self, viscous=None, coulomb=None) -> RigidBodyRobot:
        n, where = self.dof, self.chain.path
        return self._copy(
            viscous=_as_list(where, "viscous", viscous, n, self._viscous_np),
            coulomb=_as_list(where, "coulomb", coulomb, n, self._coulomb_np),
        )

    # -- batching ----------------------------------------------------------------------------
    def _flat(self, *tensors: Tensor, payload: Mass | None = None):
        """Broadcast ``[..., n]`` inputs (and ``payload [...]``) and flatten to ``[B, n]``."""
        n = self.dof
        for x in tensors:
            if x.shape[-1:] != (n,):
                raise ValueError(f"{self.name}: expected [..., {n}] inputs, got {tuple(x.shape)}")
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

    # -- kinematics --------------------------------------------------------------------------
    def _kinematics(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """World rotation ``[B, n, 3, 3]`` and origin ``[B, n, 3]`` of every body."""
        a, b, c = self._rodrigues.unbind(0)
        rot_local = a + torch.sin(q)[..., None, None] * b + torch.cos(q)[..., None, None] * c
        pos_local = self._p_tree + q.unsqueeze(-1) * self._d if not self._all_revolute else None
        rots: list[Tensor] = [rot_local[:, 0]]
        poss: list[Tensor] = [
            pos_local[:, 0] if pos_local is not None else self._p_tree[0].expand(q.shape[0], 3)
        ]
        for i in range(1, self.dof):
            local_p = pos_local[:, i] if pos_local is not None else self._p_tree[i]
            poss.append(poss[-1] + _mv(rots[-1], local_p))
            rots.append(_mm(rots[-1], rot_local[:, i]))
        return torch.stack(rots, dim=1), torch.stack(poss, dim=1)

    def _motion_subspace(self, rot: Tensor, pos: Tensor) -> tuple[Tensor, Tensor]:
        """Joint motion subspaces S_i in world Plücker coordinates: angular, linear ``[B,n,3]``.

        Revolute: (a, p × a) with a the world axis through the joint origin p; prismatic (0, a).
        """
        axis = _mv(rot, self._axis)
        if self._all_revolute:
            return axis, _cross(pos, axis)
        rev = self._revolute.unsqueeze(-1)
        return axis * rev, _cross(pos, axis) * rev + axis * (1.0 - rev)

    def _inertias(self, rot: Tensor, pos: Tensor, payload: Tensor | float | None):
        """Spatial inertias of the bodies about the world origin: m ``[.., n]``, h = m c
        ``[B, n, 3]``, rotational inertia about the origin ``[B, n, 3, 3]`` (RBDA §2.13)."""
        com = pos + _mv(rot, self._com)
        rot_inertia = _mm(_mm(rot, self._inertia_com), rot.transpose(-1, -2))
        mass = self._mass
        cc = com.unsqueeze(-1) * com.unsqueeze(-2)
        steiner = _dot(com, com)[..., None, None] * self._eye3 - cc
        inertia = rot_inertia + mass[:, None, None] * steiner
        first = mass[:, None] * com
        if payload is not None:
            k = self._payload_body
            x = pos[:, k] + _mv(rot[:, k], self._payload_pos)  # payload position [B, 3]
            mp = payload[:, None] if isinstance(payload, Tensor) else payload  # [B, 1] or float
            onehot = self._payload_onehot
            xx = _dot(x, x)[:, None, None] * self._eye3 - x.unsqueeze(-1) * x.unsqueeze(-2)
            mpx, mpxx = mp * x, (mp.unsqueeze(-1) if isinstance(mp, Tensor) else mp) * xx
            mass = mass + onehot * mp
            first = first + onehot[:, None] * mpx.unsqueeze(1)
            inertia = inertia + onehot[:, None, None] * mpxx.unsqueeze(1)
        return mass, first, inertia

    @staticmethod
    def _apply_inertia(mass, first, inertia, ang, lin):
        """Spatial inertia × motion vector (ω, v): (I ω + h × v, m v − h × ω)."""
        m = mass.unsqueeze(-1)
        return _mv(inertia, ang) + _cross(first, lin), m * lin - _cross(first, ang)

    # -- the algorithms ----------------------------------------------------------------------
    def _rnea(self, s_ang, s_lin, inert, qd, qdd, gravity: bool) -> Tensor:
        """RNEA (RBDA Table 5.1) in world coordinates for a serial chain: ``τ [B, n]``."""
        mass, first, inertia = inert
        if qd is None:  # static: f_i = I_i (−a_g) = (h × (−g), −m g)
            g = self._g
            f_ang = -_cross(first, g.expand_as(first))
            f_lin = (-mass.unsqueeze(-1) * g).expand_as(first)
        else:
            vj_ang, vj_lin = s_ang * qd.unsqueeze(-1), s_lin * qd.unsqueeze(-1)
            w, v = _cumsum(vj_ang, 1), _cumsum(vj_lin, 1)  # body velocities
            aj_ang = _cross(w, vj_ang)  # v ×ₘ (S q̇)
            aj_lin = _cross(w, vj_lin) + _cross(v, vj_ang)
            if qdd is not None:
                aj_ang = aj_ang + s_ang * qdd.unsqueeze(-1)
                aj_lin = aj_lin + s_lin * qdd.unsqueeze(-1)
            acc_ang, acc_lin = _cumsum(aj_ang, 1), _cumsum(aj_lin, 1)
            if gravity:  # the base accelerates at −g (RBDA §5.3)
                acc_lin = acc_lin - self._g
            mom_ang, mom_lin = self._apply_inertia(mass, first, inertia, w, v)
            ia_ang, ia_lin = self._apply_inertia(mass, first, inertia, acc_ang, acc_lin)
            # f = I a + v ×* (I v),  v ×* (n, f) = (ω × n + v × f, ω × f)
            f_ang = ia_ang + _cross(w, mom_ang) + _cross(v, mom_lin)
            f_lin = ia_lin + _cross(w, mom_lin)
        fc_ang, fc_lin = _rev_cumsum(f_ang, 1), _rev_cumsum(f_lin, 1)
        return _dot(s_ang, fc_ang) + _dot(s_lin, fc_lin)

    def _crba(self, s_ang, s_lin, inert) -> Tensor:
        """CRBA (RBDA Table 6.2) in world coordinates for a serial chain: ``M [B, n, n]``."""
        mass, first, inertia = inert
        composite = (_rev_cumsum(mass, -1), _rev_cumsum(first, 1), _rev_cumsum(inertia, 1))
        f_ang, f_lin = self._apply_inertia(*composite, s_ang, s_lin)  # Iᶜ_i S_i
        # x[b, i, j] = (Iᶜ_i S_i) · S_j: M_ij for j ≤ i
        x = (f_ang.unsqueeze(2) * s_ang.unsqueeze(1)).sum(-1)
        x = x + (f_lin.unsqueeze(2) * s_lin.unsqueeze(1)).sum(-1)
        return x * self._lower + (x * self._strict_lower).transpose(-1, -2)

    def _state(self, q: Tensor, payload):
        rot, pos = self._kinematics(q)
        s_ang, s_lin = self._motion_subspace(rot, pos)
        return rot, pos, s_ang, s_lin, self._inertias(rot, pos, payload)

    def _friction_flat(self, qd: Tensor) -> Tensor:
        return self._viscous * qd + self._coulomb * torch.sign(qd)

    # -- public API --------------------------------------------------------------------------
    def mass_matrix(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """M(q) by CRBA: ``[..., n, n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        return self._crba(s_ang, s_lin, inert).reshape(*batch, self.dof, self.dof)

    def gravity(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """G(q) = RNEA(q, 0, 0): ``[..., n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        return self._rnea(s_ang, s_lin, inert, None, None, True).reshape(*batch, self.dof)

    def coriolis_torque(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ = RNEA(q, q̇, 0) without gravity: ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        return self._rnea(s_ang, s_lin, inert, qdf, None, False).reshape(*batch, self.dof)

    def bias_torque(
        self, q: Tensor, qd: Tensor, payload: Mass | None = None, friction: bool = True
    ) -> Tensor:
        """C q̇ + G (+ F) = RNEA(q, q̇, 0) (+ F): ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        tau = self._rnea(s_ang, s_lin, inert, qdf, None, True)
        if friction:
            tau = tau + self._friction_flat(qdf)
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
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        tau = self._rnea(s_ang, s_lin, inert, qdf, qddf, True)
        if friction:
            tau = tau + self._friction_flat(qdf)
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
        """q̈ = M⁻¹ (τ − C q̇ − G − F − u): RNEA bias + CRBA + Cholesky, one kinematics pass."""
        if disturbance is not None:
            tau = tau - disturbance
        batch, (qf, qdf, tauf), payload = self._flat(q, qd, tau, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        rhs = tauf - self._rnea(s_ang, s_lin, inert, qdf, None, True)
        if friction:
            rhs = rhs - self._friction_flat(qdf)
        mass = self._crba(s_ang, s_lin, inert)
        if _compiling():
            qdd = _solve_spd_unrolled(mass, rhs)
        else:
            chol = torch.linalg.cholesky(mass)
            qdd = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
        return qdd.reshape(*batch, self.dof)

    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic ½ Σ vᵢᵀ Iᵢ vᵢ plus potential −Σ mᵢ gᵀ cᵢ: ``[...]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, _, s_ang, s_lin, inert = self._state(qf, payload)
        w = _cumsum(s_ang * qdf.unsqueeze(-1), 1)
        v = _cumsum(s_lin * qdf.unsqueeze(-1), 1)
        mom_ang, mom_lin = self._apply_inertia(*inert, w, v)
        kinetic = 0.5 * (_dot(w, mom_ang) + _dot(v, mom_lin)).sum(-1)
        potential = -_dot(inert[1].sum(1), self._g)
        return (kinetic + potential).reshape(batch)

    def link_pose(self, q: Tensor, link: str) -> Tensor:
        """Homogeneous transform of any URDF link in the root frame: ``[..., 4, 4]``."""
        body, pose = self.chain.frame(link)
        batch, (qf,), _ = self._flat(q)
        offset = torch.as_tensor(pose, dtype=self._dtype, device=self._device)
        if body < 0:
            out = offset.expand(qf.shape[0], 4, 4)
        else:
            rot, pos = self._kinematics(qf)
            out = self._compose(rot[:, body], pos[:, body], offset[:3, :3], offset[:3, 3])
        return out.reshape(*batch, 4, 4)

    def end_pose(self, q: Tensor) -> Tensor:
        """Homogeneous transform of ``end_link`` in the root frame: ``[..., 4, 4]``."""
        batch, (qf,), _ = self._flat(q)
        rot, pos = self._kinematics(qf)
        k = self._end_body
        out = self._compose(rot[:, k], pos[:, k], self._end_rot, self._end_pos)
        return out.reshape(*batch, 4, 4)

    @staticmethod
    def _compose(rot: Tensor, pos: Tensor, off_rot: Tensor, off_pos: Tensor) -> Tensor:
        r = _mm(rot, off_rot.expand_as(rot))
        p = pos + _mv(rot, off_pos)
        top = torch.cat((r, p.unsqueeze(-1)), dim=-1)
        bottom = torch.zeros_like(top[:, :1, :])
        bottom = bottom + torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=top.dtype, device=top.device)
        return torch.cat((top, bottom), dim=-2)


def load_robot(
    source: str | os.PathLike,
    end_link: str | None = None,
    *,
    gravity: Sequence[float] | Tensor = (0.0, 0.0, -9.81),
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    payload_link: str | None = None,
) -> RigidBodyRobot:
    """Load a serial arm from a URDF path or a builtin name (``BUILTIN_ROBOTS``).

    ``end_link`` ends the chain (default: the builtin's, or the tip when the moving joints
    form a single chain); joints off the path root → end_link are locked at 0 and their links
    lumped into the body they hang from. ``gravity`` is in the root link's frame.
    ``payload_link`` (default ``end_link``) is where a ``payload`` point mass attaches.
    Raises :class:`RobotError` (a ``ValueError``) with one readable line on any problem.
    """
    chain = parse_chain(source, end_link, payload_link)
    return RigidBodyRobot(chain, gravity=gravity, dtype=dtype, device=device)


__all__ = ["RigidBodyRobot", "load_robot"]
