"""Batched closed-loop rollout (the reference loop) and the RMSE of eq. 31.

Per control step k (t_k = k·dt): read the state, compute τ_k, hold it over the step
(zero-order hold), integrate the plant over [t_k, t_k + dt] with RK4 (or semi-implicit Euler,
or implicit Euler in the damping) in ``substeps`` plant steps of dt/substeps, and let the
controller advance its own state (the eq. 22 Euler update). Samples are taken at the control
rate, t = 0, dt, …, T (T/dt + 1 of them), whatever the number of substeps.

A batch of B robots is one set of tensors ``[B, ...]``; elements never interact, so a diverging
robot is flagged at its time of divergence, its state is zeroed from then on, and the others are
untouched.

One maths: :func:`closed_loop_step` (controller law, integrator, robot dynamics, divergence
mask) is the only statement of a control period. The eager loop calls it step by step; the fast
path (:mod:`arnac_torch.sim.compiled`) hands the same function, with the same controller and robot
objects, to ``torch.compile``: a few periods unrolled per call (:func:`run_steps`), or for an
unrecorded rollout as the body of one ``torch.while_loop`` (:func:`run_loop`). Edit a law or the
dynamics in Python and both paths follow.

Why over 500 lines: the reference loop, its integrators and substeps, the rollout record and
the named interfaces the compile layer meets are the one statement of the closed loop; splitting
the integrators out is the next cut.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import Tensor

from .. import names, paper
from ..controllers import Controller, State, tracking_errors
from ..robots import RobotModel, TwoLinkArm
from ..robots.base import net_torque
from ..robots.dynamics import solve_spd
from .scenario import Scenario
from .sensors import Sensors, measure, sensors
from .trajectory import Trajectory, paper_trajectory

PAPER_Q0 = paper.Q0  # Table 1


# -- integrators: one step of the plant with τ held --------------------------------------------
#: Classic RK4 as a tableau: stage i + 1 starts at x + RK4_NODES[i]·h·k_i, the step adds
#: (h/6)·Σ RK4_WEIGHTS[i]·k_i, and stage i reads the disturbance row RK4_ROWS[i] (u at t, t + h/2,
#: t + h). The unrolled step and the loop share the tableau and the statement of a stage's start
#: (:func:`_rk4_start`).
RK4_NODES = (0.5, 0.5, 1.0)
RK4_WEIGHTS = (1.0, 2.0, 2.0, 1.0)
RK4_ROWS = (0, 1, 1, 2)


def _rk4_start(q, qd, v, a, node_h):
    """The next stage's start from this stage's k = (v, a): (q + c h v, q̇ + c h a). The
    velocity is formed first, the order of earlier releases' autograd graph: it fixes the
    order in which a backward pass sums gradients, and with it the gradient's last bits."""
    v_next = qd + node_h * a
    return q + node_h * v, v_next


def _rk4_sum(ks):
    """Σ b_i k_i as k_1 + 2 k_2 + 2 k_3 + k_4, left to right (a weight of 1 multiplies nothing:
    the graph of earlier releases, see :func:`_rk4_start`)."""
    total = None
    for weight, k in zip(RK4_WEIGHTS, ks, strict=True):
        term = k if weight == 1.0 else weight * k
        total = term if total is None else total + term
    return total


def _acceleration(robot, tau, payload, friction) -> Callable:
    """q̈(q, q̇, u) with τ held: the function RK4's stages sample."""
    return lambda q_, qd_, u: robot.forward_dynamics(q_, qd_, tau, payload, u, friction)


def rk4_step(robot, q, qd, tau, payload, disturbance, dt, friction):
    """Classic RK4 over one step with τ held; ``disturbance [3, n]`` is u at t, t+dt/2, t+dt."""
    return _rk4(_acceleration(robot, tau, payload, friction), q, qd, disturbance, dt)[:2]


def _rk4(accel, q, qd, disturbance, dt):
    """The RK4 step of q̈ = ``accel(q, q̇, u)``: the tableau above, stated once; (q, q̇ at the
    step's end, q̈ at its start)."""
    vs, accs = [qd], [accel(q, qd, disturbance[RK4_ROWS[0]])]
    for i in (1, 2, 3):
        stage_q, stage_v = _rk4_start(q, qd, vs[-1], accs[-1], RK4_NODES[i - 1] * dt)
        vs.append(stage_v)
        accs.append(accel(stage_q, stage_v, disturbance[RK4_ROWS[i]]))
    sixth = dt / 6.0
    return q + sixth * _rk4_sum(vs), qd + sixth * _rk4_sum(accs), accs[0]


