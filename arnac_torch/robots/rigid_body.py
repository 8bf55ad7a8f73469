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
  an entry-by-entry unrolled Cholesky that fuses into one loop over the batch.

Eager and compiled code take slightly different (equivalent) routes where that pays: batched
``matmul`` / ``linalg.cross`` / ``cumsum`` / LAPACK eagerly (few, large kernels); broadcasting
products, index-mapped cross products, unrolled prefix sums and the unrolled Cholesky when
``torch.compiler.is_compiling()`` (they fuse; the eager ops would be opaque extern calls).
Tests run both routes against Pinocchio.

No Python loop runs over the batch; the loops over joints are static (they unroll under
``torch.compile(fullgraph=True)``), with no data-dependent control flow and no ``.item()``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .base import Mass, RobotModel, net_torque
from .urdf import ChainData, RobotError, parse_chain


def _compiling() -> bool:
    return torch.compiler.is_compiling()


# -- tiny fixed-size linear algebra ------------------------------------------------------------
# Eager: batched matmul / LAPACK (few large kernels). Under torch.compile: broadcasting products
# whose size-3..6 reductions inductor unrolls and fuses with their neighbours.
def _mv(mat: Tensor, vec: Tensor) -> Tensor:
    """``[..., k, l] @ [..., l] -> [..., k]`` (broadcasting)."""
    if not _compiling():
        return (mat @ vec.unsqueeze(-1)).squeeze(-1)
    return (mat * vec.unsqueeze(-2)).sum(-1)


def _mm(a: Tensor, b: Tensor) -> Tensor:
    """``[..., k, l] @ [..., l, m]`` (broadcasting)."""
    if not _compiling():
        return a @ b
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """3-vector cross product over the last dimension (broadcasting)."""
    if not _compiling():
        a, b = torch.broadcast_tensors(a, b)
        return torch.linalg.cross(a, b, dim=-1)
    # a × b = a[1,2,0] b[2,0,1] − a[2,0,1] b[1,2,0]: pointwise index maps, one fused loop
    return a.roll(-1, -1) * b.roll(1, -1) - a.roll(1, -1) * b.roll(-1, -1)


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1)


def _crm(v: Tensor, u: Tensor) -> Tensor:
    """Spatial motion cross product v ×ₘ u = (ω × u_ω, ω × u_v + v_v × u_ω) (RBDA eq. 2.31)."""
    w, lin = v[..., :3], v[..., 3:]
    u_w, u_lin = u[..., :3], u[..., 3:]
    c = _cross(torch.stack((w, w, lin), dim=-2), torch.stack((u_w, u_lin, u_w), dim=-2))
    return torch.cat((c[..., 0, :], c[..., 1, :] + c[..., 2, :]), dim=-1)


def _crf(v: Tensor, f: Tensor) -> Tensor:
    """Spatial force cross product v ×* f = (ω × n + v_v × f, ω × f) (RBDA eq. 2.32)."""
    w, lin = v[..., :3], v[..., 3:]
    f_n, f_f = f[..., :3], f[..., 3:]
    c = _cross(torch.stack((w, lin, w), dim=-2), torch.stack((f_n, f_f, f_f), dim=-2))
    return torch.cat((c[..., 0, :] + c[..., 1, :], c[..., 2, :]), dim=-1)


def _cumsum(x: Tensor, dim: int) -> Tensor:
    """Σ_{k ≤ i} x_k along ``dim`` (the outward pass of a serial chain)."""
    if not _compiling():
        return x.cumsum(dim)
    parts = list(x.unbind(dim))  # unrolled: fuses (cumsum is an extern call)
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
    """Solve ``mat @ x = rhs`` for SPD ``mat [B, n, n]``, ``rhs [B, n]``: Cholesky, unrolled.

    mat = L Lᵀ, then L y = rhs and Lᵀ x = y (LAPACK potrf/potrs' arithmetic), written entry
    by entry on ``[B]`` tensors: under ``torch.compile`` it all fuses into one loop over the
    batch with the n×n factor in registers (a batched LAPACK call is an opaque per-matrix
    kernel, about 5x slower here at n = 7).
    """
    n = mat.shape[-1]
    lower: list[list[Tensor]] = [[] for _ in range(n)]  # lower[i][j], j ≤ i
    inv_diag: list[Tensor] = []
    for j in range(n):
        d = mat[..., j, j]
        for k in range(j):
            d = d - lower[j][k] * lower[j][k]
        ljj = torch.sqrt(d)
        inv_diag.append(1.0 / ljj)
        for i in range(j, n):
            if i == j:
                lower[j].append(ljj)
                continue
            v = mat[..., i, j]
            for k in range(j):
                v = v - lower[i][k] * lower[j][k]
            lower[i].append(v * inv_diag[j])
    y: list[Tensor] = []
    for i in range(n):
        v = rhs[..., i]
        for k in range(i):
            v = v - lower[i][k] * y[k]
        y.append(v * inv_diag[i])
    x: list[Tensor] = [y[0]] * n
    for i in range(n - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, n):
            v = v - lower[k][i] * x[k]
        x[i] = v * inv_diag[i]
    return torch.stack(x, dim=-1)


