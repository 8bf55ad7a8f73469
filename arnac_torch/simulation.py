"""Batched closed-loop rollout (SPEC §2) and the RMSE of eq. 31.

Per control step k (t_k = k·dt): read the state, compute τ_k, hold it over the step
(zero-order hold), integrate the plant over [t_k, t_k + dt] with RK4 (or semi-implicit Euler),
and let the controller advance its own state (the eq. 22 Euler update). Samples are taken at
t = 0, dt, …, T (T/dt + 1 of them).

A batch of B robots is one set of tensors ``[B, ...]``; elements never interact, so a diverging
robot is flagged at its time of divergence, its state is zeroed from then on, and the others are
untouched.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from . import _compiled
from .controllers import Controller, tracking_errors
from .dynamics import Scenario, TwoLinkArm
from .trajectory import Trajectory, paper_trajectory

PAPER_Q0 = (0.6, 0.4)  # Table 1


def rk4_step(arm, q, qd, tau, m2, disturbance, dt, friction):
    """Classic RK4 over one step with τ held; ``disturbance [3, 2]`` is u at t, t+dt/2, t+dt."""
    half = 0.5 * dt

    def accel(q_, qd_, u):
        return arm.forward_dynamics(q_, qd_, tau, m2, u, friction)

    a1 = accel(q, qd, disturbance[0])
    v2 = qd + half * a1
    a2 = accel(q + half * qd, v2, disturbance[1])
    v3 = qd + half * a2
    a3 = accel(q + half * v2, v3, disturbance[1])
    v4 = qd + dt * a3
    a4 = accel(q + dt * v3, v4, disturbance[2])
    sixth = dt / 6.0
    q_next = q + sixth * (qd + 2 * v2 + 2 * v3 + v4)
    qd_next = qd + sixth * (a1 + 2 * a2 + 2 * a3 + a4)
    return q_next, qd_next


def semi_implicit_euler_step(arm, q, qd, tau, m2, disturbance, dt, friction):
    """Symplectic Euler: velocity first, then position with the new velocity."""
    qd_next = qd + dt * arm.forward_dynamics(q, qd, tau, m2, disturbance[0], friction)
    return q + dt * qd_next, qd_next


INTEGRATORS: dict[str, Callable] = {"rk4": rk4_step, "euler": semi_implicit_euler_step}


def _integrator(name: str) -> Callable:
    try:
        return INTEGRATORS[name]
    except KeyError:
        raise ValueError(
            f"unknown integrator {name!r}; valid names: {', '.join(INTEGRATORS)}"
        ) from None


@dataclass
class Rollout:
    """What a rollout returns. ``S = T/dt + 1`` samples; recorded arrays are ``[B, S, 2]``.

    ``diverged_at [B]`` is the time the element left the envelope (``inf`` if never); for such
    an element ``rmse`` and ``objective`` are ``inf``.
    """

    times: Tensor  # [S]
    rmse: Tensor  # [B, 2], eq. 31
    objective: Tensor  # [B], mean over samples of ‖ε‖²/2 (SPEC §4)
    diverged_at: Tensor  # [B]
    reference: Tensor | None = None  # [S, 3, 2]
    q: Tensor | None = None
    qd: Tensor | None = None
    tau: Tensor | None = None
    error: Tensor | None = None
    y_hat: Tensor | None = None  # network estimate (adaptive controllers only)
    y_true: Tensor | None = None  # y(ϑ) of eq. 12 on the true plant (adaptive controllers only)

    @property
    def diverged(self) -> Tensor:
        return torch.isfinite(self.diverged_at)

    def running_rmse(self) -> Tensor:
        """RMSE over the samples so far, ``[B, S, 2]`` (what TensorBoard plots)."""
        count = torch.arange(1, self.times.numel() + 1, dtype=self.error.dtype)
        return (self.error.square().cumsum(1) / count[:, None]).sqrt()


def rmse(error: Tensor, dim: int = -2) -> Tensor:
    """Eq. 31: sqrt of the mean squared error over the sample dimension ``dim``."""
    return error.square().mean(dim).sqrt()


def true_nonlinearity(arm, scenario, lam, q, qd, reference, m2):
    """y(ϑ) of eq. 12 on the true plant: M(q̈_d + Λε̇) + C(q̇_d + Λε) + G + F. ``[..., 2]``."""
    e, ed = tracking_errors(q, qd, reference)
    inertial = (arm.mass_matrix(q, m2) @ (reference[..., 2, :] + lam * ed)[..., None])[..., 0]
    coriolis = (arm.coriolis(q, qd, m2) @ (reference[..., 1, :] + lam * e)[..., None])[..., 0]
    y = inertial + coriolis + arm.gravity(q, m2)
    return y + arm.friction(qd) if scenario.friction else y


def _closed_loop_step(
    controller, arm, integrate, friction, limit, dt, carry, ref_k, m2_k, u_k, t_k
):
    """One control period for the whole batch.

    ``carry`` = (q, qd, ctrl_state, alive, diverged_at, sq_err).
    """
    q, qd, state, alive, diverged_at, sq_err = carry
    tau, state, y_hat = controller.step(state, q, qd, ref_k, dt)
    e = ref_k[..., 0, :] - q
    sq_err = sq_err + e * e
    q, qd = integrate(arm, q, qd, tau, m2_k, u_k, dt, friction)
    # NaN fails every comparison, so non-finite states count as outside the envelope.
    inside = (q.abs() <= limit).all(-1) & (qd.abs() <= limit).all(-1)
    diverged_at = torch.where(alive & ~inside, t_k + dt, diverged_at)
    alive = alive & inside
    q = torch.where(alive[:, None], q, 0.0)
    qd = torch.where(alive[:, None], qd, 0.0)
    state = tuple(torch.where(alive.reshape(-1, *(1,) * (s.dim() - 1)), s, 0.0) for s in state)
    return (q, qd, state, alive, diverged_at, sq_err), tau, y_hat


def simulate(
    controller: Controller,
    *,
    arm: TwoLinkArm | None = None,
    scenario: Scenario | None = None,
    trajectory: Trajectory | None = None,
    T: float = 10.0,
    dt: float = 1e-3,
    batch: int = 1,
    integrator: str = "rk4",
    q0: tuple[float, float] | Tensor = PAPER_Q0,
    qd0: tuple[float, float] | Tensor = (0.0, 0.0),
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    record: bool = True,
    divergence_limit: float = 1e3,
    progress: Callable[[int], None] | None = None,
    progress_every: int = 500,
    compile: bool | str = "auto",
    chunk: int | None = None,
) -> Rollout:
    """Run ``batch`` robots under ``controller`` for ``T`` seconds (SPEC §2).

    ``record=False`` keeps only the RMSE/objective accumulators (for thousands of molecules).
    ``progress(n)`` is called with the number of steps done every ``progress_every`` steps.
    The controller is moved to ``dtype``/``device`` in place.

    ``compile`` selects the fast path (:mod:`arnac_torch._compiled`: chunks of ``chunk`` steps,
    default 16, fused by ``torch.compile``; same results to rounding): ``True`` forces it,
    ``False`` forces the eager loop, ``"auto"`` (default) uses it when no gradient is needed
    (not ``torch.is_grad_enabled()`` with a ``differentiable`` controller or ``q0``/``qd0``
    requiring grad), the controller is a built-in one (``ctc``/``pd``/``AdaptiveRBF``), and
    either this configuration is already compiled in this process or the job is big enough to
    pay for compiling it (``batch * steps >= 50_000`` and ``steps >= 500``). The fast path runs
    without autograd: its outputs carry no graph.
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if not dt <= T:
        raise ValueError(f"T must be >= dt, got T={T}, dt={dt}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    integrate = _integrator(integrator)
    arm = arm or TwoLinkArm()
    scenario = scenario or Scenario()
    trajectory = trajectory or paper_trajectory()
    steps = round(T / dt)
    if not math.isclose(steps * dt, T, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"T={T} is not a whole number of steps dt={dt}")
    controller.to(device=device, dtype=dtype)
    if chunk is None:
        chunk = _compiled.DEFAULT_CHUNK
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    fast = _use_fast_path(
        compile,
        controller,
        arm,
        scenario,
        integrator,
        dt,
        divergence_limit,
        record,
        chunk,
        batch,
        steps,
        dtype,
        device,
        q0,
        qd0,
    )

    step_fn = _differentiable_step(compile, controller, q0, qd0, steps, device)

    # Everything that depends on time alone is computed once, for the whole horizon.
    times = torch.arange(steps + 1, dtype=dtype, device=device) * dt
    reference = trajectory(times)  # [S, 3, 2]
    tip_mass = scenario.tip_mass(arm, times)  # [S]
    stage_times = times[:-1, None] + torch.tensor([0.0, 0.5, 1.0], dtype=dtype, device=device) * dt
    disturbance = scenario.disturbance(stage_times, times[:-1, None].expand_as(stage_times))

    def as_state(v):  # contiguous rows: the native kernel reads [B, 2] row-major
        return torch.as_tensor(v, dtype=dtype, device=device).expand(batch, 2).contiguous().clone()

    carry = (
        as_state(q0),
        as_state(qd0),
        controller.init_state(batch, dtype, device),
        torch.ones(batch, dtype=torch.bool, device=device),
        torch.full((batch,), math.inf, dtype=dtype, device=device),
        torch.zeros(batch, 2, dtype=dtype, device=device),
    )
    if record:
        recorded = {
            k: torch.empty(batch, steps + 1, 2, dtype=dtype, device=device)
            for k in ("q", "qd", "tau", "y_hat")
        }
    has_estimate = False
    if fast is not None and fast[0] == "native":
        with torch.no_grad():
            q, qd, _, alive, diverged_at, sq_err = carry
            series = _compiled.pack_series(reference, tip_mass, disturbance, times, final=True)
            _compiled.run_native(
                fast[1],
                controller,
                (q, qd, alive, diverged_at, sq_err),
                series,
                steps,
                recorded if record else None,
                progress,
                progress_every,
            )
            carry = (q, qd, (), alive, diverged_at, sq_err)
            has_estimate = fast[1].kind == "nnbc"
    elif fast is not None:
        with torch.no_grad():
            carry, has_estimate = _run_fast(
                fast[1],
                controller,
                carry,
                reference,
                tip_mass,
                disturbance,
                times,
                steps,
                batch,
                dtype,
                device,
                recorded if record else None,
                progress,
                progress_every,
            )
    for k in range(steps + 1 if fast is None else 0):
        ref_k = reference[k : k + 1]
        if record:
            recorded["q"][:, k] = carry[0]
            recorded["qd"][:, k] = carry[1]
        if k == steps:  # last sample: measure, do not integrate
            tau, _, y_hat = controller.step(carry[2], carry[0], carry[1], ref_k, dt)
            e = ref_k[..., 0, :] - carry[0]
            carry = (*carry[:5], carry[5] + e * e)
        else:
            carry, tau, y_hat = step_fn(
                controller,
                arm,
                integrate,
                scenario.friction,
                divergence_limit,
                dt,
                carry,
                ref_k,
                tip_mass[k],
                disturbance[k],
                times[k],
            )
        if record:
            recorded["tau"][:, k] = tau
            if y_hat is not None:
                has_estimate = True
                recorded["y_hat"][:, k] = y_hat
        if progress is not None and (k + 1) % progress_every == 0:
            progress(progress_every)
    if progress is not None and (steps + 1) % progress_every:
        progress((steps + 1) % progress_every)

    _, _, _, alive, diverged_at, sq_err = carry
    mean_sq = sq_err / (steps + 1)
    inf = torch.full_like(mean_sq, math.inf)
    result = Rollout(
        times=times,
        rmse=torch.where(alive[:, None], mean_sq.sqrt(), inf),
        objective=torch.where(alive, 0.5 * mean_sq.sum(-1), inf[:, 0]),
        diverged_at=diverged_at,
    )
    if record:
        result.reference = reference
        result.q, result.qd, result.tau = recorded["q"], recorded["qd"], recorded["tau"]
        result.error = reference[:, 0] - result.q
        if has_estimate:
            result.y_hat = recorded["y_hat"]
            result.y_true = true_nonlinearity(
                arm, scenario, controller.lam, result.q, result.qd, reference, tip_mass
            )
    return result


#: Back-propagation through the rollout (the gradient baseline) runs the eager loop, whose
#: per-step work is then one ``torch.compile``d forward/backward pair instead of ~300 autograd
#: nodes: 6-10x faster (17 s -> 1.7 s per Adam step on the paper's pretraining). Compiling
#: costs seconds (cached on disk by inductor), so "auto" uses it
#: only for horizons of at least this many steps (a pretraining run repeats its rollout).
DIFFERENTIABLE_COMPILE_MIN_STEPS = 1000
_compiled_step = None


def _differentiable_step(compile, controller, q0, qd0, steps: int, device):
    """The per-step function of the eager loop: compiled when gradients flow and it pays."""
    global _compiled_step
    wanted = (
        compile is True
        or compile == "inductor"
        or (compile == "auto" and steps >= DIFFERENTIABLE_COMPILE_MIN_STEPS)
    )
    if not (wanted and _needs_grad(controller, q0, qd0)):
        return _closed_loop_step
    on_cpu = torch.device(device).type == "cpu"
    if compile == "auto" and on_cpu and not _compiled.cpu_compiler_available():
        return _closed_loop_step
    if _compiled_step is None:
        # Inner dimensions of size 2 make inductor's vector code masked and slow: scalar loops.
        _compiled_step = torch.compile(
            _closed_loop_step, fullgraph=True, dynamic=False, options={"cpp.simdlen": 1}
        )
    return _compiled_step


def _needs_grad(controller, q0, qd0) -> bool:
    if not torch.is_grad_enabled():
        return False
    if getattr(controller, "differentiable", False):
        return True
    return any(isinstance(v, Tensor) and v.requires_grad for v in (q0, qd0))


def _use_fast_path(
    compile,
    controller,
    arm,
    scenario,
    integrator,
    dt,
    limit,
    record,
    chunk,
    batch,
    steps,
    dtype,
    device,
    q0,
    qd0,
):
    """``(backend, plan)`` of the fast path to run (backend ``"native"`` or ``"inductor"``), or
    ``None`` for the eager loop."""
    if compile not in (True, False, "auto", "native", "inductor"):
        raise ValueError(
            f"compile must be True, False, 'auto', 'native' or 'inductor', got {compile!r}"
        )
    if compile is False:
        return None
    forced = compile is not True and compile != "auto"
    if not _compiled.supported(controller):
        if compile != "auto":
            raise ValueError(
                f"compile={compile!r}: no fast path for controller {type(controller).__name__} "
                "(supported: ComputedTorque, PD, AdaptiveRBF)"
            )
        return None
    if _needs_grad(controller, q0, qd0):
        if compile == "native":
            raise ValueError(
                "compile='native': the native kernel does not track gradients; run under "
                "torch.no_grad() or use compile=False / True / 'auto' for a differentiable rollout"
            )
        return None  # the eager loop, with a compiled autograd step (_differentiable_step)
    plan = _compiled.make_plan(controller, arm, scenario, integrator, dt, limit, record, chunk)
    native_ok = _compiled.native_supported(controller, device, dtype)
    if compile == "native" or (not forced and native_ok):
        if native_ok and _compiled.native_kernel(dtype) is not None:
            return "native", plan
        if compile == "native":
            raise ValueError(
                "compile='native': needs a CPU float64/float32 rollout, an RBFNN with at most "
                f"{_compiled.NATIVE_MAX_HIDDEN} hidden units and a working C compiler"
            )
    if compile != "auto":
        return "inductor", plan
    device_type = torch.device(device).type
    if device_type == "cpu" and not _compiled.cpu_compiler_available():
        return None  # inductor needs a C++ compiler on the CPU: the eager loop it is
    if steps >= chunk and (
        _compiled.is_compiled(plan, device_type, dtype) or steps >= _compiled.steps_for_auto(batch)
    ):
        return "inductor", plan
    return None


def _run_fast(
    plan,
    controller,
    carry,
    reference,
    tip_mass,
    disturbance,
    times,
    steps,
    batch,
    dtype,
    device,
    recorded,
    progress,
    progress_every,
):
    """The rollout loop of :func:`simulate` on the fast path; returns (carry, has_estimate)."""
    q, qd, _, alive, diverged_at, sq_err = carry
    soa, net = _compiled.initial_carry(
        controller, q, qd, alive, diverged_at, sq_err, batch, dtype, device
    )
    fn = _compiled.compiled_chunk(plan, torch.device(device).type, dtype)
    K = plan.chunk
    done = 0  # samples whose step has run (progress counts samples)

    def report(n_before, n_after):
        if progress is not None:
            for _ in range(n_after // progress_every - n_before // progress_every):
                progress(progress_every)

    def store(k0, rec):
        if recorded is None or not rec:
            return
        n = rec[0].shape[0]
        for name, (a, b) in (("q", (0, 1)), ("qd", (2, 3)), ("tau", (4, 5)), ("y_hat", (6, 7))):
            if b < len(rec):
                recorded[name][:, k0 : k0 + n] = torch.stack((rec[a], rec[b]), -1).transpose(0, 1)

    series = _compiled.pack_series(reference, tip_mass, disturbance, times)
    full = steps // K
    chunks = series[: full * K].reshape(full, K, series.shape[-1]).unbind(0)
    for i, part in enumerate(chunks):
        if i == 0:
            _compiled.mark_batch_dynamic((soa, net), batch)
        soa, rec = fn(soa, net, part)
        store(i * K, rec)
        report(done, done + K)
        done += K
    if full * K < steps:  # the last, partial chunk: the same maths, eagerly
        soa, rec = _compiled.run_chunk(plan, soa, net, series[full * K :])
        store(full * K, rec)
        report(done, steps)
        done = steps
    tau1, tau2, y1, y2, soa = _compiled.measure(plan, soa, net, reference[steps])
    if recorded is not None:
        recorded["q"][:, steps] = torch.stack((soa[0], soa[1]), -1)
        recorded["qd"][:, steps] = torch.stack((soa[2], soa[3]), -1)
        recorded["tau"][:, steps] = torch.stack((tau1, tau2), -1)
        if y1 is not None:
            recorded["y_hat"][:, steps] = torch.stack((y1, y2), -1)
    report(done, done + 1)
    q1, q2, qd1, qd2, _, _, alive, diverged_at, s1, s2 = soa
    carry = (
        torch.stack((q1, q2), -1),
        torch.stack((qd1, qd2), -1),
        (),
        alive,
        diverged_at,
        torch.stack((s1, s2), -1),
    )
    return carry, plan.kind == "nnbc"
