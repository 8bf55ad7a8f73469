"""The joint-major layout ``[n, B, ...]`` of the same algorithms, for a single robot.

Why a second layout: one robot (B = 1) is bound by the number of kernels, not by flops, and
eagerly the batch-major arithmetic (:class:`~arnac_torch.robots.dynamics.BatchMajor`) is about
a hundred small kernels per call. Here the per-joint constants are folded into small matrices
applied by one ``bmm`` over all joints: the local transforms in one ``baddbmm``, the root → tip
composition as a log-depth scan, each body's world pseudo-inertia T J Tᵀ and joint-axis Plücker
matrix T L Tᵀ by congruence with its 4x4 pose (the 6x6 inertias and S then are linear maps of
them, one ``mm`` each), sums over joints as ``mm`` with 0/1 matrices, cross products as ``mm`` of
v ⊗ u with ±1 tables. The algorithms themselves (``Layout.rnea``, ``crba``, ``aba``) are not
restated: this class only packs their primitives differently.

The rule (``RigidBodyRobot``): a call of one robot (B = 1) takes this layout, any batch the
batch-major one, eager or compiled alike, so a given call does the same arithmetic either way.

Measured 2026-12-24 (Panda, forward_dynamics, eager, one thread, µs per call, 3 alternated
rounds in one process, load 1.9; docs/decisions/2026-12-24-one-statement-of-the-dynamics.md):
B = 1 joint-major 115-119 against batch-major 657-660, so dropping this class would cost the
single eager robot 5.7x (issue 32 item 5 allows 0.9x). The layouts agree to 7e-14 relative,
and both with Pinocchio (tests/test_robots.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .dynamics import Layout
from .model import RigidBodyModel, rodrigues_constants
from .urdf import ChainData


def _np_crm(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """v ×ₘ u (RBDA eq. 2.31), NumPy: the definition the constant table is built from."""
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


def _bilinear_apply(v: Tensor, u: Tensor, table: Tensor) -> Tensor:
    """(v ⊗ u) @ table, one ``mm``."""
    outer = v.unsqueeze(-1) * u.unsqueeze(-2)
    return torch.mm(outer.view(-1, 36), table).view(outer.shape[:-1])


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
    [[I_O, h×], [h×ᵀ, m 1]] with I_O = tr(Σ) 1 − Σ, h = J[:3, 3], m = J[3, 3]."""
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


class Inertias(NamedTuple):
    """6x6 spatial inertias about the world origin of the bodies and of the composite bodies
    Σ_{k≥i} (CRBA's), ``[n, B, 6, 6]`` each."""

    body: Tensor
    composite: Tensor


