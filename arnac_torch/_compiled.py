"""Fast path of :func:`arnac_torch.simulation.simulate`: chunks of control steps, compiled.

The eager rollout spends its time in ~300 tiny tensor ops per step. Here the same closed loop
(controller, zero-order hold, plant integrator, divergence mask) is rewritten as a *pure
function of tensors* in structure-of-arrays form: every per-robot quantity is a ``[B]`` tensor
(or ``[r, B]`` for the network), so that the batch is the innermost, contiguous dimension and
``torch.compile`` (inductor) fuses a whole chunk of ``K`` steps into a few loops over the batch.

* No ``nn.Module`` crosses the compiled boundary: gains, arm constants, ``dt`` … are Python
  floats baked into the graph (one compiled function per configuration, cached in
  :data:`_CACHE`), tensors carry only the state and the precomputed time series.
* The batch dimension is marked dynamic, so another batch size does not recompile (B = 1 gets
  its own specialised graph: PyTorch always specialises size-1 dimensions).
* The maths mirrors :mod:`arnac_torch.dynamics` / :mod:`arnac_torch.controllers` operation by
  operation, so the fast path matches the eager path to rounding (``tests/test_fast_path.py``).
* Steps that do not fill a chunk, and the final measurement sample, run the *same* function
  eagerly.

Inductor's on-disk FX-graph/kernel caches are on by default, so a second process with the same
configuration compiles in a fraction of the cold time.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import types
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from .controllers import PD, AdaptiveRBF, ComputedTorque

#: Steps per compiled call (a chunk is unrolled in the graph: compile time grows with it).
DEFAULT_CHUNK = 16


@dataclass(frozen=True)
class Plan:
    """Everything static about a rollout: the key of a compiled chunk function."""

    kind: str  # "ctc" | "pd" | "nnbc"
    consts: tuple  # controller gains / nominal model as floats
    arm: tuple  # (m1, l1, l2, g, viscous1, viscous2, coulomb1, coulomb2)
    friction: bool
    integrator: str
    dt: float
    limit: float
    record: bool
    chunk: int
    hidden: int = 0
    inputs: int = 0


def supported(controller) -> bool:
    return type(controller) in (PD, ComputedTorque, AdaptiveRBF)


def _floats(t: Tensor) -> tuple[float, ...]:
    return tuple(float(v) for v in t.detach().cpu().reshape(-1).tolist())


def make_plan(controller, arm, scenario, integrator, dt, limit, record, chunk) -> Plan:
    arm_c = (arm.m1, arm.l1, arm.l2, arm.g, *map(float, arm.viscous), *map(float, arm.coulomb))
    common = dict(
        arm=arm_c,
        friction=bool(scenario.friction),
        integrator=integrator,
        dt=float(dt),
        limit=float(limit),
        record=bool(record),
        chunk=int(chunk),
    )
    if type(controller) is PD:
        return Plan("pd", _floats(controller.kp) + _floats(controller.kd), **common)
    if type(controller) is ComputedTorque:
        m = controller.model
        return Plan(
            "ctc",
            _floats(controller.kc) + _floats(controller.kt) + (m.m1, m.m2, m.l1, m.l2, m.g),
            **common,
        )
    if type(controller) is AdaptiveRBF:
        consts = _floats(controller.lam) + _floats(controller.k)
        consts += (controller.adaptation_rate, controller.robust_gain)
        rbf = controller.rbf
        return Plan("nnbc", consts, hidden=rbf.hidden, inputs=rbf.inputs, **common)
    raise TypeError(f"no fast path for controller {type(controller).__name__}")


# -- the maths, structure of arrays -------------------------------------------------------------
def _accel(arm, friction, q1, q2, qd1, qd2, tau1, tau2, m2, u1, u2):
    """TwoLinkArm.forward_dynamics, one column per joint (same operation order)."""
    m1, l1, l2, g, v1, v2, c1, c2 = arm
    cos2 = torch.cos(q2)
    a = m2 * l2**2
    b = m2 * l1 * l2 * cos2
    m11 = (m1 + m2) * l1**2 + a + 2 * b
    m12 = a + b
    m22 = a
    h = m2 * l1 * l2 * torch.sin(q2)
    gr2 = m2 * g * l2 * torch.cos(q1 + q2)
    gr1 = (m1 + m2) * g * l1 * torch.cos(q1) + gr2
    b1 = -h * qd2 * (2 * qd1 + qd2) + gr1
    b2 = h * qd1 * qd1 + gr2
    if friction:
        b1 = b1 + (v1 * qd1 + c1 * torch.sign(qd1))
        b2 = b2 + (v2 * qd2 + c2 * torch.sign(qd2))
    r1 = tau1 - b1 - u1
    r2 = tau2 - b2 - u2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def _integrate(plan, q1, q2, qd1, qd2, tau1, tau2, m2, u):
    arm, fr, dt = plan.arm, plan.friction, plan.dt
    if plan.integrator == "euler":
        a1, a2 = _accel(arm, fr, q1, q2, qd1, qd2, tau1, tau2, m2, u[0, 0], u[0, 1])
        n1, n2 = qd1 + dt * a1, qd2 + dt * a2
        return q1 + dt * n1, q2 + dt * n2, n1, n2
    half = 0.5 * dt
    a11, a12 = _accel(arm, fr, q1, q2, qd1, qd2, tau1, tau2, m2, u[0, 0], u[0, 1])
    v21, v22 = qd1 + half * a11, qd2 + half * a12
    a21, a22 = _accel(
        arm, fr, q1 + half * qd1, q2 + half * qd2, v21, v22, tau1, tau2, m2, u[1, 0], u[1, 1]
    )
    v31, v32 = qd1 + half * a21, qd2 + half * a22
    a31, a32 = _accel(
        arm, fr, q1 + half * v21, q2 + half * v22, v31, v32, tau1, tau2, m2, u[1, 0], u[1, 1]
    )
    v41, v42 = qd1 + dt * a31, qd2 + dt * a32
    a41, a42 = _accel(
        arm, fr, q1 + dt * v31, q2 + dt * v32, v41, v42, tau1, tau2, m2, u[2, 0], u[2, 1]
    )
    sixth = dt / 6.0
    return (
        q1 + sixth * (qd1 + 2 * v21 + 2 * v31 + v41),
        q2 + sixth * (qd2 + 2 * v22 + 2 * v32 + v42),
        qd1 + sixth * (a11 + 2 * a21 + 2 * a31 + a41),
        qd2 + sixth * (a12 + 2 * a22 + 2 * a32 + a42),
    )


def _control(plan, q1, q2, qd1, qd2, ref, net, w1, w2):
    """τ (and ŷ and the next Ŵ for the adaptive law); ``ref [3, 2]``."""
    c = plan.consts
    e1, e2 = ref[0, 0] - q1, ref[0, 1] - q2
    ed1, ed2 = ref[1, 0] - qd1, ref[1, 1] - qd2
    if plan.kind == "pd":
        kp1, kp2, kd1, kd2 = c
        return kp1 * e1 + kd1 * ed1, kp2 * e2 + kd2 * ed2, None, None, w1, w2
    if plan.kind == "ctc":
        kc1, kc2, kt1, kt2, m1, m2, l1, l2, g = c
        v1 = ref[2, 0] + kt1 * ed1 + kc1 * e1
        v2 = ref[2, 1] + kt2 * ed2 + kc2 * e2
        cos2 = torch.cos(q2)
        a = m2 * l2**2
        b = m2 * l1 * l2 * cos2
        m11 = (m1 + m2) * l1**2 + a + 2 * b
        m12 = a + b
        h = m2 * l1 * l2 * torch.sin(q2)
        gr2 = m2 * g * l2 * torch.cos(q1 + q2)
        gr1 = (m1 + m2) * g * l1 * torch.cos(q1) + gr2
        tau1 = m11 * v1 + m12 * v2 + (-h * qd2 * (2 * qd1 + qd2) + gr1)
        tau2 = m12 * v1 + a * v2 + (h * qd1 * qd1 + gr2)
        return tau1, tau2, None, None, w1, w2
    lam1, lam2, k1, k2, rate, robust = c
    centres, den = net  # [r * p, B or 1] (row j * p + i is z_ji), [r, B or 1]
    d1, d2 = ed1 + lam1 * e1, ed2 + lam2 * e2
    theta = (e1, e2, ed1, ed2, ref[0, 0], ref[0, 1], ref[1, 0], ref[1, 1], ref[2, 0], ref[2, 1])
    p = plan.inputs
    phi = []
    for j in range(plan.hidden):
        sq = (theta[0] - centres[j * p]).square()
        for i in range(1, p):
            sq = sq + (theta[i] - centres[j * p + i]).square()
        phi.append(torch.exp(-sq / den[j]))
    y1, y2 = phi[0] * w1[0], phi[0] * w2[0]
    for j in range(1, plan.hidden):
        y1, y2 = y1 + phi[j] * w1[j], y2 + phi[j] * w2[j]
    tau1 = y1 + k1 * d1 + robust * torch.sign(d1)
    tau2 = y2 + k2 * d2 + robust * torch.sign(d2)
    gain = plan.dt * rate
    w1 = tuple(w + gain * f * d1 for w, f in zip(w1, phi, strict=True))
    w2 = tuple(w + gain * f * d2 for w, f in zip(w2, phi, strict=True))
    return tau1, tau2, y1, y2, w1, w2


def pack_series(
    reference: Tensor, tip_mass: Tensor, disturbance: Tensor, times: Tensor, final: bool = False
):
    """The per-step time series as one ``[steps, 14]`` tensor: q_d, q̇_d, q̈_d (6), m2, u (6),
    t_k. With ``final`` one more row holds the reference of the last sample (the rest zero)."""
    steps = disturbance.shape[0]
    series = torch.cat(
        (
            reference[:steps].reshape(steps, 6),
            tip_mass[:steps, None],
            disturbance.reshape(steps, 6),
            times[:steps, None],
        ),
        -1,
    )
    if final:
        last = torch.zeros(1, 14, dtype=series.dtype, device=series.device)
        last[0, :6] = reference[steps].reshape(6)
        series = torch.cat((series, last))
    return series.contiguous()


def run_chunk(plan: Plan, carry, net, series):
    """``len(series)`` closed-loop steps; ``carry = (q1, q2, qd1, qd2, w1, w2, alive, div, s1,
    s2)`` (``w1``/``w2``: tuples of r ``[B]`` tensors), ``series [K, 14]`` from
    :func:`pack_series`. Returns the new carry and, when recording, ``[K, B]`` stacks of
    q1, q2, qd1, qd2, τ1, τ2 (and ŷ1, ŷ2).
    """
    q1, q2, qd1, qd2, w1, w2, alive, div, s1, s2 = carry
    rec = []
    dt, limit = plan.dt, plan.limit
    for k in range(series.shape[0]):
        row = series[k]
        ref, m2, u, t_k = row[0:6].view(3, 2), row[6], row[7:13].view(3, 2), row[13]
        tau1, tau2, y1, y2, w1n, w2n = _control(plan, q1, q2, qd1, qd2, ref, net, w1, w2)
        if plan.record:
            rec.append((q1, q2, qd1, qd2, tau1, tau2) + (() if y1 is None else (y1, y2)))
        e1, e2 = ref[0, 0] - q1, ref[0, 1] - q2
        s1, s2 = s1 + e1 * e1, s2 + e2 * e2
        q1, q2, qd1, qd2 = _integrate(plan, q1, q2, qd1, qd2, tau1, tau2, m2, u)
        inside = (
            (q1.abs() <= limit) & (q2.abs() <= limit) & (qd1.abs() <= limit) & (qd2.abs() <= limit)
        )
        div = torch.where(alive & ~inside, t_k + dt, div)
        alive = alive & inside
        q1, q2 = torch.where(alive, q1, 0.0), torch.where(alive, q2, 0.0)
        qd1, qd2 = torch.where(alive, qd1, 0.0), torch.where(alive, qd2, 0.0)
        if plan.kind == "nnbc":
            w1 = tuple(torch.where(alive, w, 0.0) for w in w1n)
            w2 = tuple(torch.where(alive, w, 0.0) for w in w2n)
    carry = (q1, q2, qd1, qd2, w1, w2, alive, div, s1, s2)
    if not plan.record:
        return carry, ()
    return carry, tuple(torch.stack(col) for col in zip(*rec, strict=True))


def measure(plan: Plan, carry, net, ref):
    """The final sample (measure, do not integrate): (τ1, τ2, ŷ1, ŷ2, squared-error carry)."""
    q1, q2, qd1, qd2, w1, w2, alive, div, s1, s2 = carry
    tau1, tau2, y1, y2, _, _ = _control(plan, q1, q2, qd1, qd2, ref, net, w1, w2)
    e1, e2 = ref[0, 0] - q1, ref[0, 1] - q2
    carry = (q1, q2, qd1, qd2, w1, w2, alive, div, s1 + e1 * e1, s2 + e2 * e2)
    return tau1, tau2, y1, y2, carry


# -- compiled functions, one per plan -----------------------------------------------------------
_CACHE: dict[tuple, object] = {}


def compiled_chunk(plan: Plan, device_type: str, dtype: torch.dtype):
    """The compiled ``run_chunk`` for ``plan`` (built on first use, then cached)."""
    key = (plan, device_type, dtype)
    fn = _CACHE.get(key)
    if fn is None:

        def chunk_fn(carry, net, series):
            return run_chunk(plan, carry, net, series)

        # Dynamo caches per code object; a fresh code object per plan keeps the plans apart
        # (otherwise they share one cache and its recompile limit).
        code = chunk_fn.__code__.replace(co_name=f"chunk_{len(_CACHE)}")
        chunk_fn = types.FunctionType(
            code, chunk_fn.__globals__, code.co_name, None, chunk_fn.__closure__
        )
        fn = torch.compile(chunk_fn, fullgraph=True, dynamic=None, options=OPTIONS)
        _CACHE[key] = fn
    return fn


def is_compiled(plan: Plan, device_type: str, dtype: torch.dtype) -> bool:
    return (plan, device_type, dtype) in _CACHE


def mark_batch_dynamic(tensors, batch: int) -> None:
    """Mark the trailing batch dimension dynamic (size 1 is always specialised)."""
    if batch < 2:
        return
    for x in torch.utils._pytree.tree_leaves(tensors):
        if x.shape[-1] == batch:
            torch._dynamo.maybe_mark_dynamic(x, x.dim() - 1)


def initial_carry(controller, q, qd, alive, div, sq, batch, dtype, device):
    """Eager layout -> structure of arrays; also the network constants ``net``."""
    q1, q2 = q[:, 0].contiguous(), q[:, 1].contiguous()
    qd1, qd2 = qd[:, 0].contiguous(), qd[:, 1].contiguous()
    empty = torch.zeros(0, dtype=dtype, device=device)
    w1 = w2 = ()
    net = (empty, empty)
    if type(controller) is AdaptiveRBF:
        (weights,) = controller.init_state(batch, dtype, device)
        weights = weights.detach()
        w1 = tuple(weights[:, j, 0].contiguous() for j in range(weights.shape[1]))  # r x [B]
        w2 = tuple(weights[:, j, 1].contiguous() for j in range(weights.shape[1]))
        rbf = controller.rbf
        centres = rbf.centres.detach()
        width = rbf.widths.detach().abs().clamp_min(rbf.width_floor)
        if centres.dim() == 3:  # population [B, r, p] -> [r * p, B]
            centres_t = centres.permute(1, 2, 0).reshape(-1, batch).contiguous()
            den = (2 * width * width).T.contiguous()
        else:  # shared [r, p] -> [r * p, 1]
            centres_t = centres.reshape(-1, 1).contiguous()
            den = (2 * width * width).unsqueeze(-1).contiguous()
        net = (centres_t, den)
    return (q1, q2, qd1, qd2, w1, w2, alive, div, sq[:, 0].clone(), sq[:, 1].clone()), net


def steps_for_auto(batch: int) -> int:
    """Fewest steps for which ``compile="auto"`` compiles a configuration not yet compiled."""
    return max(500, math.ceil(AUTO_MIN_MOLECULE_STEPS / batch))


#: ``compile="auto"`` compiles a new configuration only for jobs of at least this many
#: molecule-steps (and at least 500 steps); an already compiled configuration is reused for any
#: job of at least one chunk.
AUTO_MIN_MOLECULE_STEPS = 50_000


# -- native CPU kernel --------------------------------------------------------------------------
#: C source of the CPU fast path: one robot per (OpenMP) iteration, the whole horizon in one call.
#: Compiled once per machine with the system C compiler (``$CC``, default ``cc``; inductor needs
#: one too) into ``$ARNAC_TORCH_CACHE`` (default ``~/.cache/arnac_torch``), keyed by a hash of
#: this source and the flags, and loaded with ctypes. No ``-ffast-math``, no FMA contraction:
#: the operation order mirrors the eager code, so results agree to rounding.
NATIVE_SOURCE = r"""/* arnac_torch native closed loop: one robot per iteration, whole horizon. */
#include <math.h>
#include <stdint.h>

