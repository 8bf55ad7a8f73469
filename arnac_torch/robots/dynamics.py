"""Batched rigid-body dynamics of a serial chain, written once (SPEC §8).

The algorithms are Featherstone's (*Rigid Body Dynamics Algorithms*, 2008, "RBDA"), written
for a **serial** chain in the **root (world) frame** with spatial vectors about the root
origin (RBDA §2 Plücker coordinates): body i's parent is body i−1, so every recursion over the
tree is a prefix sum over joints, and everything but forward kinematics (and ABA's two sweeps)
is vectorised over the joints:

- forward kinematics: per joint a closed-form Rodrigues rotation
  R_i(q) = A_i + sin q_i B_i + cos q_i C_i (constants folded at load) composed root → tip;
- :meth:`Layout.rnea`, the recursive Newton-Euler algorithm (RBDA Table 5.1): v = cumsum(S q̇),
  a = cumsum(S q̈ + v ×ₘ S q̇) − a_g, f = I a + v ×* I v, τ_i = S_iᵀ Σ_{k≥i} f_k;
  with q̈ = 0 it is the bias C(q, q̇) q̇ + G(q);
- :meth:`Layout.crba`, the composite-rigid-body algorithm (RBDA Table 6.2): Iᶜ_i = Σ_{k≥i} I_k,
  M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (world frame: no transforms in the inner loop), and
  :func:`solve_spd`, the Cholesky solve of M q̈ = τ − bias (RBDA §6.2);
- :meth:`Layout.aba`, the O(n) articulated-body algorithm (RBDA Table 7.1) in the world frame.

The algorithms are methods of :class:`Layout` over a few layout primitives (prefix and suffix
sums over the joints, inertia products, cross products). :class:`BatchMajor` (``[B, n, ...]``)
implements them in one arithmetic for eager and compiled calls alike: broadcasting products,
index-mapped cross products, unrolled prefix sums and Cholesky, inertias as (m, h, I_O), which
inductor fuses into a few loops over the batch. The one other layout, for a single robot, is
``joint_major.JointMajor`` (its numbers are at its top). No Python loop runs over the batch; the
loops over joints are static (they unroll under ``torch.compile(fullgraph=True)``), with no
data-dependent control flow and no ``.item()``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .base import net_torque
from .model import RigidBodyModel


# -- tiny fixed-size linear algebra: broadcasting products whose size-3..6 reductions inductor
# unrolls and fuses with their neighbours (eagerly they are a few small kernels each)
def mv(mat: Tensor, vec: Tensor) -> Tensor:
    """``[..., k, l] @ [..., l] -> [..., k]`` (broadcasting)."""
    return (mat * vec.unsqueeze(-2)).sum(-1)


def mm(a: Tensor, b: Tensor) -> Tensor:
    """``[..., k, l] @ [..., l, m]`` (broadcasting)."""
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)


def cross(a: Tensor, b: Tensor) -> Tensor:
    """3-vector cross product over the last dimension (broadcasting)."""
    # a × b = a[1,2,0] b[2,0,1] − a[2,0,1] b[1,2,0]: pointwise index maps, one fused loop
    return a.roll(-1, -1) * b.roll(1, -1) - a.roll(1, -1) * b.roll(-1, -1)


def dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1)


def crm(v: Tensor, u: Tensor) -> Tensor:
    """Spatial motion cross product v ×ₘ u = (ω × u_ω, ω × u_v + v_v × u_ω) (RBDA eq. 2.31)."""
    w, lin = v[..., :3], v[..., 3:]
    u_w, u_lin = u[..., :3], u[..., 3:]
    c = cross(torch.stack((w, w, lin), dim=-2), torch.stack((u_w, u_lin, u_w), dim=-2))
    return torch.cat((c[..., 0, :], c[..., 1, :] + c[..., 2, :]), dim=-1)


def crf(v: Tensor, f: Tensor) -> Tensor:
    """Spatial force cross product v ×* f = (ω × n + v_v × f, ω × f) (RBDA eq. 2.32)."""
    w, lin = v[..., :3], v[..., 3:]
    f_n, f_f = f[..., :3], f[..., 3:]
    c = cross(torch.stack((w, lin, w), dim=-2), torch.stack((f_n, f_f, f_f), dim=-2))
    return torch.cat((c[..., 0, :] + c[..., 1, :], c[..., 2, :]), dim=-1)


def cumsum(x: Tensor, dim: int) -> Tensor:
    """Σ_{k ≤ i} x_k along ``dim`` (the outward pass of a serial chain)."""
    parts = list(x.unbind(dim))  # unrolled: fuses (cumsum is an extern call)
    for i in range(1, len(parts)):
        parts[i] = parts[i - 1] + parts[i]
    return torch.stack(parts, dim)


def rev_cumsum(x: Tensor, dim: int) -> Tensor:
    """Σ_{k ≥ i} x_k along ``dim`` (the inward / composite pass of a serial chain)."""
    parts = list(x.unbind(dim))
    for i in range(len(parts) - 2, -1, -1):
        parts[i] = parts[i + 1] + parts[i]
    return torch.stack(parts, dim)


def solve_spd(mat: Tensor, rhs: Tensor) -> Tensor:
    """Solve ``mat @ x = rhs`` for SPD ``mat [..., n, n]``, ``rhs [..., n]``: Cholesky.

    mat = L Lᵀ, then L y = rhs and Lᵀ x = y (LAPACK potrf/potrs' arithmetic), written entry
    by entry on ``[...]`` tensors, the one form for eager and compiled: compiled it fuses into
    one loop over the batch with the n×n factor in registers (a batched LAPACK call is an
    opaque per-matrix kernel, about 5x slower at n = 7). A non-SPD (diverged, NaN) sample gives
    NaN for that sample only (the square root of a negative pivot), never a raise.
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


def homogeneous(model: RigidBodyModel, pose: Tensor, offset: Tensor) -> Tensor:
    """[R | p] ``[B, 3, 4]`` composed with a fixed [R_o | p_o] ``[3, 4]``, as ``[B, 4, 4]``."""
    out = mm(pose[..., :3], offset) + torch.nn.functional.pad(pose[..., 3:], (3, 0))
    return torch.cat((out, model.homogeneous_row.expand(pose.shape[0], 1, 4)), dim=-2)


class Layout:
    """The algorithms over a layout's primitives; a subclass says how tensors are packed.

    ``state(q, payload)`` gives (S, inertias): the motion subspaces ``s`` in the layout
    (``[..., 6]`` per joint and robot) and the inertias in the layout's own form; every other
    primitive takes them as it gave them. Inputs and outputs of the algorithms are ``[B, n]``.
    """

    joint_dim: int  # the joints' dimension in the layout's tensors

    def __init__(self, model: RigidBodyModel) -> None:
        self.model = model

    # -- primitives (a subclass implements them) ---------------------------------------------
    def kinematics(self, q: Tensor) -> Tensor:
        """World pose [R | p] of every body, ``[B, n, 3, 4]``."""
        raise NotImplementedError

    def state(self, q: Tensor, payload):
        raise NotImplementedError

    def to_layout(self, x: Tensor) -> Tensor:
        """``[B, n]`` → the layout's per-joint scalars."""
        raise NotImplementedError

    def prefix(self, x: Tensor) -> Tensor:
        """Σ_{k ≤ i} x_k over the joints (the outward pass)."""
        raise NotImplementedError

    def suffix(self, x: Tensor) -> Tensor:
        """Σ_{k ≥ i} x_k over the joints (the inward pass)."""
        raise NotImplementedError

    def project(self, s: Tensor, force: Tensor) -> Tensor:
        """τ_i = S_iᵀ Σ_{k≥i} f_k as ``[B, n]``."""
        raise NotImplementedError

    def apply(self, inert, x: Tensor) -> Tensor:
        """I_i x_i per body."""
        raise NotImplementedError

    def apply_pair(self, inert, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """(I_i x_i, I_i y_i) per body in one pass."""
        raise NotImplementedError

    def composite(self, inert):
        """Iᶜ_i = Σ_{k≥i} I_k (the composite bodies), in the inertias' form."""
        raise NotImplementedError

    def spatial(self, inert) -> Tensor:
        """The 6x6 spatial inertias [[I_O, h×], [h×ᵀ, m 1]]."""
        raise NotImplementedError

    def first_moment(self, inert) -> Tensor:
        """h = Σ m c per body."""
        raise NotImplementedError

    def static_force(self, s: Tensor, inert) -> Tensor:
        """f_i = I_i (−a_g) = (h × −g; −m g): RNEA at rest."""
        raise NotImplementedError

    def cross_motion(self, v: Tensor, u: Tensor) -> Tensor:
        raise NotImplementedError

    def cross_force(self, v: Tensor, f: Tensor) -> Tensor:
        raise NotImplementedError

    def gram(self, force: Tensor, s: Tensor) -> Tensor:
        """x[b, i, j] = force_i · S_j, ``[B, n, n]``."""
        raise NotImplementedError

    def mv(self, mat: Tensor, vec: Tensor) -> Tensor:
        return mv(mat, vec)

    # -- the algorithms ----------------------------------------------------------------------
    def rnea(self, s: Tensor, inert, qd: Tensor | None, qdd: Tensor | None, gravity: bool):
        """RNEA (RBDA Table 5.1) in world coordinates for a serial chain: ``τ [B, n]``.

        v = cumsum(S q̇); a = cumsum(S q̈ + v ×ₘ S q̇) − a_g; f = I a + v ×* I v;
        τ_i = S_iᵀ Σ_{k≥i} f_k. ``qd=None``: the static case f = I (−a_g).
        """
        if qd is None:
            force = self.static_force(s, inert)
        else:
            vj = s * self.to_layout(qd).unsqueeze(-1)
            vel = self.prefix(vj)
            aj = self.cross_motion(vel, vj)
            if qdd is not None:
                aj = aj + s * self.to_layout(qdd).unsqueeze(-1)
            acc = self.prefix(aj)
            if gravity:  # the base accelerates at −g (RBDA §5.3)
                acc = acc + self.model.base_acc
            inertial, momentum = self.apply_pair(inert, acc, vel)  # I a, I v in one pass
            force = inertial + self.cross_force(vel, momentum)
        return self.project(s, force)

    def crba(self, s: Tensor, inert) -> Tensor:
        """CRBA (RBDA Table 6.2) in world coordinates for a serial chain: ``M [B, n, n]``.

        Iᶜ_i = Σ_{k≥i} I_k; M_ij = S_jᵀ Iᶜ_i S_i for j ≤ i (no transforms: one frame).
        """
        x = self.gram(self.apply(self.composite(inert), s), s)  # (Iᶜ_i S_i) · S_j
        return torch.where(self.model.lower_mask, x, x.transpose(-1, -2))

    def aba(self, s: Tensor, inert, qd: Tensor, rhs: Tensor) -> Tensor:
        """The articulated-body algorithm (RBDA Table 7.1) in world coordinates for a serial
        chain: q̈ ``[B, n]`` with S_iᵀ f_i = ``rhs`` (τ − F − u: everything but C q̇ + G).

        One frame, so no transforms: v_i = Σ_{k≤i} S_k q̇_k, c_i = v_i ×ₘ S_i q̇_i,
        p_i = v_i ×* I_i v_i (vectorised); then inward (i = n..1) U_i = Iᴬ_i S_i, D_i = S_iᵀ U_i,
        u_i = rhs_i − S_iᵀ pᴬ_i, Iᴬ_{i−1} += Iᴬ_i − U_i U_iᵀ / D_i,
        pᴬ_{i−1} += pᴬ_i + Iᵃ_i c_i + U_i u_i / D_i; and outward a'_i = a_{i−1} + c_i,
        q̈_i = (u_i − U_iᵀ a'_i) / D_i, a_i = a'_i + S_i q̈_i from a_0 = −a_g. O(n).
        """
        vj = s * self.to_layout(qd).unsqueeze(-1)
        vel = self.prefix(vj)
        bias_acc = self.cross_motion(vel, vj)
        bias_force = self.cross_force(vel, self.apply(inert, vel))
        n, dim = self.model.dof, self.joint_dim
        art = list(self.spatial(inert).unbind(dim))
        pa = list(bias_force.unbind(dim))
        axes, cs, tau = s.unbind(dim), bias_acc.unbind(dim), rhs.unbind(-1)
        u_vec: list[Tensor] = [axes[0]] * n
        u_sc: list[Tensor] = [tau[0]] * n
        inv_d: list[Tensor] = [tau[0]] * n
        for i in range(n - 1, -1, -1):
            ui = self.mv(art[i], axes[i])
            inv_d[i] = 1.0 / dot(axes[i], ui)
            u_sc[i] = tau[i] - dot(axes[i], pa[i])
            u_vec[i] = ui
            if i > 0:
                scaled = ui * inv_d[i].unsqueeze(-1)
                ia = art[i] - scaled.unsqueeze(-1) * ui.unsqueeze(-2)
                art[i - 1] = art[i - 1] + ia
                pa[i - 1] = pa[i - 1] + pa[i] + self.mv(ia, cs[i]) + scaled * u_sc[i].unsqueeze(-1)
        acc = self.model.base_acc
        out: list[Tensor] = []
        for i in range(n):
            acc = acc + cs[i]
            qdd = (u_sc[i] - dot(u_vec[i], acc)) * inv_d[i]
            out.append(qdd)
            acc = acc + axes[i] * qdd.unsqueeze(-1)
        return torch.stack(out, dim=-1)

    def forward_dynamics(
        self,
        s: Tensor,
        inert,
        qd: Tensor,
        tau: Tensor,
        algorithm: str,
        friction: Tensor | None = None,
        disturbance: Tensor | None = None,
    ) -> Tensor:
        """q̈ = M⁻¹ (τ − C q̇ − G − F − u): ``"crba"`` (RNEA bias, CRBA, :meth:`solve`) or
        ``"aba"``; ``friction`` F(q̇) and ``disturbance`` u ``[B, n]`` where present."""
        if algorithm == "aba":
            return self.aba(
                s, inert, qd, net_torque(tau, 0.0 if friction is None else friction, disturbance)
            )
        bias = self.rnea(s, inert, qd, None, True)
        if friction is not None:
            bias = bias + friction
        return self.solve(self.crba(s, inert), net_torque(tau, bias, disturbance))

    def solve(self, mat: Tensor, rhs: Tensor) -> Tensor:
        """``mat⁻¹ rhs`` for the SPD mass matrices: the layout's one Cholesky form."""
        return solve_spd(mat, rhs)

    def energy(self, s: Tensor, inert, qd: Tensor) -> Tensor:
        """Kinetic ½ Σ vᵢᵀ Iᵢ vᵢ plus potential −Σ mᵢ gᵀ cᵢ: ``[B]``."""
        vel = self.prefix(s * self.to_layout(qd).unsqueeze(-1))
        kinetic = 0.5 * (vel * self.apply(inert, vel)).sum(-1).sum(self.joint_dim)
        return kinetic - dot(self.first_moment(inert).sum(self.joint_dim), self.model.g)


class BatchMajor(Layout):
    """``[B, n, ...]`` tensors, inertias as (m ``[n]`` or ``[B, n]``, h ``[B, n, 3]``,
    I_O ``[B, n, 3, 3]``): the one arithmetic of batches, eager and compiled."""

    joint_dim = 1

    def kinematics(self, q: Tensor) -> Tensor:
        """Joint i's local transform is R_tree R_joint(q) = A + sin q B + cos q C, p = p_tree
        (+ q d, prismatic); the world poses are its prefix products root → tip, composed 3x4
        by 3x4 (it fuses, and does the fewest flops)."""
        model = self.model
        a, b, c = model.rodrigues.unbind(0)
        # sin/cos once per joint (stacked: materialised, not recomputed per matrix entry)
        trig = torch.stack((torch.sin(q), torch.cos(q)), dim=-1)[..., None, None, :]
        rot_local = a + trig[..., 0] * b + trig[..., 1] * c
        pos_local = model.p_tree
        if not model.all_revolute:
            pos_local = pos_local + q.unsqueeze(-1) * model.d
        pos_local = pos_local.expand(q.shape[0], model.dof, 3).unsqueeze(-1)
        local = torch.cat((rot_local, pos_local), dim=-1)  # [B, n, 3, 4]
        frames: list[Tensor] = [local[:, 0]]
        for i in range(1, model.dof):
            prev = frames[-1]  # [R | p] of body i-1; body i = [R R_i | R p_i + p]
            pose = mm(prev[..., :3], local[:, i])
            frames.append(pose + torch.nn.functional.pad(prev[..., 3:], (3, 0)))
        return torch.stack(frames, dim=1)

    def state(self, q: Tensor, payload, links: tuple[Tensor, Tensor, Tensor] | None = None):
        """(S, inertias); ``links``: each robot's own (mass ``[B, n]``, com ``[B, n, 3]``,
        inertia_com ``[B, n, 3, 3]``) in place of the model's (a batch of arms whose links
        differ: the draws of a model error)."""
        pose = self.kinematics(q)
        return self.motion_subspace(pose), self.inertias(pose, payload, links)

    def motion_subspace(self, pose: Tensor) -> Tensor:
        """Joint motion subspaces S_i in world Plücker coordinates, ``[B, n, 6]`` (ω; v_O).

        Revolute: (a, p × a) with a the world axis through the joint origin p; prismatic (0, a).
        """
        model = self.model
        pos, axis = pose[..., 3], mv(pose[..., :3], model.axis)
        if model.all_revolute:
            return torch.cat((axis, cross(pos, axis)), dim=-1)
        rev = model.revolute.unsqueeze(-1)
        return torch.cat((axis * rev, cross(pos, axis) * rev + axis * (1.0 - rev)), dim=-1)

    def inertias(self, pose: Tensor, payload: Tensor | float | None, links=None):
        """Body spatial inertias about the world origin (RBDA §2.13) as (m, h, I_O), a payload
        being a point mass at the payload link's origin; ``links`` as in :meth:`state`."""
        model = self.model
        mass, com_body, inertia_com = links or (model.mass, model.com, model.inertia_com)
        rot, pos = pose[..., :3], pose[..., 3]
        com = pos + mv(rot, com_body)
        inertia = mm(mm(rot, inertia_com), rot.transpose(-1, -2))
        inertia = inertia + mass[..., None, None] * self.steiner(com)
        first = mass[..., None] * com
        if payload is not None:
            k = model.payload_body
            x = pos[:, k] + mv(rot[:, k], model.payload_pos)  # [B, 3]
            xx = self.steiner(x)
            if isinstance(payload, Tensor):
                mp, mpx, mpxx = payload[:, None], payload[:, None] * x, payload[:, None, None] * xx
            else:
                mp, mpx, mpxx = payload, payload * x, payload * xx
            onehot = model.payload_onehot
            mass = mass + onehot * mp
            first = first + onehot[:, None] * mpx.unsqueeze(1)
            inertia = inertia + onehot[:, None, None] * mpxx.unsqueeze(1)
        return mass, first, inertia

    def steiner(self, c: Tensor) -> Tensor:
        """|c|² 1 − c cᵀ = −[c]×², the parallel-axis term per unit mass."""
        return dot(c, c)[..., None, None] * self.model.eye3 - c.unsqueeze(-1) * c.unsqueeze(-2)

    def to_layout(self, x: Tensor) -> Tensor:
        return x

    def prefix(self, x: Tensor) -> Tensor:
        return cumsum(x, 1)

    def suffix(self, x: Tensor) -> Tensor:
        return rev_cumsum(x, 1)

    def project(self, s: Tensor, force: Tensor) -> Tensor:
        return (s * self.suffix(force)).sum(-1)

    @staticmethod
    def _apply_inertia(mass: Tensor, first: Tensor, inertia: Tensor, x: Tensor) -> Tensor:
        """(m, h, I_O) times motion vectors x = (ω; v): (I_O ω + h × v; m v − h × ω)."""
        w, v = x[..., :3], x[..., 3:]
        c = cross(first.unsqueeze(-2), torch.stack((v, w), dim=-2))  # h × v, h × ω
        lin = mass.unsqueeze(-1) * v - c[..., 1, :]
        return torch.cat((mv(inertia, w) + c[..., 0, :], lin), dim=-1)

    def apply(self, inert, x: Tensor) -> Tensor:
        return self._apply_inertia(*inert, x)

    def apply_pair(self, inert, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        mass, first, inertia = inert
        both = self._apply_inertia(
            mass.unsqueeze(-1), first.unsqueeze(-2), inertia.unsqueeze(-3), torch.stack((x, y), -2)
        )
        return both[..., 0, :], both[..., 1, :]

    def composite(self, inert):
        mass, first, inertia = inert
        batch = first.shape[0]
        packed = torch.cat(
            (mass.expand(batch, self.model.dof).unsqueeze(-1), first, inertia.flatten(-2)), dim=-1
        )
        packed = rev_cumsum(packed, 1)  # composite (m, h, I_O), [B, n, 13]
        return packed[..., 0], packed[..., 1:4], packed[..., 4:].unflatten(-1, (3, 3))

    def spatial(self, inert) -> Tensor:
        mass, first, inertia = inert
        x, y, z = first.unbind(-1)
        zero = torch.zeros_like(x)
        skew = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), -1).unflatten(-1, (3, 3))
        mass = mass.expand(first.shape[:-1])[..., None, None] * self.model.eye3
        top = torch.cat((inertia, skew), dim=-1)
        return torch.cat((top, torch.cat((skew.transpose(-1, -2), mass), dim=-1)), dim=-2)

    def first_moment(self, inert) -> Tensor:
        return inert[1]

    def static_force(self, s: Tensor, inert) -> Tensor:
        mass, first, _ = inert
        g = self.model.g.expand_as(first)
        return torch.cat((-cross(first, g), -mass.unsqueeze(-1) * g), dim=-1)

    def cross_motion(self, v: Tensor, u: Tensor) -> Tensor:
        return crm(v, u)

    def cross_force(self, v: Tensor, f: Tensor) -> Tensor:
        return crf(v, f)

    def gram(self, force: Tensor, s: Tensor) -> Tensor:
        return mm(force, s.transpose(-1, -2))


__all__ = ["BatchMajor", "Layout", "solve_spd"]