def _solve_spd(mat: Tensor, rhs: Tensor) -> Tensor:
    """``mat⁻¹ rhs`` for SPD ``mat``: LAPACK Cholesky eagerly, the unrolled one compiled."""
    if _compiling():
        return _solve_spd_unrolled(mat, rhs)
    # cholesky_ex: a non-SPD (diverged, NaN) sample gives NaN for that sample only, no raise
    chol, info = torch.linalg.cholesky_ex(mat)
    out = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
    return torch.where((info == 0).unsqueeze(-1), out, torch.nan)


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
        self._base_acc = t(np.concatenate([np.zeros(3), -g]))  # (0, −g): RBDA §5.3 trick
        body, pose = chain.frame(chain.end_link, role="end_link")
        self._end_body, self._end_offset = body, t(pose[:3])
        self._homogeneous_row = t([[0.0, 0.0, 0.0, 1.0]])
        body, pose = chain.frame(chain.payload_link, role="payload_link")
        self._payload_body, self._payload_pos = body, t(pose[:3, 3])
        self._payload_onehot = t(np.eye(n)[body])
        self._limits = t(chain.limits)
        self._velocity_limits = t(chain.velocity_limits)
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
    def velocity_limits(self) -> Tensor:
        """``[n]`` URDF ``<limit velocity>`` (inf where the file gives none); the ``auto``
        trajectory keeps |q̇_d| below it with a margin."""
        return self._velocity_limits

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
    def _kinematics(self, q: Tensor) -> Tensor:
        """World pose [R | p] of every body, ``[B, n, 3, 4]`` (forward kinematics)."""
        a, b, c = self._rodrigues.unbind(0)
        # sin/cos once per joint (stacked: materialised, not recomputed per matrix entry)
        trig = torch.stack((torch.sin(q), torch.cos(q)), dim=-1)[..., None, None, :]
        rot_local = a + trig[..., 0] * b + trig[..., 1] * c
        pos_local = self._p_tree
        if not self._all_revolute:
            pos_local = pos_local + q.unsqueeze(-1) * self._d
        pos_local = pos_local.expand(q.shape[0], self.dof, 3).unsqueeze(-1)
        local = torch.cat((rot_local, pos_local), dim=-1)  # [B, n, 3, 4]
        frames: list[Tensor] = [local[:, 0]]
        for i in range(1, self.dof):
            prev = frames[-1]  # [R | p] of body i-1; body i = [R R_i | R p_i + p]
            pose = _mm(prev[..., :3], local[:, i])
            frames.append(pose + torch.nn.functional.pad(prev[..., 3:], (3, 0)))
        return torch.stack(frames, dim=1)

    def _motion_subspace(self, pose: Tensor) -> Tensor:
        """Joint motion subspaces S_i in world Plücker coordinates, ``[B, n, 6]`` (ω; v_O).

        Revolute: (a, p × a) with a the world axis through the joint origin p; prismatic (0, a).
        """
        pos = pose[..., 3]
        axis = _mv(pose[..., :3], self._axis)
        if self._all_revolute:
            return torch.cat((axis, _cross(pos, axis)), dim=-1)
        rev = self._revolute.unsqueeze(-1)
        return torch.cat((axis * rev, _cross(pos, axis) * rev + axis * (1.0 - rev)), dim=-1)

    def _inertias(self, pose: Tensor, payload: Tensor | float | None):
        """Body spatial inertias about the world origin (RBDA §2.13) as (m, h, I_O):
        mass ``[n]`` (``[B, n]`` with a payload), first moment h = m c ``[B, n, 3]`` and
        rotational inertia about the world origin ``[B, n, 3, 3]``."""
        rot, pos = pose[..., :3], pose[..., 3]
        com = pos + _mv(rot, self._com)
        mass = self._mass
        inertia = _mm(_mm(rot, self._inertia_com), rot.transpose(-1, -2))
        inertia = inertia + mass[:, None, None] * self._steiner(com)
        first = mass[:, None] * com
        if payload is not None:  # a point mass at the payload link's origin
            k = self._payload_body
            x = pos[:, k] + _mv(rot[:, k], self._payload_pos)  # [B, 3]
            xx = self._steiner(x)
            if isinstance(payload, Tensor):
                mp, mpx, mpxx = payload[:, None], payload[:, None] * x, payload[:, None, None] * xx
            else:
                mp, mpx, mpxx = payload, payload * x, payload * xx
            onehot = self._payload_onehot
            mass = mass + onehot * mp
            first = first + onehot[:, None] * mpx.unsqueeze(1)
            inertia = inertia + onehot[:, None, None] * mpxx.unsqueeze(1)
        return mass, first, inertia

    def _steiner(self, c: Tensor) -> Tensor:
        """|c|² 1 − c cᵀ = −[c]×², the parallel-axis term per unit mass."""
        return _dot(c, c)[..., None, None] * self._eye3 - c.unsqueeze(-1) * c.unsqueeze(-2)

    @staticmethod
    def _apply_inertia(mass: Tensor, first: Tensor, inertia: Tensor, x: Tensor) -> Tensor:
        """Spatial inertia (m, h, I_O) times motion vectors x = (ω; v) ``[..., 6]``:
        (I_O ω + h × v; m v − h × ω). ``mass [...]``, ``first [..., 3]``, ``inertia [..., 3, 3]``
        broadcast against x's leading dimensions."""
        w, v = x[..., :3], x[..., 3:]
        c = _cross(first.unsqueeze(-2), torch.stack((v, w), dim=-2))  # h × v, h × ω
        lin = mass.unsqueeze(-1) * v - c[..., 1, :]
        return torch.cat((_mv(inertia, w) + c[..., 0, :], lin), dim=-1)

    # -- the algorithms ----------------------------------------------------------------------
    def _rnea(self, s: Tensor, inert, qd, qdd, gravity: bool) -> Tensor:
        """RNEA (RBDA Table 5.1) in world coordinates for a serial chain: ``τ [B, n]``.

        v = cumsum(S q̇); a = cumsum(S q̈ + v ×ₘ S q̇) − a_g; f = I a + v ×* I v;
        τ_i = S_iᵀ Σ_{k≥i} f_k. ``qd=None``: the static case f = I (−a_g) = (h × −g; −m g).
        """
        mass, first, inertia = inert
        if qd is None:
            g = self._g.expand_as(first)
            force = torch.cat((-_cross(first, g), -mass.unsqueeze(-1) * g), dim=-1)
        else:
            vj = s * qd.unsqueeze(-1)
            vel = _cumsum(vj, 1)
            aj = _crm(vel, vj)
            if qdd is not None:
                aj = aj + s * qdd.unsqueeze(-1)
            acc = _cumsum(aj, 1)
            if gravity:  # the base accelerates at −g (RBDA §5.3)
                acc = acc + self._base_acc
            # I a and I v in one pass: [B, n, 2, 6]
            prod = self._apply_inertia(
                mass.unsqueeze(-1),
                first.unsqueeze(-2),
                inertia.unsqueeze(-3),
                torch.stack((acc, vel), dim=-2),
            )
            force = prod[..., 0, :] + _crf(vel, prod[..., 1, :])
        return (s * _rev_cumsum(force, 1)).sum(-1)

    def _crba(self, s: Tensor, inert) -> Tensor:
        """CRBA (RBDA Table 6.2) in world coordinates for a serial chain: ``M [B, n, n]``.

        Iᶜ_i = Σ_{k≥i} I_k; M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (no transforms: one frame).
        """
        mass, first, inertia = inert
        batch = first.shape[0]
        packed = torch.cat(
            (mass.expand(batch, self.dof).unsqueeze(-1), first, inertia.flatten(-2)), dim=-1
        )
        packed = _rev_cumsum(packed, 1)  # composite (m, h, I_O), [B, n, 13]
        composite = (packed[..., 0], packed[..., 1:4], packed[..., 4:].unflatten(-1, (3, 3)))
        force = self._apply_inertia(*composite, s)  # Iᶜ_i S_i
        x = _mm(force, s.transpose(-1, -2))  # x[b, i, j] = (Iᶜ_i S_i) · S_j
        return x * self._lower + (x * self._strict_lower).transpose(-1, -2)

    def _state(self, q: Tensor, payload):
        pose = self._kinematics(q)
        return pose, self._motion_subspace(pose), self._inertias(pose, payload)

    def _friction_flat(self, qd: Tensor) -> Tensor:
        return self._viscous * qd + self._coulomb * torch.sign(qd)

    # -- public API --------------------------------------------------------------------------
    def mass_matrix(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """M(q) by CRBA: ``[..., n, n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        _, s, inert = self._state(qf, payload)
        return self._crba(s, inert).reshape(*batch, self.dof, self.dof)

    def gravity(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """G(q) = RNEA(q, 0, 0): ``[..., n]``."""
        batch, (qf,), payload = self._flat(q, payload=payload)
        _, s, inert = self._state(qf, payload)
        return self._rnea(s, inert, None, None, True).reshape(*batch, self.dof)

    def coriolis_torque(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ = RNEA(q, q̇, 0) without gravity: ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, s, inert = self._state(qf, payload)
        return self._rnea(s, inert, qdf, None, False).reshape(*batch, self.dof)

    def bias_torque(
        self, q: Tensor, qd: Tensor, payload: Mass | None = None, friction: bool = True
    ) -> Tensor:
        """C q̇ + G (+ F) = RNEA(q, q̇, 0) (+ F): ``[..., n]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, s, inert = self._state(qf, payload)
        tau = self._rnea(s, inert, qdf, None, True)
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
        _, s, inert = self._state(qf, payload)
        tau = self._rnea(s, inert, qdf, qddf, True)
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
        """q̈ = M⁻¹ (τ − C q̇ − G − F − u): RNEA bias + CRBA + SPD solve, one kinematics pass."""
        extra = () if disturbance is None else (disturbance,)
        batch, (qf, qdf, tauf, *uf), payload = self._flat(q, qd, tau, *extra, payload=payload)
        _, s, inert = self._state(qf, payload)
        bias = self._rnea(s, inert, qdf, None, True)
        if friction:
            bias = bias + self._friction_flat(qdf)
        qdd = _solve_spd(self._crba(s, inert), net_torque(tauf, bias, *uf))
        return qdd.reshape(*batch, self.dof)

    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic ½ Σ vᵢᵀ Iᵢ vᵢ plus potential −Σ mᵢ gᵀ cᵢ: ``[...]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, s, inert = self._state(qf, payload)
        vel = _cumsum(s * qdf.unsqueeze(-1), 1)
        kinetic = 0.5 * (vel * self._apply_inertia(*inert, vel)).sum((-1, -2))
        potential = -_dot(inert[1].sum(1), self._g)
        return (kinetic + potential).reshape(batch)

    def link_pose(self, q: Tensor, link: str) -> Tensor:
        """Homogeneous transform of any URDF link in the root frame: ``[..., 4, 4]``."""
        body, offset = self.chain.frame(link)
        batch, (qf,), _ = self._flat(q)
        offset = torch.as_tensor(offset, dtype=self._dtype, device=self._device)
        if body < 0:
            return offset.expand(*batch, 4, 4)
        pose = self._kinematics(qf)[:, body]
        return self._homogeneous(pose, offset[:3]).reshape(*batch, 4, 4)

    def end_pose(self, q: Tensor) -> Tensor:
        """Homogeneous transform of ``end_link`` in the root frame: ``[..., 4, 4]``."""
        batch, (qf,), _ = self._flat(q)
        pose = self._kinematics(qf)[:, self._end_body]
        return self._homogeneous(pose, self._end_offset).reshape(*batch, 4, 4)

    def _homogeneous(self, pose: Tensor, offset: Tensor) -> Tensor:
        """[R | p] ``[B, 3, 4]`` composed with a fixed [R_o | p_o] ``[3, 4]``, as ``[B, 4, 4]``."""
        rot = pose[..., :3]
        out = _mm(rot, offset) + torch.nn.functional.pad(pose[..., 3:], (3, 0))
        bottom = self._homogeneous_row.expand(pose.shape[0], 1, 4)
        return torch.cat((out, bottom), dim=-2)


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

    >>> import torch
    >>> arm = load_robot("two_link")  # the paper's arm, as a URDF
    >>> arm.dof, arm.joint_names, arm.end_link
    (2, ('joint1', 'joint2'), 'tip')
    >>> arm.mass_matrix(torch.zeros(2, dtype=torch.float64))  # M(q) of Table 1 at q = 0
    tensor([[4.5200, 1.8000],
            [1.8000, 1.0000]], dtype=torch.float64)
    """
    chain = parse_chain(source, end_link, payload_link)
    return RigidBodyRobot(chain, gravity=gravity, dtype=dtype, device=device)


__all__ = ["RigidBodyRobot", "load_robot"]