class JointMajor(Layout):
    """``[n, B, ...]`` tensors, inertias as :class:`Inertias`; the constants folded at load."""

    joint_dim = 0

    def __init__(self, model: RigidBodyModel, chain: ChainData) -> None:
        super().__init__(model)
        n, r = model.dof, model.dof + 1  # r rows: the n bodies and the payload point
        dtype, device = model.mass.dtype, model.mass.device
        a_const, b_const, c_const, d_const = rodrigues_constants(chain)
        feats = 2 if model.all_revolute else 3
        # local transform of joint i (4x4, row-major) = (sin q, cos q[, q]) @ lin_i + const_i;
        # slot n: the identity (the scan's padding, the payload's row)
        lin = np.zeros((r, feats, 4, 4))
        lin[:n, 0, :3, :3], lin[:n, 1, :3, :3] = b_const, c_const
        if feats == 3:
            lin[:n, 2, :3, 3] = d_const
        const = np.zeros((r, 4, 4))
        const[:n, :3, :3], const[:n, :3, 3], const[:, 3, 3] = a_const, chain.tree_translations, 1.0
        const[n, :3, :3] = np.eye(3)
        # per row (the n bodies, then the payload point on its body): the pseudo-inertia J (the
        # payload's per unit mass) and the Plücker matrix L_i = e4 (axis, 1)ᵀ − (axis, 1) e4ᵀ of
        # joint i's axis line; in the world T J Tᵀ and T L Tᵀ (T the row's 4x4 pose), whose
        # entries give the 6x6 inertia (a linear lift) and S_i = (direction, moment) (a
        # selection). The last row, without a payload, is the scan's identity with J = 0.
        k = model.payload_body
        congruent = np.zeros((2, r, 4, 8))
        for i in range(n):
            congruent[:, i, :, :4] = _pseudo_inertia(
                chain.mass[i], chain.com[i], chain.inertia_com[i]
            )
            line = np.zeros((4, 4))
            line[3, :3], line[:3, 3] = chain.axes[i], -chain.axes[i]
            congruent[:, i, :, 4:] = line
        congruent[1, n, :, :4] = _pseudo_inertia(
            1.0, model.payload_pos.cpu().numpy(), np.zeros((3, 3))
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
            return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=device)

        self._local_lin = t(lin.reshape(r, feats, 16))
        self._local_const = t(const.reshape(r, 1, 16))
        self._congruent = t(congruent)  # [without, with payload][r, 4, 8]: (J | L) per row
        self._select = t(select.reshape(n, 16, 6))
        self._bodies = t(np.concatenate([fold, upper @ fold]))
        self._lift = t(_pseudo_lift())
        self._payload_row = t(np.eye(r)[n][:, None])  # [r, 1]
        self._unit_rows = t((1.0 - np.eye(r)[n])[:, None])
        self._upper = t(upper)
        self._cross_motion = t(_bilinear(_np_crm))  # [36, 6]: (v ⊗ u) -> v ×ₘ u
        self._cross_force = t(_bilinear(_np_crf))  # [36, 6]: (v ⊗ f) -> v ×* f
        self._moment_index = ((2, 0, 1), (4, 5, 3))  # h from the 6x6 (its h× block)
        self._indices: dict[int, tuple] = {1: self._new_gathers(1)}  # per batch size

    def _gathers(self, batch: int) -> tuple:
        """Index tensors for ``batch`` (cached): per scan step d, each slot's earlier slot
        (i − d for i ≥ d, else the identity slot n); and the rows (the bodies, then the
        payload's body). Entries are slot · B + b (joint-major)."""
        found = self._indices.get(batch)
        if found is None:
            with torch.inference_mode(False):  # normal tensors: autograd may save them later
                found = self._new_gathers(batch)
            self._indices[batch] = found
        return found

    def _new_gathers(self, batch: int) -> tuple:
        n, device = self.model.dof, self.model.mass.device
        lanes = torch.arange(batch, device=device)

        def expand(slots) -> Tensor:
            slots = torch.as_tensor(slots, device=device)
            return (slots[:, None] * batch + lanes).reshape(-1)

        steps, d = [], 1
        while d < n:
            steps.append(expand([i - d if d <= i < n else n for i in range(n + 1)]))
            d *= 2
        return tuple(steps), expand([*range(n), self.model.payload_body])

    def _frames(self, q: Tensor) -> Tensor:
        """4x4 world poses, ``[(n + 1) B, 4, 4]`` (slot n: the identity). The local transforms
        of all joints in one ``baddbmm`` of (sin q, cos q[, q]); the prefix product root → tip
        as a Hillis-Steele scan, ⌈log2 n⌉ steps X_i ← X_{i−d} X_i of one gather and one
        ``bmm`` each."""
        qt = torch.nn.functional.pad(q.t(), (0, 0, 0, 1))  # [n + 1, B]
        feats = [torch.sin(qt), torch.cos(qt)]
        if not self.model.all_revolute:
            feats.append(qt)
        frames = torch.baddbmm(self._local_const, torch.stack(feats, -1), self._local_lin)
        frames = frames.view(-1, 4, 4)
        for earlier in self._gathers(q.shape[0])[0]:
            frames = torch.bmm(frames.index_select(0, earlier), frames)
        return frames

    def kinematics(self, q: Tensor) -> Tensor:
        n, batch = self.model.dof, q.shape[0]
        frames = self._frames(q)[: n * batch]
        return frames.view(n, batch, 4, 4).transpose(0, 1)[..., :3, :]

    def state(self, q: Tensor, payload):
        """(S ``[n, B, 6]``, :class:`Inertias`) in about twenty kernels: each row's world
        pseudo-inertia T J Tᵀ and Plücker matrix T L Tᵀ from three bmm; S a selection of the
        latter (one bmm); the rows' J summed into the bodies and the composite bodies (one mm)
        and lifted linearly to the 6x6 spatial inertias (one mm)."""
        n, batch = self.model.dof, q.shape[0]
        r = n + 1
        frames = self._frames(q)  # [r B, 4, 4]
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
                payload = self.model.mass.new_tensor(payload)
            scale = torch.addcmul(self._unit_rows, self._payload_row, payload.reshape(1, -1))
            pseudo = (pseudo.view(r, batch, 16) * scale.unsqueeze(-1)).view(r, -1)
        bodies = torch.mm(self._bodies, pseudo)  # [2n, B 16]: bodies, composite bodies
        spatial = torch.mm(bodies.view(-1, 16), self._lift).view(2, n, batch, 6, 6)
        return s, Inertias(spatial[0], spatial[1])

    def to_layout(self, x: Tensor) -> Tensor:
        return x.t()

    def prefix(self, x: Tensor) -> Tensor:
        return x.cumsum(0)

    def suffix(self, x: Tensor) -> Tensor:
        return torch.mm(self._upper, x.reshape(self.model.dof, -1)).view(x.shape)  # one mm

    def project(self, s: Tensor, force: Tensor) -> Tensor:
        return (s * self.suffix(force)).sum(-1).t()

    def apply(self, inert: Inertias, x: Tensor) -> Tensor:
        return torch.bmm(inert.body.view(-1, 6, 6), x.reshape(-1, 6, 1)).view(x.shape)

    def apply_pair(self, inert: Inertias, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        both = torch.bmm(inert.body.view(-1, 6, 6), torch.stack((x, y), -1).view(-1, 6, 2))
        both = both.view(*x.shape, 2)
        return both[..., 0], both[..., 1]

    def composite(self, inert: Inertias) -> Inertias:
        return Inertias(inert.composite, inert.composite)

    def spatial(self, inert: Inertias) -> Tensor:
        return inert.body

    def first_moment(self, inert: Inertias) -> Tensor:
        rows, cols = self._moment_index
        return inert.body[..., rows, cols]

    def static_force(self, s: Tensor, inert: Inertias) -> Tensor:
        return self.apply(inert, self.model.base_acc.expand_as(s))

    def cross_motion(self, v: Tensor, u: Tensor) -> Tensor:
        return _bilinear_apply(v, u, self._cross_motion)

    def cross_force(self, v: Tensor, f: Tensor) -> Tensor:
        return _bilinear_apply(v, f, self._cross_force)

    def gram(self, force: Tensor, s: Tensor) -> Tensor:
        return torch.bmm(force.transpose(0, 1), s.permute(1, 2, 0))

    def mv(self, mat: Tensor, vec: Tensor) -> Tensor:
        return (mat @ vec.unsqueeze(-1)).squeeze(-1)

    def solve(self, mat: Tensor, rhs: Tensor) -> Tensor:
        """LAPACK's Cholesky (two kernels; the unrolled form is ~200 at B = 1), eager and
        compiled alike. cholesky_ex: a non-SPD (NaN) sample gives NaN for itself, no raise."""
        chol, info = torch.linalg.cholesky_ex(mat)
        out = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
        return torch.where((info == 0).unsqueeze(-1), out, torch.nan)


__all__ = ["Inertias", "JointMajor"]