#ifdef ARNAC_FLOAT
typedef float real;
#define EXP expf
#define SIN sinf
#define COS cosf
#define FABS fabsf
#define NAME arnac_rollout_f32
#else
typedef double real;
#define EXP exp
#define SIN sin
#define COS cos
#define FABS fabs
#define NAME arnac_rollout_f64
#endif

static inline real sgn(real x) { return x > 0 ? (real)1 : (x < 0 ? (real)-1 : x); }

/* arm: m1, l1, l2, g, v1, v2, c1, c2, l1^2, l2^2 */
static inline void accel(const real *arm, int friction, real q1, real q2, real qd1, real qd2,
                         real tau1, real tau2, real m2, real u1, real u2, real *a1, real *a2) {
    const real m1 = arm[0], l1 = arm[1], l2 = arm[2], g = arm[3];
    real c2 = COS(q2);
    real a = m2 * arm[9];
    real b = m2 * l1 * l2 * c2;
    real m11 = (m1 + m2) * arm[8] + a + 2 * b;
    real m12 = a + b;
    real m22 = a;
    real h = m2 * l1 * l2 * SIN(q2);
    real g2 = m2 * g * l2 * COS(q1 + q2);
    real g1 = (m1 + m2) * g * l1 * COS(q1) + g2;
    real b1 = -h * qd2 * (2 * qd1 + qd2) + g1;
    real b2 = h * qd1 * qd1 + g2;
    if (friction) {
        b1 = b1 + (arm[4] * qd1 + arm[6] * sgn(qd1));
        b2 = b2 + (arm[5] * qd2 + arm[7] * sgn(qd2));
    }
    real r1 = tau1 - b1 - u1, r2 = tau2 - b2 - u2;
    real det = m11 * m22 - m12 * m12;
    *a1 = (m22 * r1 - m12 * r2) / det;
    *a2 = (m11 * r2 - m12 * r1) / det;
}

