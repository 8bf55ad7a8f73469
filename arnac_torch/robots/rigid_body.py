"""Batched rigid-body dynamics of a serial chain read from a URDF (SPEC §8).

The algorithms are Featherstone's (*Rigid Body Dynamics Algorithms*, 2008, "RBDA"), written
for a **serial** chain in the **root (world) frame** with spatial vectors about the root
origin (RBDA §2 Plücker coordinates): body i's parent is body i−1, so every recursion over the
tree is a prefix sum over joints, and everything but forward kinematics (and ABA's two sweeps)
is vectorised over the joints:

- forward kinematics: per joint a closed-form Rodrigues rotation
  R_i(q) = A_i + sin q_i B_i + cos q_i C_i (constants folded at load) composed root → tip;
- RNEA, the recursive Newton-Euler algorithm (RBDA Table 5.1): v = cumsum(S q̇),
  a = cumsum(S q̈ + v ×ₘ S q̇) − a_g, f = I a + v ×* I v, τ_i = S_iᵀ Σ_{k≥i} f_k;
  with q̈ = 0 it is the bias C(q, q̇) q̇ + G(q);
- CRBA, the composite-rigid-body algorithm (RBDA Table 6.2): Iᶜ_i = Σ_{k≥i} I_k,
  M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (world frame: no transforms in the inner loop);
- forward dynamics (``algorithm``, the model's choice): "crba", Cholesky of M and two
  triangular solves of M q̈ = τ − bias (RBDA §6.2; eager LAPACK, compiled an entry-by-entry
  unrolled Cholesky that fuses into one loop over the batch); or "aba", the O(n)
  articulated-body algorithm (RBDA Table 7.1) in the world frame.

The two routes keep one set of formulas and differ in how they pack them into kernels:

- compiled (``torch.compiler.is_compiling()``), batch-major ``[B, n, ...]``: broadcasting
  products, index-mapped cross products, unrolled prefix sums, inertias as (m, h, I_O): they
  fuse, and do the fewest flops;
- eager, joint-major ``[n, B, ...]``: a small batch is bound by the number of kernels, so the
  per-joint constants are folded into small matrices applied by one ``bmm`` over all joints:
  the local transforms in one ``baddbmm``, the root → tip composition as a log-depth scan,
  each body's world pseudo-inertia T J Tᵀ and joint-axis Plücker matrix T L Tᵀ by congruence
  with its 4x4 pose (the 6x6 inertias and S then are linear maps of them, one ``mm`` each),
  sums over joints as ``mm`` with 0/1 matrices, cross products as ``mm`` of v ⊗ u with ±1
  tables.

Why two layouts (and ~1 000 lines in one module): one layout with one arithmetic would cost the
single eager robot its speed. Measured 2026-12-24 (Panda, forward_dynamics, B = 1, eager, one
thread, 3 alternated rounds in one process, machine loaded): joint-major 641-1 123 µs,
batch-major with the eager helpers 1 613-1 665 µs, batch-major with the compiled forms (the
arithmetic the compiled path runs) 3 288-3 679 µs; at B = 500 the eager helpers 13.4-15.6 ms
against 31-35 ms for the compiled forms. The two agree to 4e-14 (B = 1) and 6e-11 (B = 500,
LAPACK against the unrolled Cholesky) relative.

Tests run both routes against Pinocchio. No Python loop runs over the batch; the loops over
joints are static (they unroll under ``torch.compile(fullgraph=True)``), with no data-dependent
control flow and no ``.item()``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import NamedTuple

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


def _bilinear_apply(v: Tensor, u: Tensor, table: Tensor) -> Tensor:
    """Eager bilinear map of 6-vectors: (v ⊗ u) @ table, one ``mm`` (see :func:`_bilinear`)."""
    outer = v.unsqueeze(-1) * u.unsqueeze(-2)
    return torch.mm(outer.view(-1, 36), table).view(outer.shape[:-1])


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


# -- constant maps for the eager route (built once per robot, in float64 NumPy) ---------------
def _np_crm(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """v ×ₘ u (RBDA eq. 2.31), NumPy: the definition the eager map is built from."""
    return np.concatenate((np.cross(v[:3], u[:3]), np.cross(v[:3], u[3:]) + np.cross(v[3:], u[:3])))


def _np_crf(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """v ×* f (RBDA eq. 2.32), NumPy."""
    return np.concatenate((np.cross(v[:3], f[:3]) + np.cross(v[3:], f[3:]), np.cross(v[:3], f[3:])))


def _bilinear(product) -> np.ndarray:
    """The ``[36, 6]`` matrix C of a bilinear map of two 6-vectors: product(v, u) =
    (v ⊗ u).flatten() @ C. Its entries are 0 and ±1, so the matmul adds the same two products
    per entry as the cross-product formula (and exact zeros)."""
    eye = np.eye(6)
    return np.stack([product(eye[i], eye[j]) for i in range(6) for j in range(6)])


def _pseudo_inertia(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
    """The 4x4 pseudo-inertia J = ∫ (x, 1)(x, 1)ᵀ dm = [[Σ, m c], [m cᵀ, m]] of a body about
    its frame (Σ = ½ tr(I_c) 1 − I_c + m c cᵀ); in another frame it is T J Tᵀ, T the 4x4 pose."""
    out = np.zeros((4, 4))
    out[:3, :3] = 0.5 * np.trace(inertia_com) * np.eye(3) - inertia_com + mass * np.outer(com, com)
    out[:3, 3] = out[3, :3] = mass * com
    out[3, 3] = mass
    return out


def _pseudo_lift() -> np.ndarray:
    """``[16, 36]``: a pseudo-inertia J (row-major) → the 6x6 spatial inertia (row-major)
    [[I_O, h×], [h×ᵀ, m 1]] with I_O = tr(Σ) 1 − Σ, h = J[:3, 3], m = J[3, 3];
    (ω; v) ↦ (I_O ω + h × v; m v − h × ω)."""
    out = np.zeros((4, 4, 6, 6))
    for i in range(3):
        for j in range(3):
            out[i, j, i, j] -= 1.0
            out[j, j, i, i] += 1.0
        out[3, 3, 3 + i, 3 + i] = 1.0
        skew = np.array([np.cross(np.eye(3)[i], np.eye(3)[j]) for j in range(3)]).T  # [e_i]×
        out[i, 3, :3, 3:] = skew
        out[i, 3, 3:, :3] = skew.T
    return out.reshape(16, 36)


#: forward dynamics: RNEA bias + CRBA + Cholesky ("crba"), or the articulated-body algorithm
#: ("aba"); a choice of the model (config key robot.algorithm), never of the batch size.
#: Measured (2 shared cores; µs per eager forward_dynamics call, molecule-steps/s compiled,
#: CRBA vs ABA): Panda B = 1 eager 167 vs 314 µs; n = 14 chain B = 1 189 vs 556 µs, B = 500
#: 10.7 vs 8.5 ms; Panda B = 500 compiled 1.2e5 vs 5.5e4 /s: CRBA but for long chains in large
#: eager batches.
ALGORITHMS = ("crba", "aba")
#: Eager calls of at most this many robots take the joint-major route (few kernels); larger
#: batches the batch-major one (fewer flops). Measured on the Panda (Python path, µs per
#: forward_dynamics, load 2.7): B = 1 joint-major 271 vs batch-major 628, B = 32 518 vs 897,
#: B = 64 922 vs 1651, B = 128 1809 vs 1588, B = 500 6328 vs 4159.
JOINT_MAJOR_MAX_BATCH = 64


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


class _Spatial(NamedTuple):
    """The eager route's inertias: 6x6 spatial inertias about the world origin of the bodies
    and of the composite bodies Σ_{k≥i} (CRBA's), ``[B, n, 6, 6]`` each."""

    body: Tensor
    composite: Tensor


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
        algorithm: str = "crba",
    ) -> None:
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
        self._lower_mask = torch.as_tensor(np.tril(np.ones((n, n), dtype=bool)), device=device)
        self._has_coulomb = bool(np.any(self._coulomb_np != 0.0))
        self._eager_constants(chain, a_const, b_const, c_const)

    def _eager_constants(self, chain: ChainData, a_const, b_const, c_const) -> None:
        """Constant maps of the eager route (:meth:`_frames_eager`, :meth:`_state_eager`).

        A small batch is bound by the number of kernels, not by flops, so the per-joint
        constants are stacked joint-major and applied by one ``bmm`` over the joints; the sums
        over joints are one ``mm`` with a constant 0/1 matrix."""
        n, r = self.dof, self.dof + 1  # r rows: the n bodies and the payload point
        feats = 2 if self._all_revolute else 3
        # local transform of joint i (4x4, row-major) = (sin q, cos q[, q]) @ lin_i + const_i;
        # slot n: the identity (the scan's padding, the payload's row)
        lin = np.zeros((r, feats, 4, 4))
        lin[:n, 0, :3, :3], lin[:n, 1, :3, :3] = b_const, c_const
        if feats == 3:
            lin[:n, 2, :3, 3] = self._d.cpu().numpy()
        const = np.zeros((r, 4, 4))
        const[:n, :3, :3], const[:n, :3, 3], const[:, 3, 3] = a_const, chain.tree_translations, 1.0
        const[n, :3, :3] = np.eye(3)
        # per row r (the n bodies, then the payload point on its body): the pseudo-inertia J_r
        # (the payload's per unit mass) and the Plücker matrix L_i = e4 (axis, 1)ᵀ − (axis, 1) e4ᵀ
        # of joint i's axis line; in the world T J Tᵀ and T L Tᵀ (T the row's 4x4 pose), whose
        # entries give the 6x6 inertia (a linear lift) and S_i = (direction, moment) (a
        # selection). The last row, without a payload, is the scan's identity with J = 0.
        k = self._payload_body
        congruent = np.zeros((2, r, 4, 8))
        for i in range(n):
            congruent[:, i, :, :4] = _pseudo_inertia(
                chain.mass[i], chain.com[i], chain.inertia_com[i]
            )
            line = np.zeros((4, 4))
            line[3, :3], line[:3, 3] = chain.axes[i], -chain.axes[i]
            congruent[:, i, :, 4:] = line
        congruent[1, n, :, :4] = _pseudo_inertia(
            1.0, self._payload_pos.cpu().numpy(), np.zeros((3, 3))
        )
        select = np.zeros((n, 4, 4, 6))  # T L Tᵀ -> S: revolute (L[3, :3]; L[1,2], L[2,0], L[0,1])
        for i in range(n):
            if chain.joint_types[i] == "prismatic":
                select[i, 3, :3, 3:] = np.eye(3)
            else:
                select[i, 3, :3, :3] = np.eye(3)
                select[i, 1, 2, 3] = select[i, 2, 0, 4] = select[i, 0, 1, 5] = 1.0
        # rows -> the bodies (the payload row folded into body k) and the composite bodies
        # Σ_{k≥i}: [2n, r]
        fold = np.concatenate([np.eye(n), np.eye(n)[:, k : k + 1]], axis=1)
        upper = np.triu(np.ones((n, n)))

        def t(x) -> Tensor:
            return torch.as_tensor(np.ascontiguousarray(x), dtype=self._dtype, device=self._device)

        self._local_lin = t(lin.reshape(r, feats, 16))
        self._local_const = t(const.reshape(r, 1, 16))
        self._congruent = t(congruent)  # [without, with payload][r, 4, 8]: (J | L) per row
        self._select = t(select.reshape(n, 16, 6))
        self._bodies = t(np.concatenate([fold, upper @ fold]))
        self._lift = t(_pseudo_lift())
        self._payload_row = t(np.eye(r)[n][:, None])  # [r, 1]
        self._unit_rows = t((1.0 - np.eye(r)[n])[:, None])
        self._upper = t(upper)
        self._indices: dict[int, tuple] = {}  # per batch size: the scan's and the rows' gathers
        self._cross_motion = t(_bilinear(_np_crm))  # [36, 6]: (v ⊗ u) -> v ×ₘ u
        self._cross_force = t(_bilinear(_np_crf))  # [36, 6]: (v ⊗ f) -> v ×* f
        self._moment_index = ((2, 0, 1), (4, 5, 3))  # h from the 6x6 (its h× block)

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
            "algorithm": self.algorithm,
        }
        args.update(changes)
        return RigidBodyRobot(self.chain, **args)

    def to(self, dtype: torch.dtype | None = None, device=None) -> RigidBodyRobot:
        return self._copy(dtype=dtype or self._dtype, device=device or self._device)

    def with_algorithm(self, algorithm: str) -> RigidBodyRobot:
        """A copy whose forward_dynamics uses ``algorithm``: "crba" or "aba"."""
        return self._copy(algorithm=algorithm)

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

    # -- layout: eager tensors are joint-major [n, B, ...], compiled ones batch-major [B, n, ...]
    # Eager, the joint axis leads so that every per-joint constant applies by one bmm over the
    # joints (the batch is the rows of each product) and the sums over joints are one mm;
    # compiled, everything fuses whatever the layout. The algorithms below are written once,
    # on these helpers.
    def _joint_major_route(self, batch: int) -> bool:
        """Whether a call of ``batch`` robots takes the eager joint-major route (else the
        batch-major one: eager helpers, or compiled)."""
        return not _compiling() and batch <= JOINT_MAJOR_MAX_BATCH

    @staticmethod
    def _jm(inert) -> bool:
        return isinstance(inert, _Spatial)

    def _joint_major(self, x: Tensor, inert) -> Tensor:
        """``[B, n]`` → the route's layout (joint-major ``[n, B]``, a view)."""
        return x.t() if self._jm(inert) else x

    def _joint_dim(self, inert) -> int:
        return 0 if self._jm(inert) else 1

    def _prefix(self, x: Tensor, inert) -> Tensor:
        """Σ_{k ≤ i} x_k over the joints (the outward pass of a serial chain)."""
        return x.cumsum(0) if self._jm(inert) else _cumsum(x, 1)

    def _suffix(self, x: Tensor, inert) -> Tensor:
        """Σ_{k ≥ i} x_k over the joints (the inward pass): joint-major one mm."""
        if not self._jm(inert):
            return _rev_cumsum(x, 1)
        return torch.mm(self._upper, x.reshape(self.dof, -1)).view(x.shape)

    def _project(self, s: Tensor, force: Tensor, inert) -> Tensor:
        """τ_i = S_iᵀ Σ_{k≥i} f_k as ``[B, n]``."""
        tau = (s * self._suffix(force, inert)).sum(-1)
        return tau.t() if self._jm(inert) else tau

    # -- kinematics --------------------------------------------------------------------------
    def _kinematics(self, q: Tensor) -> Tensor:
        """World pose [R | p] of every body, ``[B, n, 3, 4]`` (forward kinematics).

        Joint i's local transform is R_tree R_joint(q) = A + sin q B + cos q C (Rodrigues,
        constants folded at load), p = p_tree (+ q d, prismatic); the world poses are its prefix
        products root → tip. Eager: :meth:`_frames_eager`; compiled: the sequential 3x4
        composition (it fuses, and does the fewest flops)."""
        if self._joint_major_route(q.shape[0]):
            frames = self._frames_eager(q)[: self.dof * q.shape[0]]
            return frames.view(self.dof, q.shape[0], 4, 4).transpose(0, 1)[..., :3, :]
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

    def _gathers(self, batch: int) -> tuple:
        """Index tensors of the eager route for ``batch`` (cached): per scan step d, each slot's
        earlier slot (i − d for i ≥ d, else the identity slot n); and the rows (the bodies,
        then the payload's body). Entries are slot · B + b (joint-major)."""
        found = self._indices.get(batch)
        if found is None:
            with torch.inference_mode(False):  # normal tensors: autograd may save them later
                found = self._new_gathers(batch)
            self._indices[batch] = found
        return found

    def _new_gathers(self, batch: int) -> tuple:
        n, lanes = self.dof, torch.arange(batch, device=self._device)

        def expand(slots) -> Tensor:
            slots = torch.as_tensor(slots, device=self._device)
            return (slots[:, None] * batch + lanes).reshape(-1)

        steps, d = [], 1
        while d < n:
            steps.append(expand([i - d if d <= i < n else n for i in range(n + 1)]))
            d *= 2
        return tuple(steps), expand([*range(n), self._payload_body])

    def _frames_eager(self, q: Tensor) -> Tensor:
        """Eager forward kinematics: 4x4 world poses, joint-major ``[(n + 1) B, 4, 4]`` (slot n:
        the identity). The local transforms of all joints in one ``baddbmm`` of
        (sin q, cos q[, q]); the prefix product root → tip as a Hillis-Steele scan,
        ⌈log2 n⌉ steps X_i ← X_{i−d} X_i of one gather and one ``bmm`` each."""
        qt = torch.nn.functional.pad(q.t(), (0, 0, 0, 1))  # [n + 1, B]
        feats = [torch.sin(qt), torch.cos(qt)]
        if not self._all_revolute:
            feats.append(qt)
        frames = torch.baddbmm(self._local_const, torch.stack(feats, -1), self._local_lin)
        frames = frames.view(-1, 4, 4)
        for earlier in self._gathers(q.shape[0])[0]:
            frames = torch.bmm(frames.index_select(0, earlier), frames)
        return frames

    def _motion_subspace(self, pose: Tensor) -> Tensor:
        """Joint motion subspaces S_i in world Plücker coordinates, ``[B, n, 6]`` (ω; v_O).

        Revolute: (a, p × a) with a the world axis through the joint origin p; prismatic (0, a).
        """
        return self._subspace(pose[..., 3], _mv(pose[..., :3], self._axis))

    def _subspace(self, pos: Tensor, axis: Tensor) -> Tensor:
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

    def _state_eager(self, q: Tensor, payload):
        """Eager (frames, S, inertias), joint-major, in about twenty kernels for any batch:
        the quantities of the compiled route's :meth:`_motion_subspace` and :meth:`_inertias`
        with the per-joint constants folded into small matrices (:meth:`_eager_constants`).
        Rows: the n bodies and the payload point (mass ``payload``, on its body). Each row's
        world pseudo-inertia T J Tᵀ and the world Plücker matrix T L Tᵀ of its joint axis come
        from three bmm; S is a selection of the latter (one bmm); the rows' J are summed into
        the bodies and the composite bodies Σ_{k≥i} (one mm) and lifted linearly to the 6x6
        spatial inertias (one mm)."""
        n, batch = self.dof, q.shape[0]
        r = n + 1
        frames = self._frames_eager(q)  # [r B, 4, 4]
        if payload is None:
            rows, congruent = frames, self._congruent[0]
        else:
            rows, congruent = frames.index_select(0, self._gathers(batch)[1]), self._congruent[1]
        left = torch.bmm(rows.view(r, 4 * batch, 4), congruent).view(-1, 4, 8)  # (T J | T L)
        rows_t = rows.transpose(1, 2)
        pseudo = torch.bmm(left[..., :4], rows_t).view(r, -1)  # T J Tᵀ, [r, B 16]
        line = torch.bmm(left[: n * batch, :, 4:], rows_t[: n * batch])  # T L Tᵀ
        s = torch.bmm(line.view(n, batch, 16), self._select)  # [n, B, 6]
        if payload is not None:  # the payload row's J is per unit mass
            if not isinstance(payload, Tensor):
                payload = self._mass.new_tensor(payload)
            scale = torch.addcmul(self._unit_rows, self._payload_row, payload.reshape(1, -1))
            pseudo = (pseudo.view(r, batch, 16) * scale.unsqueeze(-1)).view(r, -1)
        bodies = torch.mm(self._bodies, pseudo)  # [2n, B 16]: bodies, composite bodies
        spatial = torch.mm(bodies.view(-1, 16), self._lift).view(2, n, batch, 6, 6)
        return frames, s, _Spatial(spatial[0], spatial[1])

    # -- spatial algebra on the inertias (eager: _Spatial 6x6; compiled: (m, h, I_O)) --------
    @staticmethod
    def _apply_inertia(mass: Tensor, first: Tensor, inertia: Tensor, x: Tensor) -> Tensor:
        """Spatial inertia (m, h, I_O) times motion vectors x = (ω; v) ``[..., 6]``:
        (I_O ω + h × v; m v − h × ω). ``mass [...]``, ``first [..., 3]``, ``inertia [..., 3, 3]``
        broadcast against x's leading dimensions."""
        w, v = x[..., :3], x[..., 3:]
        c = _cross(first.unsqueeze(-2), torch.stack((v, w), dim=-2))  # h × v, h × ω
        lin = mass.unsqueeze(-1) * v - c[..., 1, :]
        return torch.cat((_mv(inertia, w) + c[..., 0, :], lin), dim=-1)

    def _apply(self, inert, x: Tensor) -> Tensor:
        """I_i x_i per body, ``x [..., 6]`` in the route's layout."""
        if isinstance(inert, _Spatial):  # eager: one bmm
            return torch.bmm(inert.body.view(-1, 6, 6), x.reshape(-1, 6, 1)).view(x.shape)
        return self._apply_inertia(*inert, x)

    def _apply_pair(self, inert, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """(I_i x_i, I_i y_i) per body in one pass."""
        if isinstance(inert, _Spatial):
            both = torch.bmm(inert.body.view(-1, 6, 6), torch.stack((x, y), -1).view(-1, 6, 2))
            both = both.view(*x.shape, 2)
            return both[..., 0], both[..., 1]
        mass, first, inertia = inert
        both = self._apply_inertia(
            mass.unsqueeze(-1), first.unsqueeze(-2), inertia.unsqueeze(-3), torch.stack((x, y), -2)
        )
        return both[..., 0, :], both[..., 1, :]

    def _composite(self, inert):
        """Iᶜ_i = Σ_{k≥i} I_k (the composite bodies)."""
        if isinstance(inert, _Spatial):
            return _Spatial(inert.composite, inert.composite)
        mass, first, inertia = inert
        batch = first.shape[0]
        packed = torch.cat(
            (mass.expand(batch, self.dof).unsqueeze(-1), first, inertia.flatten(-2)), dim=-1
        )
        packed = _rev_cumsum(packed, 1)  # composite (m, h, I_O), [B, n, 13]
        return packed[..., 0], packed[..., 1:4], packed[..., 4:].unflatten(-1, (3, 3))

    def _spatial(self, inert) -> Tensor:
        """The 6x6 spatial inertias: [[I_O, h×], [h×ᵀ, m 1]]."""
        if isinstance(inert, _Spatial):
            return inert.body
        mass, first, inertia = inert
        x, y, z = first.unbind(-1)
        zero = torch.zeros_like(x)
        skew = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), -1).unflatten(-1, (3, 3))
        mass = mass.expand(first.shape[:-1])[..., None, None] * self._eye3
        top = torch.cat((inertia, skew), dim=-1)
        return torch.cat((top, torch.cat((skew.transpose(-1, -2), mass), dim=-1)), dim=-2)

    def _first_moment(self, inert) -> Tensor:
        """h = Σ m c per body."""
        if isinstance(inert, _Spatial):
            rows, cols = self._moment_index
            return inert.body[..., rows, cols]
        return inert[1]

    def _cross_motion_product(self, v: Tensor, u: Tensor, inert) -> Tensor:
        """v ×ₘ u (eager: one mm of v ⊗ u with a constant table)."""
        return _bilinear_apply(v, u, self._cross_motion) if self._jm(inert) else _crm(v, u)

    def _cross_force_product(self, v: Tensor, f: Tensor, inert) -> Tensor:
        """v ×* f (eager: one mm of v ⊗ f with a constant table)."""
        return _bilinear_apply(v, f, self._cross_force) if self._jm(inert) else _crf(v, f)

    # -- the algorithms ----------------------------------------------------------------------
    def _rnea(self, s: Tensor, inert, qd, qdd, gravity: bool) -> Tensor:
        """RNEA (RBDA Table 5.1) in world coordinates for a serial chain: ``τ [B, n]``.

        v = cumsum(S q̇); a = cumsum(S q̈ + v ×ₘ S q̇) − a_g; f = I a + v ×* I v;
        τ_i = S_iᵀ Σ_{k≥i} f_k. ``qd=None``: the static case f = I (−a_g) = (h × −g; −m g).
        """
        if qd is None:
            if isinstance(inert, _Spatial):
                force = self._apply(inert, self._base_acc.expand_as(s))
            else:
                mass, first, _ = inert
                g = self._g.expand_as(first)
                force = torch.cat((-_cross(first, g), -mass.unsqueeze(-1) * g), dim=-1)
        else:
            vj = s * self._joint_major(qd, inert).unsqueeze(-1)
            vel = self._prefix(vj, inert)
            aj = self._cross_motion_product(vel, vj, inert)
            if qdd is not None:
                aj = aj + s * self._joint_major(qdd, inert).unsqueeze(-1)
            acc = self._prefix(aj, inert)
            if gravity:  # the base accelerates at −g (RBDA §5.3)
                acc = acc + self._base_acc
            inertial, momentum = self._apply_pair(inert, acc, vel)  # I a, I v in one pass
            force = inertial + self._cross_force_product(vel, momentum, inert)
        return self._project(s, force, inert)

    def _crba(self, s: Tensor, inert) -> Tensor:
        """CRBA (RBDA Table 6.2) in world coordinates for a serial chain: ``M [B, n, n]``.

        Iᶜ_i = Σ_{k≥i} I_k; M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (no transforms: one frame).
        """
        force = self._apply(self._composite(inert), s)  # Iᶜ_i S_i
        if self._jm(inert):
            x = torch.bmm(force.transpose(0, 1), s.permute(1, 2, 0))
        else:
            x = _mm(force, s.transpose(-1, -2))  # x[b, i, j] = (Iᶜ_i S_i) · S_j
        return torch.where(self._lower_mask, x, x.transpose(-1, -2))

    def _aba(self, s: Tensor, inert, qd: Tensor, rhs: Tensor) -> Tensor:
        """The articulated-body algorithm (RBDA Table 7.1) in world coordinates for a serial
        chain: q̈ ``[B, n]`` with S_iᵀ f_i = ``rhs`` (τ − F − u: everything but C q̇ + G).

        One frame, so no transforms: v_i = Σ_{k≤i} S_k q̇_k, c_i = v_i ×ₘ S_i q̇_i,
        p_i = v_i ×* I_i v_i (vectorised); then inward (i = n..1) U_i = Iᴬ_i S_i, D_i = S_iᵀ U_i,
        u_i = rhs_i − S_iᵀ pᴬ_i, Iᴬ_{i−1} += Iᴬ_i − U_i U_iᵀ / D_i,
        pᴬ_{i−1} += pᴬ_i + Iᵃ_i c_i + U_i u_i / D_i; and outward a'_i = a_{i−1} + c_i,
        q̈_i = (u_i − U_iᵀ a'_i) / D_i, a_i = a'_i + S_i q̈_i from a_0 = −a_g. O(n).
        """
        vj = s * self._joint_major(qd, inert).unsqueeze(-1)
        vel = self._prefix(vj, inert)
        bias_acc = self._cross_motion_product(vel, vj, inert)
        bias_force = self._cross_force_product(vel, self._apply(inert, vel), inert)
        n, dim = self.dof, self._joint_dim(inert)
        art = list(self._spatial(inert).unbind(dim))
        pa = list(bias_force.unbind(dim))
        axes, cs, tau = s.unbind(dim), bias_acc.unbind(dim), rhs.unbind(-1)
        u_vec: list[Tensor] = [axes[0]] * n
        u_sc: list[Tensor] = [tau[0]] * n
        inv_d: list[Tensor] = [tau[0]] * n
        for i in range(n - 1, -1, -1):
            ui = _mv(art[i], axes[i])
            inv_d[i] = 1.0 / _dot(axes[i], ui)
            u_sc[i] = tau[i] - _dot(axes[i], pa[i])
            u_vec[i] = ui
            if i > 0:
                scaled = ui * inv_d[i].unsqueeze(-1)
                ia = art[i] - scaled.unsqueeze(-1) * ui.unsqueeze(-2)
                art[i - 1] = art[i - 1] + ia
                pa[i - 1] = pa[i - 1] + pa[i] + _mv(ia, cs[i]) + scaled * u_sc[i].unsqueeze(-1)
        acc = self._base_acc
        out: list[Tensor] = []
        for i in range(n):
            acc = acc + cs[i]
            qdd = (u_sc[i] - _dot(u_vec[i], acc)) * inv_d[i]
            out.append(qdd)
            acc = acc + axes[i] * qdd.unsqueeze(-1)
        return torch.stack(out, dim=-1)

    def _state(self, q: Tensor, payload):
        if self._joint_major_route(q.shape[0]):
            return self._state_eager(q, payload)
        pose = self._kinematics(q)
        return pose, self._motion_subspace(pose), self._inertias(pose, payload)

    def _friction_flat(self, qd: Tensor) -> Tensor:
        viscous = self._viscous * qd
        return viscous + self._coulomb * torch.sign(qd) if self._has_coulomb else viscous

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
        """q̈ = M⁻¹ (τ − C q̇ − G − F − u), one kinematics pass: RNEA bias + CRBA + SPD solve,
        or the articulated-body algorithm (:attr:`algorithm`)."""
        extra = () if disturbance is None else (disturbance,)
        batch, (qf, qdf, tauf, *uf), payload = self._flat(q, qd, tau, *extra, payload=payload)
        _, s, inert = self._state(qf, payload)
        if self.algorithm == "aba":
            applied = net_torque(tauf, self._friction_flat(qdf) if friction else 0.0, *uf)
            qdd = self._aba(s, inert, qdf, applied)
        else:
            bias = self._rnea(s, inert, qdf, None, True)
            if friction:
                bias = bias + self._friction_flat(qdf)
            qdd = _solve_spd(self._crba(s, inert), net_torque(tauf, bias, *uf))
        return qdd.reshape(*batch, self.dof)

    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic ½ Σ vᵢᵀ Iᵢ vᵢ plus potential −Σ mᵢ gᵀ cᵢ: ``[...]``."""
        batch, (qf, qdf), payload = self._flat(q, qd, payload=payload)
        _, s, inert = self._state(qf, payload)
        vel = self._prefix(s * self._joint_major(qdf, inert).unsqueeze(-1), inert)
        dim = self._joint_dim(inert)
        kinetic = 0.5 * (vel * self._apply(inert, vel)).sum(-1).sum(dim)
        potential = -_dot(self._first_moment(inert).sum(dim), self._g)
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


__all__ = ["RigidBodyRobot", "load_robot"]