def rk4_loop(robot, q, qd, tau, payload, disturbance, dt, friction, substeps=1):
    """``substeps`` RK4 steps of dt/N, their 4·N stages as one ``torch.while_loop``: the form
    the fast path compiles for a robot whose stage alone is a big graph (the forward dynamics
    traced and compiled once, not 4·N times; :func:`~arnac_torch.sim.compiled.loops_stages`).
    ``disturbance [2N + 1, n]`` as in :func:`plant_step`. Traced, the same numbers as N
    unrolled :func:`rk4_step` to the bit (tested; the sums start from zero, and 0 + 1·x is
    exact); inductor's code of the two forms may fuse differently. The rollouts call it only
    when compiling (:func:`plant_step`); eagerly they run the unrolled steps."""
    from torch._higher_order_ops.while_loop import while_loop

    h = dt / substeps

    def table(values) -> Tensor:  # one entry per stage, indexed by the stage counter
        return torch.tensor(values, dtype=q.dtype, device=q.device)

    # tensors, not numbers, of h: the body may not capture a symbolic float (a dt or N that
    # dynamo made dynamic)
    node_h = table((*RK4_NODES, 0.0)) * h
    sixth_h = table((1.0,)) * (h / 6.0)
    weight = table(RK4_WEIGHTS)
    rows = torch.tensor(RK4_ROWS, device=q.device)
    accel = _acceleration(robot, tau, payload, friction)

    def more(k, *carried):
        return k < 4 * substeps

    def stage(k, start_q, start_qd, stage_q, stage_v, sum_v, sum_a):
        i = (k % 4).reshape(1)
        u = disturbance.index_select(0, 2 * (k // 4).reshape(1) + rows.index_select(0, i))[0]
        a = accel(stage_q, stage_v, u)
        w = weight.index_select(0, i)
        sum_v, sum_a = sum_v + w * stage_v, sum_a + w * a  # Σ b k, from zero: 0 + 1·k is exact
        next_q, next_v = _rk4_start(start_q, start_qd, stage_v, a, node_h.index_select(0, i))
        # after the 4th stage: the plant step's end, the next step's start, sums from zero
        last = i == 3
        end_q, end_qd = start_q + sixth_h * sum_v, start_qd + sixth_h * sum_a
        return (
            k + 1,
            torch.where(last, end_q, start_q),
            torch.where(last, end_qd, start_qd),
            torch.where(last, end_q, next_q),
            torch.where(last, end_qd, next_v),
            torch.where(last, 0.0, sum_v),
            torch.where(last, 0.0, sum_a),
        )

    k = torch.zeros((), dtype=torch.int64, device=q.device)
    zero = torch.zeros_like(q)
    # clones: a loop's carried inputs may not alias one another or the graph's inputs
    out = while_loop(
        more, stage, (k, q.clone(), qd.clone(), q.clone(), qd.clone(), zero, zero.clone())
    )
    return out[1], out[2]


# -- Coulomb friction's stick-slip modes (sim.integrator: rk4_stick_slip) ----------------------
def held_mode_solve(mass: Tensor, rhs: Tensor, stuck: Tensor) -> Tensor:
    """q̈ of M q̈ = rhs − f with the ``stuck`` joints held (q̈_S = 0, f nonzero on S only):
    the free joints' block of M solved, the stuck rows and columns replaced by the identity."""
    either = stuck.unsqueeze(-1) | stuck.unsqueeze(-2)
    eye = torch.eye(mass.shape[-1], dtype=mass.dtype, device=mass.device)
    held = torch.where(either, eye, mass)
    return torch.where(stuck, 0.0, solve_spd(held, torch.where(stuck, 0.0, rhs)))


def _held_terms(robot, q, qd, tau, payload, u, viscous) -> tuple[Tensor, Tensor]:
    """(M, τ − C q̇ − G − D q̇ − u): the dynamics a Coulomb mode is decided on."""
    mass = robot.mass_matrix(q, payload)
    rhs = net_torque(tau, robot.bias_torque(q, qd, payload, friction=False) + viscous * qd, u)
    return mass, rhs


def holding_torque(mass, rhs, sliding, stuck) -> Tensor:
    """f = rhs − F_slide − M q̈ on the ``stuck`` joints (0 elsewhere): the friction that holds
    them at q̈ = 0 while the others slide with friction ``sliding``."""
    net = rhs - sliding
    qdd = held_mode_solve(mass, net, stuck)
    return torch.where(stuck, net - (mass @ qdd.unsqueeze(-1)).squeeze(-1), 0.0)


#: A stuck joint whose breakaway was just located is released where |f| ≥ (1 − this)·F_c: the
#: located point lies on the bound up to round-off (and below it, the mode is decided anew)
BREAKAWAY_SLACK = 1e-9


def friction_mode(robot, q, qd, tau, payload, u, coulomb, viscous, pinned=None, located=None):
    """The Coulomb mode of each joint over the next plant step: (stuck ``[B, n]`` bool, sign
    ``[B, n]`` of the sliding friction, the stuck joints' holding torque f, 0 elsewhere). A
    joint at q̇ = 0 exactly stays stuck while f (:func:`holding_torque`) is within ±F_c; else
    the joint of the largest |f| / F_c breaks away in the direction of f, one per round, n
    rounds (an active set: releasing one changes the others' holding torques). A moving joint
    slides; ``pinned`` joints (at rest) stay stuck whatever f; ``located`` joints (a breakaway
    just located) break away at :data:`BREAKAWAY_SLACK` below the bound."""
    sign = torch.sign(qd)
    stuck = (qd == 0) & (coulomb > 0)
    if pinned is not None:
        stuck = stuck | pinned
    eager = not torch.compiler.is_compiling()  # eagerly, rounds that change nothing are skipped
    if eager and not bool(stuck.any()):
        return stuck, sign, torch.zeros_like(qd)
    mass, rhs = _held_terms(robot, q, qd, tau, payload, u, viscous)
    current = False  # whether ``hold`` is the final stuck set's
    for _ in range(qd.shape[-1]):  # static: unrolls when compiled
        hold = holding_torque(mass, rhs, coulomb * sign, stuck)
        excess = torch.where(stuck, hold.abs() / torch.where(stuck, coulomb, 1.0), 0.0)
        if pinned is not None:
            excess = torch.where(pinned, 0.0, excess)
        bound = 1.0 if located is None else 1.0 - BREAKAWAY_SLACK * located.to(excess.dtype)
        worst = (excess / bound).argmax(-1, keepdim=True)
        release = torch.zeros_like(stuck).scatter(-1, worst, True) & (excess > bound)
        sign = torch.where(release, torch.sign(hold), sign)
        stuck = stuck & ~release
        if eager and not bool(release.any()):
            current = True
            break
    if not current:
        hold = holding_torque(mass, rhs, coulomb * sign, stuck)
    return stuck, sign, hold


def _crossing(qd0: Tensor, a0: Tensor, qd1: Tensor, h) -> Tensor:
    """Where in [0, 1] of a step of length h q̇ reaches 0, from q̇ at both ends and q̈ at the
    start: the quadratic q̇0 + a0 h s + c s² through them (from rest, its nonzero root; else one
    Newton step from the linear guess q̇0 / (q̇0 − q̇1)), clamped to [0, 1]."""
    slope = a0 * h
    curve = qd1 - qd0 - slope
    safe_curve = torch.where(curve == 0, 1.0, curve)
    from_rest = torch.where(curve == 0, 0.0, -slope / safe_curve)
    gap = qd0 - qd1
    guess = qd0 / torch.where(gap == 0, 1.0, gap)
    derivative = slope + 2 * curve * guess
    value = qd0 + slope * guess + curve * guess * guess
    newton = guess - value / torch.where(derivative == 0, 1.0, derivative)
    newton = torch.where((derivative == 0) | (newton < 0) | (newton > 1), guess, newton)
    return torch.where(qd0 == 0, from_rest, newton).clamp(0.0, 1.0)


def _rows_between(disturbance: Tensor, start: Tensor, end: Tensor) -> Tensor:
    """u at the start, middle and end of the part [start, end] (fractions ``[B, 1]``) of a
    step whose u is given at its start, middle and end (``[3, ...]``): the quadratic through
    the three rows (exact at 0, ½ and 1; the disturbance is smooth within a period)."""
    u0, u_half, u1 = disturbance[0], disturbance[1], disturbance[2]

    def at(x: Tensor) -> Tensor:
        return (2 * (x - 0.5) * (x - 1) * u0 - 4 * x * (x - 1) * u_half
                + 2 * x * (x - 0.5) * u1)  # fmt: skip

    return torch.stack((at(start), at(0.5 * (start + end)), at(end)))


#: Mode changes (zero crossings, breakaways) one plant step of ``rk4_stick_slip`` locates.
#: Compiled, every step pays 1 + 2·MAX_EVENTS held RK4 steps; eagerly only steps with events do.
MAX_EVENTS = 3


def rk4_stick_slip_step(robot, q, qd, tau, payload, disturbance, dt, friction):
    """RK4 with Coulomb friction's stick-slip modes held over the step (Filippov's solution of
    the sgn model, which fixed RK4 reaches only as its step shrinks).

    At a step's start :func:`friction_mode` says which joints stick (q̈ = 0, held by a
    friction within ±F_c) and the sign of the others' friction; with the mode held the
    dynamics are smooth, so RK4 keeps its order. Two events end a mode: a sliding joint with a
    Coulomb term crossing q̇ = 0 (located by :func:`_crossing`), and a stuck joint whose
    holding torque passes ±F_c (located by linear interpolation of the signed torque towards
    the bound it passes). Where one happens in what is left of the step, the robot integrates
    up to the first, sets a crossing joint's q̇ to 0, decides the mode anew there and goes on
    with the rest, up to :data:`MAX_EVENTS` times; a further crossing ends the step at q̇ = 0
    and a further breakaway waits for the next step. A joint at rest whose release would
    reverse at once stays stuck for the rest of the step. u inside the step is the quadratic
    through its three rows. Without friction: :func:`rk4_step`."""
    if not friction:
        return rk4_step(robot, q, qd, tau, payload, disturbance, dt, friction)
    eager = not torch.compiler.is_compiling()
    coulomb = robot.coulomb.to(dtype=qd.dtype, device=qd.device).expand_as(qd)
    viscous = robot.viscous.to(dtype=qd.dtype, device=qd.device)

    def mode_at(q0, qd0, start, pinned, located=None):  # the mode at (q0, q̇0) at ``start``
        u0 = _rows_between(disturbance, start, start)[0]
        return friction_mode(robot, q0, qd0, tau, payload, u0, coulomb, viscous, pinned, located)

    # RK4 of ``mode`` from (q0, q̇0) over [start, end] (``breakaways``: check its stuck joints)
    def held(q0, qd0, start, end, pinned, mode, breakaways=True):
        rows = _rows_between(disturbance, start, end)
        stuck, sign, hold0 = mode
        sliding = coulomb * sign

        def accel(q_, qd_, u):
            mass, rhs = _held_terms(robot, q_, qd_, tau, payload, u, viscous)
            return held_mode_solve(mass, rhs - sliding, stuck)

        h = (end - start) * dt
        q1, qd1, a0 = _rk4(accel, q0, qd0, rows, h)
        crossed = ~stuck & (coulomb > 0) & (qd1 * sign < 0)
        event = torch.where(crossed, _crossing(qd0, a0, qd1, h), 1.0)
        broke = torch.zeros_like(stuck)
        if breakaways and (not eager or bool(stuck.any())):  # the end's holding torque: broke?
            hold1 = holding_torque(*_held_terms(robot, q1, qd1, tau, payload, rows[2], viscous),
                                   sliding, stuck)  # fmt: skip
            broke = stuck & ~pinned & (hold1.abs() > coulomb)
            towards = torch.sign(hold1) * coulomb  # the bound f passes
            gap = torch.where(broke, hold1 - hold0, 1.0)
            event = torch.where(broke, ((towards - hold0) / gap).clamp(0.0, 1.0), event)
        return q1, qd1, crossed, broke, event

    start = torch.zeros_like(qd[..., :1])
    one = torch.ones_like(start)
    pinned = torch.zeros_like(qd, dtype=torch.bool)
    mode = mode_at(q, qd, start, pinned)
    q1, qd1, crossed, broke, event = held(q, qd, start, one, pinned, mode)
    for _ in range(MAX_EVENTS):  # static: unrolls when compiled
        located = (crossed | broke).any(-1, keepdim=True)
        if eager and not bool(located.any()):
            return q1, qd1  # no robot has an event in the rest of its step
        first = event.amin(-1, keepdim=True)
        at = start + first * (one - start)  # the first event, as a fraction of the step
        # up to it in the mode that saw it (its holding torque at ``at`` is not needed)
        qa, qda, crossed_a, _, _ = held(q, qd, start, at, pinned, mode, breakaways=False)
        zeroed = crossed & (event == first)
        # a joint released from rest that turns back at once: held for the rest of the step
        pinned = pinned | (located & zeroed & (qd == 0) & (first == 0))
        qda = torch.where(zeroed | crossed_a, 0.0, qda)
        q, qd = torch.where(located, qa, q), torch.where(located, qda, qd)
        start = torch.where(located, at, start)
        mode = mode_at(q, qd, start, pinned, located & broke & (event == first))
        rest = held(q, qd, start, one, pinned, mode)
        q1, qd1 = torch.where(located, rest[0], q1), torch.where(located, rest[1], qd1)
        crossed, broke, event = located & rest[2], located & rest[3], rest[4]
    return q1, torch.where(crossed, 0.0, qd1)


def semi_implicit_euler_step(robot, q, qd, tau, payload, disturbance, dt, friction):
    """Symplectic Euler: velocity first, then position with the new velocity."""
    qd_next = qd + dt * robot.forward_dynamics(q, qd, tau, payload, disturbance[0], friction)
    return q + dt * qd_next, qd_next


def implicit_euler_step(robot, q, qd, tau, payload, disturbance, dt, friction):
    """Euler, implicit in the viscous friction D = diag(viscous) (MuJoCo's Euler/implicitfast
    treat joint damping so): (M + dt·D) q̇' = M q̇ + dt (τ − C q̇ − G − F_c − u), then
    q' = q + dt q̇'. Written as q̇' = q̇ + dt (M + dt·D)⁻¹ M q̈ with q̈ the explicit forward
    dynamics (the D q̇ terms cancel), so the dynamics have one statement. First order; on a
    pure damper q̇' = q̇ / (1 + dt·D/M), stable for every dt."""
    qdd = robot.forward_dynamics(q, qd, tau, payload, disturbance[0], friction)
    if not friction:  # no damping in the plant: semi-implicit Euler
        qd_next = qd + dt * qdd
        return q + dt * qd_next, qd_next
    mass = robot.mass_matrix(q, payload)
    damping = robot.viscous.to(dtype=qd.dtype, device=qd.device)
    lhs = mass + dt * torch.diag_embed(damping.expand_as(qd))
    qd_next = qd + dt * solve_spd(lhs, (mass @ qdd.unsqueeze(-1)).squeeze(-1))
    return q + dt * qd_next, qd_next


INTEGRATORS: dict[str, Callable] = dict(
    zip(
        names.INTEGRATORS,
        (rk4_step, semi_implicit_euler_step, implicit_euler_step, rk4_stick_slip_step),
        strict=True,
    )
)
#: The largest λ·h for which each integrator's step is stable on a damped mode q̈ = −λ q̇
#: (RK4: the real root of |1 − z + z²/2 − z³/6 + z⁴/24| = 1; Euler: |1 − z| = 1).
DAMPING_LIMITS: dict[str, float] = {
    "rk4": 2.7852935634052933,
    "euler": 2.0,
    "implicit_euler": math.inf,
    "rk4_stick_slip": 2.7852935634052933,  # RK4's, on the sliding joints' viscous modes
}
#: ``substeps: auto`` keeps λ·h at most this fraction of the limit (stable with margin, and
#: RK4's decay within ~10 % of exp(−λh) there).
SUBSTEP_MARGIN = 0.5
#: ``auto`` refuses a plant that would need more plant steps than this per control period.
MAX_SUBSTEPS = 1000


def needed_step(rate: float, name: str, margin: float = 1.0) -> float:
    """The largest plant step ``name`` is stable with on a mode decaying at ``rate`` 1/s."""
    return math.inf if rate <= 0 else margin * DAMPING_LIMITS[name] / rate


def auto_substeps(rate: float, dt: float, name: str) -> int:
    """The smallest N for which dt/N is within :data:`SUBSTEP_MARGIN` of stability."""
    step = needed_step(rate, name, SUBSTEP_MARGIN)
    return 1 if dt <= step else math.ceil(dt / step * (1 - 1e-12))


@dataclass(frozen=True)
class Stiffness:
    """The plant's fastest damped mode and what the integrator needs for it (metrics.json)."""

    rate: float  # 1/s, the largest eigenvalue of M(q)⁻¹D over the configurations tried
    joint: str | None  # the joint that dominates that mode
    integrator: str
    stable_step: float  # s, the largest stable plant step of the integrator (inf: any)
    needed_step: float  # s, the step ``auto`` keeps to (stable_step · SUBSTEP_MARGIN)
    substeps: int  # plant steps per control period in use
    dt: float  # the control period

    def as_dict(self) -> dict:
        return {**dataclasses.asdict(self), "plant_step": self.dt / self.substeps}


def plant_stiffness(
    robot: RobotModel, dt: float, name: str, substeps: int | str = "auto", friction: bool = True
) -> Stiffness:
    """Estimate the plant's stiffness (:func:`~arnac_torch.robots.stiffness.damping_rate`;
    no friction in the plant: no damping) and settle ``substeps``: ``auto`` takes
    :func:`auto_substeps`, a number is kept. Raises ValueError, one line naming the joint, its
    rate and the step it needs, when the plant is unstable under τ = G(q) with that step
    (N > :data:`MAX_SUBSTEPS` for ``auto``)."""
    from ..robots.stiffness import damping_rate

    integrator(name)
    found = damping_rate(robot) if friction else None
    rate, joint = (found.rate, found.joint) if found and found.rate > 0 else (0.0, None)
    n = auto_substeps(rate, dt, name) if substeps == "auto" else int(substeps)
    stiffness = Stiffness(
        rate, joint, name, needed_step(rate, name), needed_step(rate, name, SUBSTEP_MARGIN), n, dt
    )
    if dt / n > stiffness.stable_step or n > MAX_SUBSTEPS:
        fix = auto_substeps(rate, dt, name)
        advice = "" if fix > MAX_SUBSTEPS else f"set sim.substeps: auto (= {fix}) or "
        raise ValueError(
            f"robot {robot.name!r} is unstable even without a controller: joint {joint!r} damps "
            f"at {rate:.3g} 1/s, {name} needs a plant step < {stiffness.stable_step * 1e3:.3g} "
            f"ms but sim.dt / sim.substeps = {dt * 1e3:g} ms / {n}; {advice}"
            "use sim.integrator: implicit_euler"
        )
    return stiffness


@functools.cache
def plant_step(name: str, substeps: int = 1, loop_stages: bool = False) -> Callable:
    """One control period of the plant: ``substeps`` steps of ``integrator(name)`` of dt/N with
    τ held (ZOH). The disturbance is ``[2N + 1, n]`` (u at t_k + j·dt/(2N)); plant step j
    reads rows 2j, 2j + 1, 2j + 2. N = 1 is the integrator itself (the same numbers); cached,
    so the compiled path sees one function per (integrator, N, loop_stages). ``loop_stages``
    (RK4 only; ignored otherwise): compiled, the 4·N stages run as one while loop
    (:func:`rk4_loop`); eagerly, unrolled."""
    if loop_stages and name == "rk4":
        unrolled = plant_step(name, substeps)

        def looped(robot, q, qd, tau, payload, disturbance, dt, friction):
            if not torch.compiler.is_compiling():
                return unrolled(robot, q, qd, tau, payload, disturbance, dt, friction)
            return rk4_loop(robot, q, qd, tau, payload, disturbance, dt, friction, substeps)

        looped.__name__ = f"rk4_loop_x{substeps}"
        return looped
    step = integrator(name)
    if substeps == 1:
        return step

    def stepped(robot, q, qd, tau, payload, disturbance, dt, friction):
        h = dt / substeps
        for j in range(substeps):
            u = disturbance[2 * j : 2 * j + 3]
            q, qd = step(robot, q, qd, tau, payload, u, h, friction)
        return q, qd

    stepped.__name__ = f"{step.__name__}_x{substeps}"
    return stepped


#: Halvings of a plant step the adaptive plant step may make (``tolerance``): its finest step
#: is dt / (substeps · 2^ADAPTIVE_DEPTH), ~3.9 µs at 1 ms; at this depth a step is accepted
#: whatever its error (stick-slip chatter), so a period costs at most ~3·2^depth steps.
ADAPTIVE_DEPTH = 8


@functools.cache
def adaptive_plant_step(
    name: str, substeps: int, tolerance: float, depth: int = ADAPTIVE_DEPTH
) -> Callable:
    """One control period of the plant by step doubling: each of the ``substeps`` plant steps
    of h = dt/N is compared with two steps of h/2 from the same start; a robot whose two
    results differ by at most ``tolerance`` (max over joints of |Δq| and dt·|Δq̇|, rad) takes
    the two half steps, the others have each half refined the same way, down to ``depth``
    halvings, where the half steps are taken as they are. The sgn(q̇) jumps of Coulomb friction
    are what fails the test; smooth periods cost 3 steps. A robot's result depends on its own
    errors only (the batch computes a level when any of its robots needs it). The same
    signature as :func:`plant_step`; ``disturbance`` is ``[2·N·2^depth + 1, n]``, u on the
    finest step's stage grid (:attr:`RolloutSpec.grid_substeps`). Data-dependent: eager only."""
    step = integrator(name)
    finest = 2**depth  # finest steps per plant step

    def period(robot, q, qd, tau, payload, disturbance, dt, friction):
        def advance(q, qd, start, width, h):  # one step over finest steps [start, start + width)
            rows = disturbance[2 * start : 2 * (start + width) + 1 : width]
            return step(robot, q, qd, tau, payload, rows, h, friction)

        def refine(q, qd, start, width, h, whole):
            half = width // 2
            mid = advance(q, qd, start, half, h / 2)
            end = advance(*mid, start + half, half, h / 2)
            dq, dqd = (end[0] - whole[0]).abs(), dt * (end[1] - whole[1]).abs()
            error = torch.maximum(dq, dqd).amax(-1)
            accepted = (error <= tolerance) | ~torch.isfinite(error)  # diverged: nothing to gain
            if half == 1 or bool(accepted.all()):
                return end
            left = refine(q, qd, start, half, h / 2, mid)
            whole_right = advance(*left, start + half, half, h / 2)
            right = refine(*left, start + half, half, h / 2, whole_right)
            keep = accepted[:, None]
            return torch.where(keep, end[0], right[0]), torch.where(keep, end[1], right[1])

        h = dt / substeps
        for j in range(substeps):
            start = j * finest
            q, qd = refine(q, qd, start, finest, h, advance(q, qd, start, finest, h))
        return q, qd

    period.__name__ = f"{step.__name__}_adaptive_x{substeps}"
    return period


def integrator(name: str) -> Callable:
    try:
        return INTEGRATORS[name]
    except KeyError:
        raise ValueError(
            f"unknown integrator {name!r}; valid names: {', '.join(INTEGRATORS)}"
        ) from None


# -- what a rollout is ------------------------------------------------------------------------
@dataclass(frozen=True)
class RolloutSpec:
    """Everything about a rollout except the controller and the batch size.

    ``q0``/``qd0``: the initial state, ``n`` numbers (or ``[B, n]`` tensors); ``qd0=None`` is
    rest. ``T`` must be a whole number of steps ``dt``.
    """

    robot: RobotModel = field(default_factory=TwoLinkArm)
    scenario: Scenario = field(default_factory=Scenario)
    trajectory: Trajectory = field(default_factory=paper_trajectory)
    T: float = 10.0
    dt: float = 1e-3
    integrator: str = "rk4"
    substeps: int = 1  # plant steps per control period (τ held); samples stay at dt
    q0: Sequence[float] | Tensor = PAPER_Q0
    qd0: Sequence[float] | Tensor | None = None
    divergence_limit: float = 1e3
    dtype: torch.dtype = torch.float64
    device: torch.device | str = "cpu"
    #: |τ| bound per joint (n numbers, inf: none) applied to the commanded τ; None: no limit
    torque_limit: Sequence[float] | None = None
    #: an external plant in place of the integrator (:class:`arnac_torch.plants.mujoco.
    #: MujocoEngine`): ``engine.integrator(spec, batch)``; runs eagerly. None: this package's
    engine: object | None = None
    #: adaptive plant steps (:func:`adaptive_plant_step`): the step-doubling tolerance, rad;
    #: None: ``substeps`` fixed steps per period
    tolerance: float | None = None

    @property
    def steps(self) -> int:
        return round(self.T / self.dt)

    @property
    def grid_substeps(self) -> int:
        """Plant steps per period of the finest grid the disturbance is sampled on."""
        return self.substeps if self.tolerance is None else self.substeps * 2**ADAPTIVE_DEPTH

    def replace(self, **changes) -> RolloutSpec:
        return dataclasses.replace(self, **changes)

    def validate(self) -> None:
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        if not self.dt <= self.T:
            raise ValueError(f"T must be >= dt, got T={self.T}, dt={self.dt}")
        if not math.isclose(self.steps * self.dt, self.T, rel_tol=1e-9, abs_tol=1e-12):
            raise ValueError(f"T={self.T} is not a whole number of steps dt={self.dt}")
        integrator(self.integrator)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int):
            raise ValueError(f"substeps must be a whole number >= 1, got {self.substeps!r}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if self.tolerance is not None and not (
            isinstance(self.tolerance, (int, float)) and self.tolerance > 0
        ):
            raise ValueError(f"tolerance must be a number > 0 or None, got {self.tolerance!r}")
        if self.tolerance is not None and self.engine is not None:
            raise ValueError("tolerance (adaptive plant steps) needs the torch plant, no engine")
        if not self.divergence_limit > 0:
            raise ValueError(f"divergence_limit must be > 0, got {self.divergence_limit}")
        limit = self.torque_limit
        if limit is not None and (len(limit) != self.robot.dof or not min(limit) >= 0):
            raise ValueError(f"torque_limit must be {self.robot.dof} numbers >= 0, got {limit}")


class LoopState(NamedTuple):
    """What the closed loop carries from one control period to the next (``[B, ...]``)."""

    q: Tensor  # [B, n]
    qd: Tensor  # [B, n]
    controller: State  # the controller's own state (e.g. Ŵ of eq. 22)
    alive: Tensor  # [B] bool: not diverged
    diverged_at: Tensor  # [B], inf while alive
    squared_error: Tensor  # [B, n], Σ_k ε_k² so far (eq. 31)
    #: [B, d, n] the torques computed but not yet applied (scenario.delay = d), oldest first;
    #: None (or d = 0): τ_k acts at once
    pending: Tensor | None = None


class StepInput(NamedTuple):
    """The time series of a rollout, precomputed for the whole horizon (leading dim = step)."""

    reference: Tensor  # [S, 1, 3, n] (q_d, q̇_d, q̈_d) at t_k
    payload: Tensor  # [S] extra mass at the payload link during step k
    disturbance: Tensor  # [S, 2N + 1, n] u at t_k + j·dt/(2N) (N substeps; N = 1: t_k, +dt/2, +dt)
    time: Tensor  # [S] t_k
    torque_limit: Tensor  # [S, n] |τ| bound during step k (inf: none)
    #: [S, B or 1, 2, n] the measurement noise of q (row 0) and q̇ (row 1) at t_k; zeros and
    #: unread while the scenario's sensing is perfect
    sensor_noise: Tensor

    def at(self, k) -> StepInput:
        return StepInput(*(x[k] for x in self))


class Trace(NamedTuple):
    """Recorded samples of one or more steps (``[B, K, n]``; ``y_hat`` may be None)."""

    q: Tensor
    qd: Tensor
    tau: Tensor
    y_hat: Tensor | None
    q_measured: Tensor | None = None  # what the controller read (noisy sensors only)
    qd_measured: Tensor | None = None


@dataclass
class Rollout:
    """What a rollout returns. ``S = T/dt + 1`` samples; recorded arrays are ``[B, S, n]``.

    ``diverged_at [B]`` is the time the element left the envelope (``inf`` if never); for such
    an element ``rmse`` and ``objective`` are ``inf``.
    """

    times: Tensor  # [S]
    rmse: Tensor  # [B, n], eq. 31
    objective: Tensor  # [B], mean over samples of ‖ε‖²/2 (the pretraining J)
    diverged_at: Tensor  # [B]
    reference: Tensor | None = None  # [B, S, 3, n] (q_d, q̇_d, q̈_d), one view for every robot
    q: Tensor | None = None
    qd: Tensor | None = None
    tau: Tensor | None = None
    error: Tensor | None = None
    y_hat: Tensor | None = None  # network estimate (adaptive controllers only)
    y_true: Tensor | None = None  # y(ϑ) of eq. 12 on the true plant (adaptive controllers only)
    #: what the controller read, [B, S, n] (scenario.noise / quantisation on; else None): the
    #: true ``q``, ``qd`` plus the drawn noise, q rounded to the encoder's resolution
    q_measured: Tensor | None = None
    qd_measured: Tensor | None = None
    backend: str = "eager"  # which path ran: "eager" or "compiled"

    @property
    def diverged(self) -> Tensor:
        return torch.isfinite(self.diverged_at)

    def running_rmse(self) -> Tensor:
        """RMSE over the samples so far, ``[B, S, n]`` (what TensorBoard plots)."""
        count = torch.arange(1, self.times.numel() + 1, dtype=self.error.dtype)
        return (self.error.square().cumsum(1) / count[:, None]).sqrt()


def divergence_message(name: str, diverged_at: Sequence[float | None]) -> str | None:
    """One line for a controller some of whose robots (seeds) left the envelope, or None.
    ``diverged_at``: per robot, the time it diverged (None or inf: it did not)."""
    times = [t for t in diverged_at if t is not None and math.isfinite(t)]
    if not times:
        return None
    runs = "seed" if len(diverged_at) > 1 else "run"
    return (
        f"controller {name} diverged at t = {min(times):g} s "
        f"({len(times)} of {len(diverged_at)} {runs}{'s' if len(diverged_at) > 1 else ''})"
    )


def rmse(error: Tensor, dim: int = -2) -> Tensor:
    """Eq. 31: sqrt of the mean squared error over the sample dimension ``dim``."""
    return error.square().mean(dim).sqrt()


def true_nonlinearity(robot, scenario, lam, q, qd, reference, payload):
    """y(ϑ) of eq. 12 on the true plant: M(q̈_d + Λε̇) + C(q̇_d + Λε) + G + F. ``[..., n]``."""
    e, ed = tracking_errors(q, qd, reference)
    inertial = (robot.mass_matrix(q, payload) @ (reference[..., 2, :] + lam * ed)[..., None])[
        ..., 0
    ]
    coriolis = robot.coriolis(q, qd, payload) @ (reference[..., 1, :] + lam * e)[..., None]
    y = inertial + coriolis[..., 0] + robot.gravity(q, payload)
    return y + robot.friction(qd) if scenario.friction else y


# -- the one statement of a control period -----------------------------------------------------
def closed_loop_step(
    controller: Controller,
    robot: RobotModel,
    integrate: Callable,
    friction: bool,
    limit: float,
    dt: float,
    state: LoopState,
    now: StepInput,
    sensors: Sensors | None = None,
    lag: Tensor | None = None,
) -> tuple[LoopState, Tensor, Tensor | None]:
    """One control period for the whole batch: τ = law(state), ZOH + integrator, divergence.

    Returns the state at t_k + dt, the applied torque τ_k ``[B, n]`` and the estimate ŷ_k (or
    None). τ is the commanded torque clipped to ±``now.torque_limit`` (the actuators'
    saturation), the one place the loop applies τ; the controller's own update (eq. 22 depends
    on the tracking errors only) sees the clipping through the state it causes.

    ``sensors`` (None: the controller reads the true state): the law reads
    :func:`~arnac_torch.sim.sensors.measure` of the state with ``now.sensor_noise``; the error
    accumulated for the RMSE stays the true one. ``state.pending`` with d > 0 columns: the
    plant gets the oldest pending torque and this period's τ joins the end (a delay of d
    periods; the register starts at zero torque); ``lag [B]``: each robot's own delay, at most
    d (:func:`delayed_torque`).
    """
    q_seen, qd_seen = state.q, state.qd
    if sensors is not None:
        q_seen, qd_seen = measure(state.q, state.qd, now.sensor_noise, sensors)
    tau, ctrl, y_hat = controller.step(state.controller, q_seen, qd_seen, now.reference, dt)
    tau = torch.clamp(tau, -now.torque_limit, now.torque_limit)
    pending = state.pending
    if pending is not None and pending.shape[1] > 0:
        tau, pending = delayed_torque(pending, tau, lag)
    e = now.reference[..., 0, :] - state.q
    squared_error = state.squared_error + e * e
    q, qd = integrate(robot, state.q, state.qd, tau, now.payload, now.disturbance, dt, friction)
    # NaN fails every comparison, so non-finite states count as outside the envelope.
    inside = (q.abs() <= limit).all(-1) & (qd.abs() <= limit).all(-1)
    diverged_at = torch.where(state.alive & ~inside, now.time + dt, state.diverged_at)
    alive = state.alive & inside
    q = torch.where(alive[:, None], q, 0.0)
    qd = torch.where(alive[:, None], qd, 0.0)
    ctrl = tuple(torch.where(alive.reshape(-1, *(1,) * (s.dim() - 1)), s, 0.0) for s in ctrl)
    if pending is not None and pending.shape[1] > 0:
        pending = torch.where(alive[:, None, None], pending, 0.0)
    return LoopState(q, qd, ctrl, alive, diverged_at, squared_error, pending), tau, y_hat


def delayed_torque(pending: Tensor, tau: Tensor, lag: Tensor | None) -> tuple[Tensor, Tensor]:
    """(the torque the plant gets this period, the register after it) for the register
    ``pending [B, d, n]`` (oldest first) and this period's ``tau``: the oldest of d, or for
    robot b the one ``lag[b]`` periods old (0: ``tau`` itself)."""
    if lag is None:
        return pending[:, 0], torch.cat((pending[:, 1:], tau[:, None]), 1)
    history = torch.cat((pending, tau[:, None]), 1)  # [B, d + 1, n]
    index = (pending.shape[1] - lag).reshape(-1, 1, 1).expand(-1, 1, tau.shape[-1])
    return history.gather(1, index)[:, 0], history[:, 1:]


class ClosedLoop(NamedTuple):
    """What a control period is made of, besides the carried state and the step inputs: the
    interface between the rollout and its compiled form (:mod:`arnac_torch.sim.compiled`)."""

    controller: Controller
    robot: RobotModel
    integrate: Callable  # one control period of the plant (plant_step)
    friction: bool
    limit: float  # divergence envelope
    dt: float
    sensors: Sensors | None = None  # the encoders' model (None: the true state is read)
    lag: Tensor | None = None  # [B] each robot's delay where robots differ (Scenario.lags)


def run_steps(
    loop: ClosedLoop, state: LoopState, series: StepInput, record: bool
) -> tuple[LoopState, Trace | None]:
    """``len(series.time)`` control periods in a row (the unit the fast path unrolls and
    compiles; :func:`run_loop` is its while-loop form for unrecorded rollouts)."""
    samples: list[tuple] = []
    for k in range(series.time.shape[0]):
        before, now = state, series.at(k)
        state, tau, y_hat = closed_loop_step(
            loop.controller, loop.robot, loop.integrate, loop.friction, loop.limit, loop.dt,
            state, now, loop.sensors, loop.lag,
        )  # fmt: skip
        if record:
            seen = (None, None)
            if loop.sensors is not None:  # the same pointwise function the step read through
                seen = measure(before.q, before.qd, now.sensor_noise, loop.sensors)
            samples.append((before.q, before.qd, tau, y_hat, *seen))
    if not record:
        return state, None
    q, qd, tau, y_hat, q_seen, qd_seen = zip(*samples, strict=True)

    def stacked(values):
        return None if values[0] is None else torch.stack(values, 1)

    trace = Trace(torch.stack(q, 1), torch.stack(qd, 1), torch.stack(tau, 1), stacked(y_hat))
    return state, trace._replace(q_measured=stacked(q_seen), qd_measured=stacked(qd_seen))


def run_loop(loop: ClosedLoop, state: LoopState, series: StepInput) -> tuple[LoopState, None]:
    """:func:`run_steps` without a trace, as one ``torch.while_loop`` over
    ``len(series.time)`` control periods: the form the fast path compiles for an unrecorded
    rollout. The body is :func:`closed_loop_step`, compiled once (not unrolled), and a whole
    rollout is one call, with no Python between its steps: ACROA's populations of 240 robots
    ran 1.76x faster than with 4 unrolled periods per call, and the graph compiles in less time.
    Only the compiled path calls it; the eager reference is :func:`run_steps`."""
    from torch._higher_order_ops.while_loop import while_loop

    n = len(state.controller)
    periods = series.time.shape[0]

    def more(k, *carried):
        return k < periods

    # no delay (pending None or [B, 0, n]): nothing to carry (a loop may not return an input)
    delayed = state.pending is not None and state.pending.shape[1] > 0
    fields = 7 if delayed else 6  # LoopState's fields carried, the controller's tuple as one

    def step(k, q, qd, *rest):
        # index_select, not series[k]: a tensor k as an index would be read as a number
        now = StepInput(*(x.index_select(0, k.reshape(1))[0] for x in series))
        carried = LoopState(q, qd, tuple(rest[:n]), *rest[n:])
        new, _, _ = closed_loop_step(
            loop.controller, loop.robot, loop.integrate, loop.friction, loop.limit, loop.dt,
            carried, now, loop.sensors, loop.lag,
        )  # fmt: skip
        return (k + 1, new.q, new.qd, *new.controller, *new[3:fields])

    start = torch.zeros((), dtype=torch.int64, device=state.q.device)
    flat = (state.q, state.qd, *state.controller, *state[3:fields])
    out = while_loop(more, step, (start, *flat))
    end = LoopState(out[1], out[2], tuple(out[3 : 3 + n]), *out[3 + n :])
    return (end if delayed else end._replace(pending=state.pending)), None


def needs_grad(controller, spec) -> bool:
    """Whether autograd records a rollout of ``controller`` (parameters, buffers or q0)."""
    if not torch.is_grad_enabled():
        return False
    if getattr(controller, "differentiable", False):
        return True
    if any(p.requires_grad for p in (*controller.parameters(), *controller.buffers())):
        return True
    return any(isinstance(v, torch.Tensor) and v.requires_grad for v in (spec.q0, spec.qd0))


def rollout_work(controller, spec: RolloutSpec, batch: int, record: bool):
    """What the compile layer's rule sees of a rollout (:class:`~arnac_torch.sim.compiled.Work`)."""
    from .compiled import Work

    stages = (4 if spec.integrator.startswith("rk4") else 1) * spec.substeps  # dynamics / period
    grad = needs_grad(controller, spec)
    return Work(batch, spec.steps, stages, spec.robot.dof, grad, record, spec.integrator)


def time_series(spec: RolloutSpec, batch: int = 1) -> tuple[Tensor, StepInput]:
    """Everything that depends on time alone, for the whole horizon: (times [S+1], inputs);
    the measurement noise (drawn here, seeded) is per robot: ``[S+1, batch, 2, n]``."""
    dtype, device, dt = spec.dtype, spec.device, spec.dt
    times = torch.arange(spec.steps + 1, dtype=dtype, device=device) * dt
    starts = times[:, None]
    # RK4's stage times of every plant substep; N = 1: (0, 0.5, 1)·dt exactly
    stages = 2 * spec.grid_substeps
    fractions = torch.arange(stages + 1, dtype=dtype, device=device) / stages
    stage_times = starts + fractions * dt
    limit = math.inf if spec.torque_limit is None else spec.torque_limit
    limit = torch.as_tensor(limit, dtype=dtype, device=device)
    inputs = StepInput(
        reference=spec.trajectory(times)[:, None],
        payload=spec.scenario.payload(times),
        disturbance=spec.scenario.disturbance(stage_times, spec.robot.dof, starts),
        time=times,
        torque_limit=limit.expand(times.shape[0], spec.robot.dof),
        sensor_noise=spec.scenario.sensor_noise(
            batch, times.shape[0], spec.robot.dof, dtype, device
        ),
    )
    return times, inputs


def _initial(value, batch, dof, dtype, device, name) -> Tensor:
    if value is None:
        value = (0.0,) * dof
    tensor = torch.as_tensor(value, dtype=dtype, device=device)
    if tensor.shape[-1:] != (dof,):
        raise ValueError(
            f"{name} must have {dof} entries (one per joint), got {tuple(tensor.shape)}"
        )
    return tensor.expand(batch, dof).clone()


def _move(module: torch.nn.Module, dtype: torch.dtype, device) -> None:
    """``module.to(dtype, device)`` unless it is there already (a no-op ``to`` would still
    touch every parameter, which a :func:`torch.func.functional_call` swap must not see)."""
    device = torch.device(device)
    tensors = [*module.parameters(), *module.buffers()]
    if any(t.dtype != dtype or t.device.type != device.type for t in tensors):
        module.to(device=device, dtype=dtype)


def simulate(
    controller: Controller,
    spec: RolloutSpec | None = None,
    *,
    batch: int = 1,
    record: bool = True,
    compile: bool | str = "auto",
    progress: Callable[[int], None] | None = None,
    progress_every: int = 500,
    **changes,
) -> Rollout:
    """Run ``batch`` robots under ``controller`` for ``spec.T`` seconds.

    Args:
        controller: any :class:`~arnac_torch.controllers.Controller`; it is moved to the
            spec's dtype/device in place.
        spec: the robot, scenario, trajectory, horizon, integrator (and its substeps per
            control period) and initial state
            (:class:`RolloutSpec`); keyword ``changes`` replace fields of it (or of the
            default, the paper's experiment), e.g. ``simulate(ctrl, T=3.0, batch=50)``.
        batch: number of robots B; every robot has its own controller state.
        record: keep the time series (``q``, ``qd``, ``tau``, ``error``, ``y_hat`` …,
            ``[B, S, n]``); ``False`` keeps only the RMSE/objective accumulators.
        compile: the backend. ``False``: the eager reference loop. ``True``: the compiled loop
            (``torch.compile`` of :func:`run_steps` or :func:`run_loop`, the same functions),
            falling back to eager with one warning if it cannot be compiled. ``"auto"``
            (default): compiled when the rollout's work (robots, steps, plant stages, joints,
            gradient) reaches a fixed threshold, else eager — never by timing, so a
            configuration takes the same path in every run
            (:func:`arnac_torch.sim.compiled.wants_compile`). Gradients flow through either
            backend when the controller is differentiable or ``q0`` requires grad.
        progress: called with the number of samples done, every ``progress_every`` samples.

    Returns:
        a :class:`Rollout`; ``rollout.backend`` says which path ran.

    >>> import torch
    >>> from arnac_torch import PD, simulate
    >>> with torch.no_grad():  # the paper's scenario for 0.5 s, 4 robots, PD at its gains
    ...     run = simulate(PD(), T=0.5, batch=4, compile=False)
    >>> run.rmse.shape, run.q.shape, bool(run.diverged.any())  # [B, n], [B, S, n]
    (torch.Size([4, 2]), torch.Size([4, 501, 2]), False)
    >>> [round(v, 4) for v in run.rmse[0].tolist()]
    [0.0775, 0.0629]
    """
    with rollout_threads():
        return _simulate(
            controller, spec, batch, record, compile, progress, progress_every, changes
        )


#: Run the eager steps of a rollout that nothing differentiates (``torch.no_grad()``, or no
#: tensor of it requires grad) under ``torch.inference_mode()``: ATen then skips the version
#: counters and autograd's dispatch of each of a step's hundreds of tiny operations. The same
#: kernels, so the same numbers; the Panda's eager single-robot rollouts ran 1.17-1.25x faster
#: (measured side by side, pd/ctc/nnbc). What a rollout returns is made of normal tensors.
INFERENCE_MODE = True


def _normal_tensors(state: LoopState) -> LoopState:
    """``state`` as normal tensors (clones): inference tensors cannot be saved for backward nor
    updated in place outside inference mode."""
    q, qd, ctrl, *rest = (
        tuple(x.clone() for x in v) if isinstance(v, tuple) else v.clone() for v in state
    )
    return LoopState(q, qd, ctrl, *rest)


#: Intra-op threads while a rollout runs (None: leave torch's setting). A closed loop is
#: thousands of operations on tiny tensors ([B, n], [B, r]); with two threads ATen's OpenMP
#: regions cost more than they give: the two-link nnbc eager loop ran 250 control periods/s at
#: B = 50 with 2 threads and 1 200 with 1 (B = 1: 720 against 1 350), side by side in one
#: process on the 2-core machine, shared with other work. The compiled kernels are
#: single-threaded already (compiled.INDUCTOR_OPTIONS); run rollouts in parallel (processes, Ray
#: cells) to use more cores.
ROLLOUT_THREADS: int | None = 1


@contextmanager
def rollout_threads():
    """Run the block with :data:`ROLLOUT_THREADS` intra-op threads, then restore torch's."""
    previous = torch.get_num_threads()
    if ROLLOUT_THREADS is None or previous == ROLLOUT_THREADS:
        yield
        return
    torch.set_num_threads(ROLLOUT_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _simulate(controller, spec, batch, record, compile, progress, progress_every, changes):
    from . import compiled

    spec = (spec or RolloutSpec()).replace(**changes) if changes else (spec or RolloutSpec())
    spec.validate()
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    robot, dof, steps = spec.robot, spec.robot.dof, spec.steps
    if isinstance(controller, Controller):
        controller.check_dof(dof)
    _move(controller, spec.dtype, spec.device)
    times, inputs = time_series(spec, batch)
    delay = spec.scenario.delay
    state = LoopState(
        q=_initial(spec.q0, batch, dof, spec.dtype, spec.device, "q0"),
        qd=_initial(spec.qd0, batch, dof, spec.dtype, spec.device, "qd0"),
        controller=controller.init_state(batch, spec.dtype, spec.device),
        alive=torch.ones(batch, dtype=torch.bool, device=spec.device),
        diverged_at=torch.full((batch,), math.inf, dtype=spec.dtype, device=spec.device),
        squared_error=torch.zeros(batch, dof, dtype=spec.dtype, device=spec.device),
        pending=torch.zeros(batch, delay, dof, dtype=spec.dtype, device=spec.device),
    )
    engine = spec.engine  # an external plant steps in its own code: eagerly
    adaptive = spec.tolerance is not None  # data-dependent steps: eagerly
    if adaptive and compile is True:
        raise ValueError(
            "compile=True cannot run adaptive plant steps (spec.tolerance: the number of steps "
            "depends on the state); use compile=False or 'auto'"
        )
    plan = compiled.plan(
        compile if engine is None and not adaptive else False,
        rollout_work(controller, spec, batch, record), spec.device,
    )  # fmt: skip
    if engine is not None:
        integrate = engine.integrator(spec, batch)
    elif adaptive:
        integrate = adaptive_plant_step(spec.integrator, spec.substeps, float(spec.tolerance))
    else:
        integrate = plant_step(spec.integrator, spec.substeps, plan.loop_stages)
    seen = (
        sensors(spec.scenario.quantisation, dof, spec.dtype, spec.device)
        if spec.scenario.sensing
        else None
    )
    lag = spec.scenario.lags(batch, spec.device)
    loop = ClosedLoop(
        controller, robot, integrate, spec.scenario.friction, spec.divergence_limit, spec.dt,
        seen, lag,
    )  # fmt: skip
    runner = compiled.Runner(plan, compiled.key(controller, spec, plan), run_steps, run_loop)
    # Eager steps that nothing differentiates run under inference mode (see INFERENCE_MODE);
    # the compiled calls do not (their graphs and guards are those of normal tensors).
    lean = INFERENCE_MODE and not needs_grad(controller, spec)
    traces: list[Trace] = []
    reported = 0

    def report(samples_done: int) -> None:
        nonlocal reported
        while progress is not None and samples_done - reported >= progress_every:
            progress(progress_every)
            reported += progress_every

    done = 0
    while done < steps:
        k = runner.periods(steps - done, None if progress is None else progress_every)
        inference = lean and not runner.takes(k)
        with torch.inference_mode() if inference else nullcontext():
            series = StepInput(*(x[done : done + k] for x in inputs))
            state, trace = runner(loop, state, series, record)
        if inference and (not runner.runs_eagerly or done + k >= steps):
            state = _normal_tensors(state)  # for the compiled calls, and what is returned
        if record:
            traces.append(trace)
        done += k
        report(done)
    # The last sample, at t = T: measure (and record τ), do not integrate.
    last = inputs.at(steps)
    q_seen, qd_seen = state.q, state.qd
    if seen is not None:
        q_seen, qd_seen = measure(state.q, state.qd, last.sensor_noise, seen)
    tau, _, y_hat = controller.step(state.controller, q_seen, qd_seen, last.reference, spec.dt)
    tau = torch.clamp(tau, -last.torque_limit, last.torque_limit)
    if delay:  # what the plant would get over [T, T + dt): the oldest pending torque
        tau = delayed_torque(state.pending, tau, lag)[0]
    e = last.reference[..., 0, :] - state.q
    squared_error = state.squared_error + e * e
    report(steps + 1)
    if progress is not None and reported < steps + 1:
        progress(steps + 1 - reported)

    mean_sq = squared_error / (steps + 1)
    inf = torch.full_like(mean_sq, math.inf)
    result = Rollout(
        times=times,
        rmse=torch.where(state.alive[:, None], mean_sq.sqrt(), inf),
        objective=torch.where(state.alive, 0.5 * mean_sq.sum(-1), inf[:, 0]),
        diverged_at=state.diverged_at,
        backend=runner.used,
    )
    if record:
        final = Trace(state.q[:, None], state.qd[:, None], tau[:, None], None)
        if y_hat is not None:
            final = final._replace(y_hat=y_hat[:, None])
        if seen is not None:
            final = final._replace(q_measured=q_seen[:, None], qd_measured=qd_seen[:, None])
        traces.append(final)
        result.reference = inputs.reference[None, :, 0].expand(batch, -1, -1, -1)
        result.q = torch.cat([t.q for t in traces], 1)
        result.qd = torch.cat([t.qd for t in traces], 1)
        result.tau = torch.cat([t.tau for t in traces], 1)
        result.error = result.reference[..., 0, :] - result.q
        if seen is not None:
            result.q_measured = torch.cat([t.q_measured for t in traces], 1)
            result.qd_measured = torch.cat([t.qd_measured for t in traces], 1)
        if y_hat is not None:
            result.y_hat = torch.cat([t.y_hat for t in traces], 1)
            lam = controller.lam  # [n], or [B, n] for a population of gains: over [B, S, n]
            with torch.no_grad():
                result.y_true = true_nonlinearity(
                    robot,
                    spec.scenario,
                    lam[:, None] if lam.dim() == 2 else lam,
                    result.q,
                    result.qd,
                    result.reference,
                    inputs.payload.movedim(0, -1),  # [S]; a batch of draws': [B, S]
                )
    return result