/* kind 0 = pd (kp1 kp2 kd1 kd2), 1 = ctc (kc1 kc2 kt1 kt2 m1 m2 l1 l2 g l1^2 l2^2),
   2 = nnbc (lam1 lam2 k1 k2 rate robust). ref = (qd1 qd2 qdot1 qdot2 qddot1 qddot2). */
static inline void control(int kind, const real *c, const real *ref, real q1, real q2, real qd1,
                           real qd2, int64_t r, int64_t p, const real *z, const real *den,
                           real *w, real dt, int update, real *phi, real *tau, real *y) {
    real e1 = ref[0] - q1, e2 = ref[1] - q2;
    real ed1 = ref[2] - qd1, ed2 = ref[3] - qd2;
    if (kind == 0) {
        tau[0] = c[0] * e1 + c[2] * ed1;
        tau[1] = c[1] * e2 + c[3] * ed2;
        return;
    }
    if (kind == 1) {
        const real m1 = c[4], m2 = c[5], l1 = c[6], l2 = c[7], g = c[8];
        real v1 = ref[4] + c[2] * ed1 + c[0] * e1;
        real v2 = ref[5] + c[3] * ed2 + c[1] * e2;
        real cs2 = COS(q2);
        real a = m2 * c[10];
        real b = m2 * l1 * l2 * cs2;
        real m11 = (m1 + m2) * c[9] + a + 2 * b;
        real m12 = a + b;
        real h = m2 * l1 * l2 * SIN(q2);
        real g2 = m2 * g * l2 * COS(q1 + q2);
        real g1 = (m1 + m2) * g * l1 * COS(q1) + g2;
        tau[0] = (m11 * v1 + m12 * v2) + (-h * qd2 * (2 * qd1 + qd2) + g1);
        tau[1] = (m12 * v1 + a * v2) + (h * qd1 * qd1 + g2);
        return;
    }
    real d1 = ed1 + c[0] * e1, d2 = ed2 + c[1] * e2;
    real theta[64];
    theta[0] = e1; theta[1] = e2; theta[2] = ed1; theta[3] = ed2;
    for (int i = 0; i < 6; ++i) theta[4 + i] = ref[i];
    real y1 = 0, y2 = 0;
    for (int64_t j = 0; j < r; ++j) {
        const real *zj = z + j * p;
        real sq = 0;
        for (int64_t i = 0; i < p; ++i) {
            real diff = theta[i] - zj[i];
            sq += diff * diff;
        }
        phi[j] = EXP(-sq / den[j]);
        y1 += phi[j] * w[2 * j];
        y2 += phi[j] * w[2 * j + 1];
    }
    y[0] = y1; y[1] = y2;
    tau[0] = y1 + c[2] * d1 + c[5] * sgn(d1);
    tau[1] = y2 + c[3] * d2 + c[5] * sgn(d2);
    if (update) {
        real gain = dt * c[4];
        for (int64_t j = 0; j < r; ++j) {
            real gp = gain * phi[j];
            w[2 * j] = w[2 * j] + gp * d1;
            w[2 * j + 1] = w[2 * j + 1] + gp * d2;
        }
    }
}

