"""The compiled rollout (arnac_torch.sim.compiled) is the eager reference loop, compiled.

Every test compares ``simulate(compile=True)`` with ``simulate(compile=False)`` on the same
inputs: equal to 1e-10 (float64) for every controller, robot and integrator, and *following*
an edit of a control law or of the dynamics made in Python after the first compile. The
``auto`` rule is a function of the work alone (:func:`arnac_torch.sim.compiled.wants_compile`),
tested as such; no test patches the module's internals.
Compiling costs seconds per configuration, hence the ``slow`` marks; CI runs them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

from arnac_torch import (
    PD,
    RBFNN,
    AdaptiveRBF,
    ComputedTorque,
    Controller,
    RolloutSpec,
    Scenario,
    TwoLinkArm,
    simulate,
)
from arnac_torch.robots import RobotError, load_robot
from arnac_torch.sim.trajectory import auto_trajectory

pytestmark = pytest.mark.slow

TOL = 1e-10
#: events inside the short horizon, so that the payload and the disturbance are exercised
EVENTS = Scenario(payload_time=0.02, disturbance_time=0.03)


def _both(controller_factory, spec: RolloutSpec, batch: int = 3, record: bool = True):
    with torch.no_grad():
        eager = simulate(controller_factory(), spec, batch=batch, record=record, compile=False)
        fast = simulate(controller_factory(), spec, batch=batch, record=record, compile=True)
    assert eager.backend == "eager"
    assert fast.backend == "compiled"
    return eager, fast


def _assert_same(eager, fast):
    torch.testing.assert_close(fast.rmse, eager.rmse, rtol=0, atol=TOL)
    torch.testing.assert_close(fast.objective, eager.objective, rtol=0, atol=TOL)
    assert torch.equal(fast.diverged_at, eager.diverged_at)
    for name in ("q", "qd", "tau", "y_hat"):
        a, b = getattr(eager, name), getattr(fast, name)
        assert (a is None) == (b is None), name
        if a is not None:
            torch.testing.assert_close(b, a, rtol=0, atol=TOL * max(1.0, float(a.abs().max())))


def _network(dof: int, batch: int, seed: int = 0) -> RBFNN:
    return RBFNN.random(
        inputs=5 * dof,
        outputs=dof,
        population=batch,
        generator=torch.Generator().manual_seed(seed),
    )


TWO_LINK = RolloutSpec(scenario=EVENTS, T=0.05)


def _fresh_process(monkeypatch, cache_dir) -> None:
    """A new process, as far as torch.compile knows: inductor's cache in ``cache_dir``, no
    graphs in memory."""
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(cache_dir))
    torch.compiler.reset()


@pytest.mark.parametrize(
    "name, factory",
    [
        ("ctc", lambda: ComputedTorque(model=TwoLinkArm())),
        ("pd", lambda: PD()),
        ("nnbc", lambda: AdaptiveRBF(_network(2, 3))),
    ],
)
def test_two_link_compiled_equals_eager(name, factory):
    _assert_same(*_both(factory, TWO_LINK))


def test_two_link_euler_and_no_record():
    spec = TWO_LINK.replace(integrator="euler")
    _assert_same(*_both(lambda: AdaptiveRBF(_network(2, 3)), spec, record=False))


def test_a_changed_float_gain_runs_the_compiled_loop():
    """Deployed tuned gains are Python floats (X, k_σ, k_u): a second value of them, once a
    loop is compiled, still compiles (a symbolic float inside the while loop failed to lower)
    and equals the eager loop; no warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for rate, k_sigma in ((20.0, 0.5), (13.0, 0.8)):
            law = lambda r=rate, s=k_sigma: AdaptiveRBF(  # noqa: E731
                _network(2, 1), adaptation_rate=r, k_sigma=s, k_u=s
            )
            _assert_same(*_both(law, TWO_LINK, batch=1, record=False))


