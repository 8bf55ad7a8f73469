"""The fast path of simulate() (arnac_torch._compiled) against the eager loop.

Horizon 0.3 s: long enough to cover the transient from q(0) = (0.6, 0.4) onto the reference,
many sign flips of the friction and robust terms and the first adaptation of Ŵ, short enough
that rounding differences (~1e-16 per step: the two paths evaluate the same operations in the
same order, but libm and ATen's vectorised exp/sin/cos may differ in the last bit) are not
amplified by the sgn-term chatter of the later sliding regime. The paths agree to ~1e-13 there,
so 1e-10 is a fair bound.
"""

from __future__ import annotations

import math

import pytest
import torch

from arnac_torch import (
    PD,
    RBFNN,
    AdaptiveRBF,
    ComputedTorque,
    Scenario,
    TwoLinkArm,
    _compiled,
    simulate,
)
from arnac_torch.simulation import _use_fast_path

TOL = 1e-10
T = 0.3
FIELDS = ("q", "qd", "tau", "error", "y_hat", "y_true", "rmse", "objective")

pytestmark = pytest.mark.skipif(
    _compiled.native_kernel(torch.float64) is None, reason="no C compiler for the native path"
)


def _pair(make, batch, **kw):
    with torch.no_grad():
        eager = simulate(make(), batch=batch, T=T, compile=False, **kw)
        fast = simulate(make(), batch=batch, T=T, compile=True, **kw)
    return eager, fast


def _assert_close(eager, fast):
    for name in FIELDS:
        a, b = getattr(eager, name), getattr(fast, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert a.shape == b.shape, name
            diff = (a - b).abs().max().item()
            assert diff <= TOL, f"{name}: {diff}"
    assert torch.equal(eager.diverged_at, fast.diverged_at)


def _nnbc(batch, population=True, seed=0):
    def make():
        gen = torch.Generator().manual_seed(seed)
        net = RBFNN.random(population=batch if population else None, generator=gen)
        return AdaptiveRBF(net)

    return make


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_nnbc_population_matches_eager(integrator):
    _assert_close(*_pair(_nnbc(6), 6, integrator=integrator))


def test_nnbc_shared_network_matches_eager():
    _assert_close(*_pair(_nnbc(4, population=False), 4))


@pytest.mark.parametrize("controller", [ComputedTorque, PD])
def test_ctc_and_pd_match_eager(controller):
    _assert_close(*_pair(controller, 3))
    _assert_close(*_pair(controller, 2, integrator="euler", scenario=Scenario.nominal()))


def test_paper_events_are_applied():
    """Mass change and disturbance on the fast path (moved early to keep the horizon short)."""
    with torch.no_grad():
        kw = dict(T=0.2, batch=2, scenario=Scenario(mass_change_time=0.1, disturbance_time=0.15))
        _assert_close(simulate(PD(), compile=False, **kw), simulate(PD(), compile=True, **kw))


def test_record_false_matches_eager():
    with torch.no_grad():
        eager = simulate(_nnbc(5)(), batch=5, T=T, compile=False, record=False)
        fast = simulate(_nnbc(5)(), batch=5, T=T, compile=True, record=False)
    assert fast.q is None and fast.y_hat is None
    assert (eager.rmse - fast.rmse).abs().max() <= TOL
    assert (eager.objective - fast.objective).abs().max() <= TOL


def test_divergence_flagged_identically():
    def make():
        net = _nnbc(5)().rbf
        with torch.no_grad():
            net.widths[2] = 1e3  # φ ≈ 1 for every unit of molecule 2 ...
            net.weights[2] = 1e7  # ... and an absurd torque
        return AdaptiveRBF(net)

    eager, fast = _pair(make, 5)
    assert torch.equal(eager.diverged_at, fast.diverged_at)
    assert math.isfinite(fast.diverged_at[2]) and not fast.diverged[[0, 1, 3, 4]].any()
    assert math.isinf(fast.rmse[2, 0]) and math.isinf(fast.objective[2])
    k = round(fast.diverged_at[2].item() / 1e-3)
    assert (fast.q[2, k:] == 0).all() and (fast.qd[2, k:] == 0).all()
    keep = [0, 1, 3, 4]
    for name in ("q", "qd", "tau", "y_hat"):
        assert (getattr(eager, name)[keep] - getattr(fast, name)[keep]).abs().max() <= TOL
        a, b = getattr(eager, name)[2], getattr(fast, name)[2]  # huge values: relative
        assert ((a - b).abs() <= TOL * (1 + a.abs())).all()


def test_auto_uses_eager_when_gradients_are_needed():
    net = RBFNN.random(population=2, generator=torch.Generator().manual_seed(0))
    ctrl = AdaptiveRBF(net, differentiable=True)
    args = (
        ctrl,
        TwoLinkArm(),
        Scenario(),
        "rk4",
        1e-3,
        1e3,
        False,
        16,
        2,
        300,
        torch.float64,
        "cpu",
    )
    assert _use_fast_path("auto", *args, (0.6, 0.4), (0.0, 0.0)) is None
    with torch.no_grad():
        assert _use_fast_path("auto", *args, (0.6, 0.4), (0.0, 0.0))[0] == "native"
    result = simulate(ctrl, batch=2, T=0.02, record=False)  # auto: eager, differentiable
    result.objective.sum().backward()
    assert net.centres.grad is not None and net.centres.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="gradients"):
        simulate(ctrl, batch=2, T=0.02, compile="native")