/* Steps k0 <= k < k1 of every robot; with `final`, also the measurement sample k1 (= steps).
   series [S][14]: ref (6), m2, u (6: stage-major, joint-minor), t_k. Record arrays [B][S][2]. */
void NAME(int64_t B, int64_t S, int64_t k0, int64_t k1, int final, int kind, int integrator,
          int friction, const real *arm, const real *ctrl, const real *series, int64_t r,
          int64_t p, int64_t net_stride_z, int64_t net_stride_d, const real *centres,
          const real *dens, real *W, real *Q, real *QD, uint8_t *alive, real *div, real *sq,
          real *rec_q, real *rec_qd, real *rec_tau, real *rec_y, real dt, real limit,
          int threads) {
    const real half = (real)0.5 * dt, sixth = dt / (real)6.0;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
    for (int64_t b = 0; b < B; ++b) {
        real phi[256];
        real tau[2], y[2];
        real q1 = Q[2 * b], q2 = Q[2 * b + 1], qd1 = QD[2 * b], qd2 = QD[2 * b + 1];
        real s1 = sq[2 * b], s2 = sq[2 * b + 1];
        real dv = div[b];
        int ok = alive[b];
        const real *z = centres + b * net_stride_z, *den = dens + b * net_stride_d;
        real *w = W + b * 2 * r;
        int64_t kend = final ? k1 + 1 : k1;
        for (int64_t k = k0; k < kend; ++k) {
            const real *row = series + 14 * k;
            control(kind, ctrl, row, q1, q2, qd1, qd2, r, p, z, den, w, dt, k < k1, phi, tau, y);
            if (rec_q) {
                int64_t o = 2 * (b * S + k);
                rec_q[o] = q1; rec_q[o + 1] = q2;
                rec_qd[o] = qd1; rec_qd[o + 1] = qd2;
                rec_tau[o] = tau[0]; rec_tau[o + 1] = tau[1];
                if (rec_y) { rec_y[o] = y[0]; rec_y[o + 1] = y[1]; }
            }
            real e1 = row[0] - q1, e2 = row[1] - q2;
            s1 = s1 + e1 * e1;
            s2 = s2 + e2 * e2;
            if (k == k1) break; /* the final sample: measure, do not integrate */
            real m2 = row[6];
            const real *u = row + 7;
            if (integrator == 1) { /* semi-implicit Euler */
                real a1, a2;
                accel(arm, friction, q1, q2, qd1, qd2, tau[0], tau[1], m2, u[0], u[1], &a1, &a2);
                qd1 = qd1 + dt * a1; qd2 = qd2 + dt * a2;
                q1 = q1 + dt * qd1; q2 = q2 + dt * qd2;
            } else {
                real a11, a12, a21, a22, a31, a32, a41, a42;
                accel(arm, friction, q1, q2, qd1, qd2, tau[0], tau[1], m2, u[0], u[1], &a11,
                      &a12);
                real v21 = qd1 + half * a11, v22 = qd2 + half * a12;
                accel(arm, friction, q1 + half * qd1, q2 + half * qd2, v21, v22, tau[0], tau[1], m2,
                      u[2], u[3], &a21, &a22);
                real v31 = qd1 + half * a21, v32 = qd2 + half * a22;
                accel(arm, friction, q1 + half * v21, q2 + half * v22, v31, v32, tau[0], tau[1], m2,
                      u[2], u[3], &a31, &a32);
                real v41 = qd1 + dt * a31, v42 = qd2 + dt * a32;
                accel(arm, friction, q1 + dt * v31, q2 + dt * v32, v41, v42, tau[0], tau[1], m2,
                      u[4], u[5], &a41, &a42);
                real n1 = q1 + sixth * (qd1 + 2 * v21 + 2 * v31 + v41);
                real n2 = q2 + sixth * (qd2 + 2 * v22 + 2 * v32 + v42);
                qd1 = qd1 + sixth * (a11 + 2 * a21 + 2 * a31 + a41);
                qd2 = qd2 + sixth * (a12 + 2 * a22 + 2 * a32 + a42);
                q1 = n1; q2 = n2;
            }
            /* NaN fails every comparison: non-finite states count as outside the envelope. */
            int inside = FABS(q1) <= limit && FABS(q2) <= limit && FABS(qd1) <= limit &&
                         FABS(qd2) <= limit;
            if (ok && !inside) dv = row[13] + dt;
            ok = ok && inside;
            if (!ok) {
                q1 = q2 = qd1 = qd2 = 0;
                for (int64_t j = 0; j < 2 * r; ++j) w[j] = 0;
            }
        }
        Q[2 * b] = q1; Q[2 * b + 1] = q2; QD[2 * b] = qd1; QD[2 * b + 1] = qd2;
        sq[2 * b] = s1; sq[2 * b + 1] = s2;
        div[b] = dv;
        alive[b] = (uint8_t)ok;
    }
}
"""

NATIVE_FLAGS = ("-O3", "-fPIC", "-shared", "-fopenmp", "-ffp-contract=off")
#: the native kernel keeps phi[256] on the stack: networks with more hidden units run eagerly.
NATIVE_MAX_HIDDEN = 256
_NATIVE: dict[str, object] = {}
_NATIVE_ERROR: list[str] = []


def _cache_dir() -> str:
    root = os.environ.get("ARNAC_TORCH_CACHE")
    if root:
        return root
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "arnac_torch")


def _build(tag: str, defines: tuple[str, ...]) -> str:
    cc = os.environ.get("CC", "cc")
    flags = (*NATIVE_FLAGS, *defines)
    digest = hashlib.sha256((NATIVE_SOURCE + cc + " ".join(flags)).encode()).hexdigest()[:16]
    folder = _cache_dir()
    path = os.path.join(folder, f"rollout_{tag}_{digest}.so")
    if os.path.exists(path):
        return path
    os.makedirs(folder, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        c_file = os.path.join(tmp, "rollout.c")
        with open(c_file, "w") as handle:
            handle.write(NATIVE_SOURCE)
        so_file = os.path.join(tmp, "rollout.so")
        subprocess.run(
            [cc, *flags, "-o", so_file, c_file, "-lm"], check=True, capture_output=True, text=True
        )
        os.replace(so_file, path)  # atomic: concurrent builders never see a partial file
    return path


def cpu_compiler_available() -> bool:
    """Whether torch.compile's CPU backend (inductor, which builds C++) can work here."""
    return any(shutil.which(c) for c in (os.environ.get("CXX", "g++"), "g++", "c++", "clang++"))