@pytest.fixture(scope="module")
def panda_spec():
    try:
        robot = load_robot("panda", "panda_link8")
    except RobotError as exc:  # example-robot-data not installed: the skip says so
        pytest.skip(str(exc))
    trajectory = auto_trajectory(robot.joint_limits, getattr(robot, "velocity_limits", None))
    q0 = trajectory(torch.zeros((), dtype=torch.float64))[0] + 0.1
    scenario = Scenario(payload_time=0.01, disturbance_time=0.015, disturbance_amplitude=2.0)
    return RolloutSpec(robot=robot, scenario=scenario, trajectory=trajectory, q0=q0, T=0.02)


@pytest.mark.parametrize("name", ["ctc", "pd", "nnbc"])
def test_panda_compiled_equals_eager(name, panda_spec):
    robot = panda_spec.robot
    factories = {
        "ctc": lambda: ComputedTorque(40.0, 15.0, model=robot.without_friction()),
        "pd": lambda: PD(200.0, 20.0),
        "nnbc": lambda: AdaptiveRBF(_network(robot.dof, 2), lam=5.0, k=20.0),
    }
    _assert_same(*_both(factories[name], panda_spec, batch=2))


def test_an_edited_law_reaches_the_compiled_path(monkeypatch):
    """Edit AdaptiveRBF.step after a compile: the compiled rollout follows the new law."""
    factory = lambda: AdaptiveRBF(_network(2, 3))  # noqa: E731
    before_eager, before_fast = _both(factory, TWO_LINK)
    original = AdaptiveRBF.step

    def plus_one_newton_metre(self, state, q, qd, reference, dt):
        tau, state, y_hat = original(self, state, q, qd, reference, dt)
        return tau + 1.0, state, y_hat

    monkeypatch.setattr(AdaptiveRBF, "step", plus_one_newton_metre)
    after_eager, after_fast = _both(factory, TWO_LINK)
    _assert_same(after_eager, after_fast)
    moved = (after_fast.rmse - before_fast.rmse).abs().max()
    assert moved > 1e-6, "the compiled path kept the old law"
    torch.testing.assert_close(after_fast.tau[:, 0], before_eager.tau[:, 0] + 1.0)


def test_edited_dynamics_reach_the_compiled_path(monkeypatch):
    before = _both(PD, TWO_LINK)[1]
    original = TwoLinkArm.gravity

    def doubled(self, q, payload=None):
        return 2 * original(self, q, payload)

    monkeypatch.setattr(TwoLinkArm, "gravity", doubled)
    eager, fast = _both(PD, TWO_LINK)
    _assert_same(eager, fast)
    assert (fast.rmse - before.rmse).abs().max() > 1e-6


class SaturatedPD(Controller):
    """A user's law: PD with a torque limit (a subclass the package has never seen)."""

    def __init__(self, kp=300.0, kd=30.0, limit=50.0):
        super().__init__()
        self.register_buffer("kp", torch.tensor(kp))
        self.register_buffer("kd", torch.tensor(kd))
        self.limit = limit

    def step(self, state, q, qd, reference, dt):
        e, ed = reference[..., 0, :] - q, reference[..., 1, :] - qd
        return (self.kp * e + self.kd * ed).clamp(-self.limit, self.limit), state, None


def test_a_user_controller_is_compiled():
    _assert_same(*_both(SaturatedPD, TWO_LINK))


class Untraceable(Controller):
    """Reads a tensor value back into Python every step: cannot be one graph."""

    def step(self, state, q, qd, reference, dt):
        e = reference[..., 0, :] - q
        gain = 100.0 if float(e.abs().max()) > 0.1 else 200.0
        return gain * e, state, None