def test_compiled_autograd_step_matches_eager_gradients():
    """compile=True with gradients: the eager loop with a torch.compile'd step, same J and ∂J."""
    grads = {}
    for mode in (False, True):
        net = RBFNN.random(population=2, generator=torch.Generator().manual_seed(3))
        ctrl = AdaptiveRBF(net, differentiable=True)
        j = simulate(ctrl, batch=2, T=0.05, record=False, compile=mode).objective
        j.sum().backward()
        grads[mode] = (j.detach(), net.widths.grad, net.centres.grad, net.weights.grad)
    for eager, compiled in zip(grads[False], grads[True], strict=True):
        torch.testing.assert_close(compiled, eager, rtol=1e-10, atol=1e-12)


def test_auto_takes_the_fast_path_without_grad():
    with torch.no_grad():
        assert (
            _use_fast_path(
                "auto",
                PD(),
                TwoLinkArm(),
                Scenario(),
                "rk4",
                1e-3,
                1e3,
                True,
                16,
                1,
                10,
                torch.float64,
                "cpu",
                (0.6, 0.4),
                (0.0, 0.0),
            )[0]
            == "native"
        )


def test_progress_counts_match():
    for compile in (False, True):
        seen = []
        with torch.no_grad():
            simulate(
                PD(), T=0.25, batch=2, compile=compile, progress=seen.append, progress_every=60
            )
        assert seen == [60, 60, 60, 60, 11], (compile, seen)


def test_inductor_backend_matches_eager():
    """The device-generic torch.compile backend (used off CPU), on a small PD chunk."""
    with torch.no_grad():
        kw = dict(T=0.05, batch=3)
        eager = simulate(PD(), compile=False, **kw)
        fast = simulate(PD(), compile="inductor", chunk=4, **kw)
    _assert_close(eager, fast)


def test_non_contiguous_initial_state_is_read_row_by_row():
    """A per-robot q0 given as a transposed (non-contiguous) tensor: same start on every path."""
    q0 = torch.tensor([[0.6, 0.5, 0.4], [0.4, 0.3, 0.2]], dtype=torch.float64).T
    assert not q0.is_contiguous()
    runs = {}
    for mode in (False, "auto"):
        with torch.no_grad():
            runs[mode] = simulate(PD(), batch=3, T=0.05, q0=q0, compile=mode)
    assert torch.equal(runs[False].q[:, 0], q0)
    torch.testing.assert_close(runs["auto"].q, runs[False].q, rtol=0, atol=1e-12)


def test_without_a_compiler_auto_falls_back_to_the_eager_loop(monkeypatch):
    from arnac_torch import _compiled, simulation

    monkeypatch.setattr(_compiled, "cpu_compiler_available", lambda: False)
    monkeypatch.setattr(_compiled, "native_kernel", lambda dtype: None)
    ctrl = AdaptiveRBF(RBFNN.random(population=2, generator=torch.Generator().manual_seed(0)))
    args = (ctrl, TwoLinkArm(), Scenario(), "rk4", 1e-3, 1e3, False, 16, 400, 2000)
    with torch.no_grad():
        assert _use_fast_path("auto", *args, torch.float64, "cpu", (0.6, 0.4), (0, 0)) is None
    ctrl.differentiable = True
    step = simulation._differentiable_step("auto", ctrl, (0.6, 0.4), (0, 0), 3000, "cpu")
    assert step is simulation._closed_loop_step