def native_kernel(dtype: torch.dtype):
    """The ctypes function for ``dtype`` (float64/float32), or ``None`` if it cannot be built."""
    tag = {torch.float64: "f64", torch.float32: "f32"}.get(dtype)
    if tag is None or _NATIVE_ERROR:
        return None
    fn = _NATIVE.get(tag)
    if fn is None:
        try:
            lib = ctypes.CDLL(_build(tag, ("-DARNAC_FLOAT",) if tag == "f32" else ()))
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", "") or str(exc)
            _NATIVE_ERROR.append(detail)
            warnings.warn(
                f"arnac_torch: native fast path unavailable ({detail.strip()[:200]}); "
                "simulate() falls back to the eager loop",
                RuntimeWarning,
                stacklevel=3,
            )
            return None
        fn = getattr(lib, f"arnac_rollout_{tag}")
        fn.restype = None
        i64, ptr, i32 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_int
        real = ctypes.c_double if tag == "f64" else ctypes.c_float
        fn.argtypes = [i64, i64, i64, i64, i32, i32, i32, i32, ptr, ptr, ptr, i64, i64, i64, i64]
        fn.argtypes += [ptr] * 12 + [real, real, i32]
        _NATIVE[tag] = fn
    return fn


def native_supported(controller, device, dtype) -> bool:
    if torch.device(device).type != "cpu" or dtype not in (torch.float64, torch.float32):
        return False
    if type(controller) is AdaptiveRBF:
        rbf = controller.rbf
        return rbf.inputs == 10 and rbf.outputs == 2 and rbf.hidden <= NATIVE_MAX_HIDDEN
    return supported(controller)