def test_untraceable_controller_warns_once_and_runs_eagerly():
    with torch.no_grad(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast = simulate(Untraceable(), TWO_LINK, batch=2, compile=True)
        again = simulate(Untraceable(), TWO_LINK, batch=2, compile=True)
        eager = simulate(Untraceable(), TWO_LINK, batch=2, compile=False)
    messages = [str(w.message) for w in caught if "compiled rollout" in str(w.message)]
    assert len(messages) == 1, messages
    assert "running the eager loop" in messages[0]
    assert fast.backend == again.backend == "eager"
    _assert_same(eager, fast)


def test_gradients_through_the_compiled_path_equal_eager():
    def grad(compile):
        net = _network(2, 2, seed=3)
        ctrl = AdaptiveRBF(net, differentiable=True)
        run = simulate(ctrl, TWO_LINK, batch=2, record=False, compile=compile)
        run.objective.sum().backward()
        return run.backend, [p.grad.clone() for p in (net.widths, net.centres, net.weights)]

    backend_e, eager = grad(False)
    backend_c, fast = grad(True)
    assert (backend_e, backend_c) == ("eager", "compiled")
    for a, b in zip(eager, fast, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12)


def test_without_a_compiler_the_package_warns_once_and_runs_eager(tmp_path):
    """No C++ compiler on the machine: one warning, the eager loop, the same numbers."""
    script = textwrap.dedent(
        """
        import warnings, torch
        from arnac_torch import PD, simulate
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with torch.no_grad():
                a = simulate(PD(), T=2.5, batch=2, compile="auto")
                b = simulate(PD(), T=2.5, batch=2, compile=True)
                c = simulate(PD(), T=2.5, batch=2, compile=False)
        notes = [str(w.message) for w in caught if "compiled rollout" in str(w.message)]
        print(len(notes), a.backend, b.backend, bool(torch.equal(a.rmse, c.rmse)))
        print(notes[0] if notes else "")
        """
    )
    env = {**os.environ, "CXX": str(tmp_path / "no-such-compiler")}
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr
    first, message = out.stdout.strip().splitlines()
    assert first == "1 eager eager True"
    assert "no C++ compiler" in message and "running the eager loop" in message


def test_the_fingerprint_ignores_torchs_own_classes(monkeypatch):
    """Dynamo patches ``nn.Module.__init__`` on its first compile; that is no edited law, and
    must not drop the graphs just compiled (it did: every process compiled its first
    configuration twice)."""
    from arnac_torch.sim.compiled import code_fingerprint

    controller, robot = AdaptiveRBF(_network(2, 2)), TwoLinkArm()
    before = code_fingerprint(controller, robot)
    original = torch.nn.Module.__init__

    def tagged(self, *args, **kwargs):
        original(self, *args, **kwargs)

    monkeypatch.setattr(torch.nn.Module, "__init__", tagged)
    assert code_fingerprint(controller, robot) == before


def test_auto_is_a_rule_on_the_work_alone():
    """compile="auto" compiles from AUTO_CALLS eager calls per two joints, an unrecorded
    rollout (an optimiser's objective) counting OBJECTIVE_REPEATS times: the paper's 10-s
    deployment, ACROA's 3-s populations and its gradient passes compile, quick.yaml's 0.5-s
    pretraining rollouts do not; a 7-joint arm needs 3.5 times the work (its 10-s deployment
    stays eager, its ACROA populations over 2 s compile); the same Work, the same plan."""
    from arnac_torch.sim.compiled import Plan, Work, plan, wants_compile

    deploy = Work(robots=1, steps=10_000, stages=4, joints=2, grad=False, record=True)
    acroa = Work(robots=240, steps=3000, stages=4, joints=2, grad=False, record=False)
    quick = Work(robots=20, steps=500, stages=4, joints=2, grad=False, record=False)
    grad = Work(robots=8, steps=3000, stages=4, joints=2, grad=True, record=False)
    grad_quick = Work(robots=4, steps=500, stages=4, joints=2, grad=True, record=False)
    panda = Work(robots=1, steps=10_000, stages=4, joints=7, grad=False, record=True)
    panda_acroa = Work(robots=150, steps=2000, stages=4, joints=7, grad=False, record=False)
    works = (deploy, acroa, quick, grad, grad_quick, panda, panda_acroa)
    assert [wants_compile(w) for w in works] == [True, True, False, True, False, False, True]
    assert wants_compile(Work(1, 20_000, 4, 7, False, True))  # 80 000 calls >= 70 000
    assert plan("auto", quick) == plan(False, quick) == Plan(False, 50)
    # the compiled forms: a loop of periods (small batch: pointwise stacks), unrolled periods
    # (recorded, or with a gradient), a loop of RK4 stages on 7 joints
    assert plan(True, acroa) == Plan(True, 4, loop_periods=True)
    assert plan(True, quick) == Plan(True, 4, loop_periods=True, small_loop=True)
    assert plan(True, deploy) == Plan(True, 1)
    assert plan(True, grad) == Plan(True, 4, grad=True)
    assert plan(True, panda) == Plan(True, 1, loop_stages=True)
    assert plan(True, Work(8, 100, 1, 7, False, False, "euler")) == Plan(True, 1)
    with pytest.raises(ValueError, match="compile must be True, False or 'auto'"):
        plan("yes", quick)


def test_one_graph_serves_every_batch_size_and_length(monkeypatch, tmp_path):
    """The batch dimension is dynamic from the first compile, and a loop's length too: after
    one compile, other batch sizes and horizons run under torch.compiler.set_stance
    ("fail_on_recompile"), equal to the eager loop."""
    _fresh_process(monkeypatch, tmp_path)
    _assert_same(*_both(lambda: AdaptiveRBF(_network(2, 3)), TWO_LINK, 3, False))
    with torch.compiler.set_stance("fail_on_recompile"):
        for batch, T in ((5, 0.05), (8, 0.03), (2, 0.04)):
            spec = TWO_LINK.replace(T=T)
            _assert_same(*_both(lambda b=batch: AdaptiveRBF(_network(2, b)), spec, batch, False))


def test_rollouts_in_threads_equal_one_batch(monkeypatch, tmp_path):
    """Two threads roll out halves of a population at once, compiled (the first call of each
    compiles or waits under compiled.LOCK): the same J as one batch, eager."""
    import threading

    _fresh_process(monkeypatch, tmp_path)
    spec = TWO_LINK.replace(T=0.04)
    network = _network(2, 40, seed=3)
    with torch.no_grad():
        whole = simulate(AdaptiveRBF(network), spec, batch=40, record=False, compile=False)
    halves = [None, None]

    def half(i):
        rows = slice(20 * i, 20 * (i + 1))
        part = RBFNN.from_vector(network.to_vector()[rows], 10, network.hidden, 2)
        with torch.no_grad():
            halves[i] = simulate(AdaptiveRBF(part), spec, batch=20, record=False, compile=True)

    threads = [threading.Thread(target=half, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [h.backend for h in halves] == ["compiled", "compiled"]
    joined = torch.cat([h.objective for h in halves])
    torch.testing.assert_close(joined, whole.objective, rtol=0, atol=TOL)


def test_large_batches_loop_without_pointwise_stacks(monkeypatch, tmp_path):
    """More than SMALL_LOOP_BATCH robots: the loop compiled without SMALL_LOOP_OPTIONS, equal
    to the eager loop like the small one."""
    from arnac_torch.sim.compiled import SMALL_LOOP_BATCH

    _fresh_process(monkeypatch, tmp_path)
    batch = SMALL_LOOP_BATCH + 6
    spec = TWO_LINK.replace(T=0.03)
    _assert_same(*_both(lambda: AdaptiveRBF(_network(2, batch)), spec, batch, False))


def test_panda_loops_its_rk4_stages_and_equals_eager(panda_spec):
    """Seven joints without autograd: one period per call, its RK4 stages one while loop
    (simulation.rk4_loop, traced); the same numbers as the eager loop."""
    robot = panda_spec.robot
    network = lambda: AdaptiveRBF(_network(robot.dof, 2), lam=5.0, k=20.0)  # noqa: E731
    _assert_same(*_both(network, panda_spec, batch=2, record=False))


def test_an_edited_law_misses_the_cache_of_a_compiled_loop(monkeypatch, tmp_path):
    """Inductor's on-disk cache keeps graphs with a while loop (compiled.INDUCTOR_OPTIONS): an
    edited law inside the loop's body must be a cache miss, compiled anew, not loaded."""
    from torch._dynamo.utils import counters  # torch's own counters: no public accessor

    _fresh_process(monkeypatch, tmp_path)
    factory = lambda: AdaptiveRBF(_network(2, 3))  # noqa: E731
    before = _both(factory, TWO_LINK, record=False)[1]
    _fresh_process(monkeypatch, tmp_path)  # the unedited law in a "new process": a cache hit
    hits = counters["inductor"]["fxgraph_cache_hit"]
    _both(factory, TWO_LINK, record=False)
    assert counters["inductor"]["fxgraph_cache_hit"] > hits
    original = AdaptiveRBF.step

    def plus_one_newton_metre(self, state, q, qd, reference, dt):
        tau, state, y_hat = original(self, state, q, qd, reference, dt)
        return tau + 1.0, state, y_hat

    monkeypatch.setattr(AdaptiveRBF, "step", plus_one_newton_metre)
    hits = counters["inductor"]["fxgraph_cache_hit"]
    eager, fast = _both(factory, TWO_LINK, record=False)
    _assert_same(eager, fast)
    assert (fast.rmse - before.rmse).abs().max() > 1e-6, "the compiled loop kept the old law"
    assert counters["inductor"]["fxgraph_cache_hit"] == hits


def test_a_compile_that_fails_warns_once_and_runs_eagerly(monkeypatch, tmp_path):
    """Gains that are views of one tensor alias each other, which a while loop refuses: one
    warning, the eager loop (its numbers), for this rollout and the configuration's next."""
    _fresh_process(monkeypatch, tmp_path)

    def aliased():
        both = torch.tensor([[5.0, 5.0, 40.0, 40.0]] * 3, dtype=torch.float64)
        law = AdaptiveRBF(_network(2, 3))
        law.lam, law.k = both[:, :2], both[:, 2:]  # two views of one tensor
        return law

    with torch.no_grad(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        eager = simulate(aliased(), TWO_LINK, batch=3, record=False, compile=False)
        first = simulate(aliased(), TWO_LINK, batch=3, record=False, compile=True)
        again = simulate(aliased(), TWO_LINK, batch=3, record=False, compile=True)
    notes = [str(w.message) for w in caught if "compiled rollout" in str(w.message)]
    assert len(notes) == 1 and "running the eager loop" in notes[0]
    assert first.backend == again.backend == "eager"
    _assert_same(eager, first)


class ListenedPD(PD):
    """PD under a class of its own: a configuration no other test has compiled."""


def test_listeners_hear_a_compile_and_the_bar_is_cleared():
    """on_compile: True then False around a configuration's first compiled call, nothing on
    its next; train's progress bar leaves no "compiling…" behind and no listener."""
    from arnac_torch.pipeline.train import Progress
    from arnac_torch.sim.compiled import LISTENERS, on_compile

    heard = []
    with torch.no_grad(), on_compile(heard.append):
        simulate(ListenedPD(), TWO_LINK, batch=2, compile=True)
        simulate(ListenedPD(), TWO_LINK, batch=3, compile=True)
    assert heard == [True, False]
    with Progress(quiet=False).bar(10, "simulate pd", "step") as bar:
        with torch.no_grad():
            simulate(ListenedPD(), TWO_LINK.replace(T=0.02), batch=1, compile=True)
        assert not bar.postfix
    assert not LISTENERS


def test_no_compiled_rollout_returns_inference_tensors():
    """simulation.INFERENCE_MODE covers the eager steps only: what a compiled rollout
    returns is made of normal tensors."""
    with torch.no_grad():
        run = simulate(PD(), TWO_LINK.replace(T=0.051), batch=3, compile=True)
    assert run.backend == "compiled"
    assert not any(getattr(run, f).is_inference() for f in ("q", "tau", "rmse", "diverged_at"))