def _ptr(t: Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def run_native(plan: Plan, controller, carry, series, steps, recorded, progress, every):
    """The whole rollout in the native kernel; updates ``carry`` and ``recorded`` in place.

    ``carry = (q [B, 2], qd [B, 2], alive [B], diverged_at [B], sq_err [B, 2])`` contiguous;
    ``series [steps + 1, 14]`` from :func:`pack_series` (the last row: the final reference).
    ``progress`` (optional) is called every ``every`` samples, like the eager loop.
    """
    q, qd, alive, div, sq = carry
    dtype, batch = q.dtype, q.shape[0]
    fn = native_kernel(dtype)
    kind = {"pd": 0, "ctc": 1, "nnbc": 2}[plan.kind]
    m1, l1, l2, g, v1, v2, c1, c2 = plan.arm
    arm = torch.tensor((m1, l1, l2, g, v1, v2, c1, c2, l1**2, l2**2), dtype=dtype)
    consts = plan.consts
    if plan.kind == "ctc":
        consts = consts + (consts[6] ** 2, consts[7] ** 2)  # l1^2, l2^2 of the nominal model
    ctrl = torch.tensor(consts, dtype=dtype)
    r = p = 0
    stride_z = stride_d = 0
    weights = centres = den = torch.zeros(1, dtype=dtype)
    if plan.kind == "nnbc":
        (weights,) = controller.init_state(batch, dtype, q.device)
        weights = weights.detach().contiguous()
        rbf = controller.rbf
        r, p = rbf.hidden, rbf.inputs
        centres = rbf.centres.detach().to(dtype).contiguous()
        width = rbf.widths.detach().to(dtype).abs().clamp_min(rbf.width_floor)
        den = (2 * width * width).contiguous()
        if centres.dim() == 3:
            stride_z, stride_d = r * p, r
    alive_u8 = alive.to(torch.uint8).contiguous()
    rec = [None] * 4
    if recorded is not None:
        rec = [recorded["q"], recorded["qd"], recorded["tau"]]
        rec.append(recorded["y_hat"] if plan.kind == "nnbc" else None)
    threads = torch.get_num_threads() if batch >= 2 * torch.get_num_threads() else 1
    S = steps + 1
    bounds = list(range(0, steps, every if progress is not None else max(steps, 1))) + [steps]
    for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
        final = int(k1 == steps)
        fn(
            batch,
            S,
            k0,
            k1,
            final,
            kind,
            1 if plan.integrator == "euler" else 0,
            int(plan.friction),
            arm.data_ptr(),
            ctrl.data_ptr(),
            series.data_ptr(),
            r,
            p,
            stride_z,
            stride_d,
            centres.data_ptr(),
            den.data_ptr(),
            weights.data_ptr(),
            q.data_ptr(),
            qd.data_ptr(),
            alive_u8.data_ptr(),
            div.data_ptr(),
            sq.data_ptr(),
            *map(_ptr, rec),
            plan.dt,
            plan.limit,
            threads,
        )
        if progress is not None:
            done = k1 + final
            for _ in range(done // every - k0 // every):
                progress(every)
    alive.copy_(alive_u8.bool())


#: inductor options of the fast path (see the module docstring for why).
OPTIONS: dict = {"cpp.simdlen": 1}
