"""The compiled rollout (arnac_torch.sim.compiled) is the eager reference loop, compiled.

Every test compares ``simulate(compile=True)`` with ``simulate(compile=False)`` on the same
inputs: equal to 1e-10 (float64) for every controller, robot and integrator, and *following*
an edit of a control law or of the dynamics made in Python after the first compile.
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


def _fresh_jit(monkeypatch, cache_dir) -> None:
    """A new process, as far as the JIT knows: inductor's cache in ``cache_dir``, no graphs."""
    from arnac_torch.sim import compiled

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(cache_dir))
    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    torch._dynamo.reset()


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


class TieredPD(PD):
    """PD under a class of its own: a configuration no other test has compiled."""


def test_auto_is_a_tiered_jit(monkeypatch):
    """ "auto" runs eagerly while its eager work is below the cost of a compile, and compiles
    mid-rollout once it is not; either way the numbers are the eager loop's."""
    from arnac_torch.sim import compiled

    monkeypatch.setattr(compiled.CACHE, "eager_seconds", {})
    with torch.no_grad():
        eager = simulate(TieredPD(), TWO_LINK, batch=3, compile=False)
        monkeypatch.setattr(compiled, "expected_compile_seconds", lambda name, scale=1: 1e9)
        rented = simulate(TieredPD(), TWO_LINK, batch=3)
        monkeypatch.setattr(compiled, "expected_compile_seconds", lambda name, scale=1: 0.0)
        bought = simulate(TieredPD(), TWO_LINK, batch=3)  # switches after PROBE_STEPS steps
        again = simulate(TieredPD(), TWO_LINK, batch=3)  # compiled now: no probe
    assert (rented.backend, bought.backend, again.backend) == ("eager", "compiled", "compiled")
    for run in (rented, bought, again):
        _assert_same(eager, run)


def test_the_runner_reads_run_steps_arguments_by_their_positions():
    """compiled.Runner picks the controller, the state and the series out of run_steps'
    positional arguments; a reordered signature must fail here, not silently there."""
    import inspect

    from arnac_torch.sim import compiled
    from arnac_torch.sim.simulation import run_steps

    names = list(inspect.signature(run_steps).parameters)
    assert names[compiled._CONTROLLER] == "controller"
    assert names[compiled._STATE] == "state"
    assert names[compiled._SERIES] == "series"


def test_a_compile_must_pay_back():
    """Rent or buy with the numbers injected: what is left of this rollout plus as much again
    as the earlier rollouts took, less the compiled steps' own cost, against the compile."""
    from arnac_torch.sim.compiled import pays_back

    assert not pays_back(remaining=10.0, earlier=0.0, cost=25.0)  # one deploy, cold cache
    assert pays_back(remaining=10.0, earlier=0.0, cost=4.0)  # the same, warm cache
    assert pays_back(remaining=10.0, earlier=20.0, cost=25.0)  # the third of several
    assert not pays_back(remaining=10.0, earlier=0.0, cost=9.5)  # 10 % is left to pay
    assert pays_back(remaining=10.0, earlier=0.0, cost=9.5, fraction=0.0)


class ProbedPD(PD):
    """A configuration of the probe's tests only."""


#: ProbedPD's configuration key (compiled._key) on the two-link arm: B > 1, unrecorded, no
#: autograd, a small loop of periods
PROBED_KEY = (
    ProbedPD, TwoLinkArm, "two_link", 2, "rk4", 1, False, False, False, torch.float64, "cpu", True
)  # fmt: skip


class _Clock:
    """A fake ``time.perf_counter`` for the probe: each eager step takes ``step`` seconds."""

    def __init__(self, step: float) -> None:
        self.now, self.step = 0.0, step

    def __call__(self) -> float:
        return self.now


def _probed(monkeypatch, tmp_path, steps: int, cost: float, earlier: float = 0.0, ahead=0.0):
    """A tiered Runner probed over a rollout of ``steps`` eager steps of 10 ms (fake clock),
    with a compile expected to cost ``cost`` s; returns the backend it chose."""
    from arnac_torch.sim import compiled

    clock = _Clock(0.01)
    monkeypatch.setattr(compiled, "_cost_path", lambda: tmp_path / compiled.COST_FILE)
    monkeypatch.setattr(compiled.time, "perf_counter", clock)
    monkeypatch.setattr(compiled, "expected_compile_seconds", lambda name, scale=1: cost)
    key = PROBED_KEY
    monkeypatch.setitem(compiled.CACHE.eager_seconds, key, earlier)

    def reference(*args):
        clock.now += clock.step * args[compiled._SERIES].time.shape[0]
        return (args[compiled._STATE],)

    series = type("Series", (), {"time": torch.zeros(1)})()
    args = [None] * 9
    args[compiled._SERIES] = series
    runner = compiled.Runner(
        "tiered",
        1,
        key,
        3,
        steps=steps,
        compiled_chunk=4,
        reference=reference,
        rollouts_ahead=ahead,
    )
    for _ in range(min(steps, compiled.PROBE_STEPS)):
        runner(*args)
    return runner.backend


def test_no_compile_late_in_a_rollout_that_cannot_pay_it_back(monkeypatch, tmp_path):
    """The probe ends 16 steps in: a 17-step rollout has 10 ms left, which cannot pay back
    a 0.1-s compile, though the whole rollout's eager cost (0.17 s) would (the old rule
    compiled there); a long rollout, or earlier eager rollouts of the configuration, do."""
    assert _probed(monkeypatch, tmp_path / "a", steps=17, cost=0.1) == "eager"
    assert _probed(monkeypatch, tmp_path / "b", steps=1000, cost=0.1) == "compiled"
    assert _probed(monkeypatch, tmp_path / "c", steps=17, cost=0.1, earlier=0.2) == "compiled"
    assert _probed(monkeypatch, tmp_path / "d", steps=1000, cost=25.0) == "eager"  # 9.84 s


def test_a_stage_ahead_pays_for_a_compile_at_its_first_rollout(monkeypatch, tmp_path):
    """compiled.stage(rows): an optimiser's budget tells the JIT what is still to come, so the
    first rollout of a long stage compiles (10 s left here, 99 rollouts like it ahead, a 25-s
    compile), where the same rollout alone stays eager; stage() counts each rollout's robots
    and leaves the setting as it found it."""
    from arnac_torch.sim import compiled

    assert _probed(monkeypatch, tmp_path / "a", steps=1000, cost=25.0) == "eager"
    assert _probed(monkeypatch, tmp_path / "b", steps=1000, cost=25.0, ahead=99) == "compiled"
    spec = RolloutSpec(T=0.01)
    with compiled.stage(rows=30):
        assert compiled.CACHE.rows_ahead == 30
        runner = compiled.runner("auto", ProbedPD(), spec, 3, False, lambda *a: None)
        assert runner.rollouts_ahead == 9 and compiled.CACHE.rows_ahead == 27
    assert compiled.CACHE.rows_ahead is None


def test_compile_costs_are_remembered_per_configuration(monkeypatch, tmp_path):
    """The first compile of a configuration with an on-disk cache is its cold cost; later
    ones are expected warm: COMPILE_SECONDS until measured, then the measured seconds. A
    configuration never compiled with this cache is expected cold (COLD_COMPILE_SECONDS per
    unit of scale), whatever other configurations cost."""
    from arnac_torch.sim import compiled

    path = tmp_path / compiled.COST_FILE
    monkeypatch.setattr(compiled, "_cost_path", lambda: path)
    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    assert compiled.expected_compile_seconds("a") == compiled.COLD_COMPILE_SECONDS
    compiled.CACHE.remember("a", 30.0, 1.0)
    compiled.CACHE.remember("b", 20.0, 2.0)  # e.g. with autograd: weighs two
    assert compiled.expected_compile_seconds("a") == compiled.COMPILE_SECONDS
    assert compiled.expected_compile_seconds("c", 2.0) == 2.0 * compiled.COLD_COMPILE_SECONDS
    compiled.CACHE.remember("a", 3.5, 1.0)
    assert compiled.expected_compile_seconds("a") == 3.5
    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())  # another process
    assert compiled.expected_compile_seconds("a") == 3.5
    # a compile inductor's cache missed (its key changed: an option, an upgrade) is a cold
    # cost, not a slow warm one that no later rollout would pay back
    compiled.CACHE.remember("a", 45.0, 1.0, warm=False)
    assert compiled.CACHE.costs()["a"] == {"cold": 45.0, "scale": 1.0, "warm": 3.5}
    assert compiled.expected_compile_seconds("a") == 3.5


def test_a_compile_records_whether_inductors_cache_hit(monkeypatch, tmp_path):
    """Cold or warm as inductor's cache answered, not by the order of compiles: a cost table
    that knows the configuration (its cold entry) meets an empty inductor cache — a miss, a
    cold cost again, no warm entry; the next process finds the graph — a warm cost."""
    import shutil

    from arnac_torch.sim import compiled

    first, second = tmp_path / "a", tmp_path / "b"

    def compile_in(cache):
        _fresh_jit(monkeypatch, cache)
        _both(ListenedPD, TWO_LINK, batch=2)
        (entry,) = [v for k, v in compiled.CACHE.costs().items() if "ListenedPD" in k]
        return set(entry)

    assert compile_in(first) == {"cold", "scale"}
    second.mkdir()
    shutil.copy(first / compiled.COST_FILE, second / compiled.COST_FILE)
    assert compile_in(second) == {"cold", "scale"}  # the old rule called this one warm
    assert compile_in(second) == {"cold", "scale", "warm"}


class ListenedPD(PD):
    """PD under a class of its own: its first compiled rollout compiles."""


def test_listeners_hear_when_a_compile_runs():
    """train's progress bars say "compiling…" between the two calls."""
    from arnac_torch.sim.compiled import on_compile

    heard: list[bool] = []
    with torch.no_grad(), on_compile(heard.append):
        simulate(ListenedPD(), TWO_LINK, batch=2, compile=True)
        assert heard == [True, False]
        simulate(ListenedPD(), TWO_LINK, batch=2, compile=True)  # compiled already: silent
    assert heard == [True, False]


def test_the_first_graph_of_a_configuration_does_not_depend_on_earlier_runs(monkeypatch, tmp_path):
    """The same graphs in every run (so that a second run finds them in inductor's cache): a
    configuration's first batch size gets its static graph even after an earlier run with this
    cache compiled the dynamic one."""
    from arnac_torch.sim import compiled

    monkeypatch.setattr(compiled, "_cost_path", lambda: tmp_path / compiled.COST_FILE)
    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    key = PROBED_KEY
    runner = compiled.Runner("tiered", 1, key, 50, steps=3000, compiled_chunk=4)
    assert runner.graph_kind() == "static"
    compiled.CACHE.remember(runner.cost_name("dynamic"), 30.0, 4.0)
    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())  # the next run
    assert runner.graph_kind() == "static"


def test_the_code_digest_is_the_same_in_another_process():
    """COST_FILE names configurations by a digest of their code: the same in every process
    (no object addresses), and another for an edited law."""
    script = (
        "from arnac_torch import AdaptiveRBF, RBFNN, TwoLinkArm; "
        "from arnac_torch.sim.compiled import code_digest; "
        "print(code_digest(AdaptiveRBF(RBFNN.random()), TwoLinkArm()))"
    )
    runs = [
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
        for _ in range(2)
    ]
    assert runs[0].stdout == runs[1].stdout and len(runs[0].stdout.strip()) == 16
    from arnac_torch.sim.compiled import code_digest

    assert code_digest(AdaptiveRBF(RBFNN.random()), TwoLinkArm()) == runs[0].stdout.strip()
    assert code_digest(SaturatedPD(), TwoLinkArm()) != runs[0].stdout.strip()


def test_the_progress_bar_says_compiling():
    """train's tqdm bar: "compiling…" in its postfix while a compile runs, cleared after."""
    from arnac_torch.pipeline.train import Progress
    from arnac_torch.sim import compiled

    with Progress(quiet=False).bar(10, "simulate pd", "step") as bar:
        compiled._notify(True)
        assert bar.postfix == "compiling…"
        compiled._notify(False)
        assert not bar.postfix
    assert not compiled.LISTENERS
    with Progress(quiet=True).bar(10, "simulate pd", "step") as bar:
        assert bar is None and not compiled.LISTENERS


def test_rollouts_in_threads_compile_once_and_equal_one_batch(monkeypatch, tmp_path):
    """Two threads roll out halves of a population at once, compiled (the first call of each
    compiles or waits under compiled.LOCK): the same J as one batch, eager."""
    import threading

    from arnac_torch.sim import compiled

    _fresh_jit(monkeypatch, tmp_path)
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
    assert len(compiled.CACHE.log) == 1  # one graph, compiled by whichever thread came first


def test_an_unrecorded_rollout_is_one_while_loop_for_every_length(monkeypatch, tmp_path):
    """record=False without autograd compiles simulation.run_loop: one graph (chunk 0 in the
    log) serves rollouts of other lengths, and a rollout that switched to it mid-way (the
    tiered JIT) as well as one compiled from step 0; it equals the eager loop."""
    from arnac_torch.sim import compiled

    _fresh_jit(monkeypatch, tmp_path)
    factory = lambda: AdaptiveRBF(_network(2, 3))  # noqa: E731
    with torch.no_grad(), compiled.stage(rows=10_000):  # "auto" compiles at its probe's end
        reference = simulate(factory(), TWO_LINK, batch=3, record=False, compile=False)
        switched = simulate(factory(), TWO_LINK, batch=3, record=False)
    assert switched.backend == "compiled"
    _assert_same(reference, switched)  # 16 eager steps, then the loop from step 16
    for T in (0.05, 0.03, 0.04):  # from step 0, other lengths: the same graph
        _assert_same(*_both(factory, TWO_LINK.replace(T=T), 3, False))
    assert [(r.chunk, r.record) for r in compiled.CACHE.log] == [(0, False)]


def test_small_and_large_batches_loop_in_graphs_of_their_own(monkeypatch, tmp_path):
    """A loop of control periods of at most SMALL_LOOP_BATCH robots is compiled with
    SMALL_LOOP_OPTIONS (pointwise stacks), a larger one without: two configurations, two
    compiled functions, both equal to the eager loop. An option inductor does not know fails
    only the small batches' compile (so the options reach it), which then falls back."""
    from arnac_torch.sim import compiled, simulation

    _fresh_jit(monkeypatch, tmp_path)
    monkeypatch.setattr(compiled, "SMALL_LOOP_BATCH", 3)
    factory = lambda batch: lambda: AdaptiveRBF(_network(2, batch))  # noqa: E731
    for batch in (3, 5):
        _assert_same(*_both(factory(batch), TWO_LINK, batch, False))
    loops = sorted(small for fn, small in compiled.CACHE.compiled_fns if fn is simulation.run_loop)
    assert loops == [False, True]
    assert [r.batch for r in compiled.CACHE.log] == [3, 5]
    names = list(compiled.CACHE.costs())  # the large loop keeps the name of earlier releases
    assert len(names) == 2 and sum("|loop|small-" in name for name in names) == 1

    _fresh_jit(monkeypatch, tmp_path / "unknown")
    monkeypatch.setattr(compiled, "SMALL_LOOP_OPTIONS", {"no_such_inductor_option": True})
    with torch.no_grad():
        eager = simulate(factory(3)(), TWO_LINK, batch=3, record=False, compile=False)
        with pytest.warns(RuntimeWarning, match="no compiled while loop"):
            fallback = simulate(factory(3)(), TWO_LINK, batch=3, record=False, compile=True)
    _assert_same(eager, fallback)
    assert [r.batch for r in compiled.CACHE.log] == []
    _assert_same(*_both(factory(5), TWO_LINK, 5, False))  # the large batch's options are fine
    assert [r.batch for r in compiled.CACHE.log] == [5]


def test_panda_unrecorded_rollouts_stay_unrolled(panda_spec, monkeypatch):
    """Seven joints: one period per call, no loop of periods (its compile took minutes and paid
    nothing) but a loop of RK4 stages; the same numbers as the eager loop."""
    from arnac_torch.sim import compiled

    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    robot = panda_spec.robot
    network = lambda: AdaptiveRBF(_network(robot.dof, 2), lam=5.0, k=20.0)  # noqa: E731
    _assert_same(*_both(network, panda_spec, batch=2, record=False))
    assert [r.chunk for r in compiled.CACHE.log] == [1]
    # ... and its RK4 stages one while loop (compiled.loops_stages)
    assert [r.name for r in compiled.CACHE.log] == ["AdaptiveRBF/panda/rk4 stage-loop"]


def test_seven_joints_loop_their_rk4_stages_without_autograd(panda_spec, monkeypatch):
    """compiled.loops_stages: n >= 5 joints without autograd compile one RK4 stage in a while
    loop (its cold compile weighs STAGE_LOOP_COMPILE_FACTOR of the unrolled period's, whatever
    the substeps); the two-link arm and a graph with autograd keep the unrolled stages."""
    from arnac_torch.sim import compiled
    from arnac_torch.sim.simulation import run_loop, run_steps

    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())

    def runner(spec, grad=False):
        pd = PD(torch.tensor(1.0, requires_grad=grad), 1.0)
        with torch.enable_grad():
            return compiled.runner(True, pd, spec, 8, False, run_steps, run_loop)

    assert runner(panda_spec).loop_stages
    assert not runner(panda_spec, grad=True).loop_stages
    assert not runner(TWO_LINK).loop_stages
    assert not runner(panda_spec.replace(integrator="implicit_euler")).loop_stages
    scale = compiled.STAGE_LOOP_COMPILE_FACTOR * 3.5**2
    for substeps in (1, 4):
        assert runner(panda_spec.replace(substeps=substeps)).compile_scale == pytest.approx(scale)


def test_a_stage_loop_that_cannot_be_compiled_falls_back_to_unrolled_stages(
    panda_spec, monkeypatch
):
    """The Panda's compiled rollout traces simulation.rk4_loop (the wiring); if that loop
    cannot be compiled, the rollout goes on eagerly (the same numbers) with one warning, and
    the configuration's later rollouts compile unrolled stages."""
    from arnac_torch.sim import compiled, simulation
    from arnac_torch.sim.simulation import run_loop, run_steps

    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    original = simulation.rk4_loop

    def untraceable(*args):
        if torch.compiler.is_compiling():
            raise RuntimeError("this loop cannot be compiled")
        return original(*args)

    monkeypatch.setattr(simulation, "rk4_loop", untraceable)
    pd = lambda: PD(200.0, 20.0)  # noqa: E731
    with torch.no_grad():
        eager = simulate(pd(), panda_spec, batch=2, record=False, compile=False)
        with pytest.warns(RuntimeWarning, match="no compiled while loop"):
            fast = simulate(pd(), panda_spec, batch=2, record=False, compile=True)
    _assert_same(eager, fast)
    assert compiled.CACHE.log == [] and len(compiled.CACHE.loop_failed) == 1
    later = compiled.runner(True, pd(), panda_spec, 2, False, run_steps, run_loop)
    assert not later.loop_stages
    assert later.compile_scale == pytest.approx(3.5**2)  # an unrolled period


def test_an_edited_law_misses_the_cache_of_a_compiled_loop(monkeypatch, tmp_path):
    """Inductor's on-disk cache keeps graphs with a while loop (compiled.INDUCTOR_OPTIONS): an
    edited law inside the loop's body must be a cache miss, compiled anew, not loaded."""
    from torch._dynamo.utils import counters

    from arnac_torch.sim import compiled

    _fresh_jit(monkeypatch, tmp_path)
    factory = lambda: AdaptiveRBF(_network(2, 3))  # noqa: E731
    before = _both(factory, TWO_LINK, record=False)[1]
    # the unedited law in a "new process": found in the cache (the loop is kept there)
    _fresh_jit(monkeypatch, tmp_path)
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
    assert [r.chunk for r in compiled.CACHE.log] == [0, 0]  # the cached one, the edited one


def test_a_loop_that_cannot_be_traced_falls_back_to_unrolled_periods(monkeypatch, tmp_path):
    """Gains that are views of one tensor alias each other, which a while loop refuses: one
    warning, this rollout's rest runs eagerly, later rollouts compile unrolled periods; the
    numbers are the eager loop's throughout."""
    from arnac_torch.sim import compiled

    _fresh_jit(monkeypatch, tmp_path)

    def aliased():
        both = torch.tensor([[5.0, 5.0, 40.0, 40.0]] * 3, dtype=torch.float64)
        law = AdaptiveRBF(_network(2, 3))
        law.lam, law.k = both[:, :2], both[:, 2:]  # two views of one tensor
        return law

    with torch.no_grad():
        eager = simulate(aliased(), TWO_LINK, batch=3, record=False, compile=False)
        with pytest.warns(RuntimeWarning, match="no compiled while loop"):
            first = simulate(aliased(), TWO_LINK, batch=3, record=False, compile=True)
    assert first.backend == "eager"
    _assert_same(eager, first)
    _assert_same(*_both(aliased, TWO_LINK, record=False))  # compiled, unrolled
    assert [r.chunk for r in compiled.CACHE.log] == [4]  # the unrolled graph, once


def test_no_compiled_call_runs_in_inference_mode_nor_gets_its_tensors(monkeypatch, tmp_path):
    """simulation.INFERENCE_MODE covers the eager steps only: the tiered probe's steps run in
    inference mode, then every compiled call (here a stand-in that runs the same function and
    checks) gets normal tensors outside it, and so does what the rollout returns."""
    from arnac_torch.sim import compiled

    _fresh_jit(monkeypatch, tmp_path)
    calls = []

    def checked(function, *options):
        def call(*args):
            tensors = [a for a in torch.utils._pytree.tree_leaves(args) if torch.is_tensor(a)]
            calls.append(
                (torch.is_inference_mode_enabled(), any(t.is_inference() for t in tensors))
            )
            return function(*args)

        return call

    monkeypatch.setattr(compiled, "_compiled", checked)
    monkeypatch.setattr(compiled, "expected_compile_seconds", lambda name, scale=1: 0.0)
    with torch.no_grad():
        eager = simulate(TieredPD(), TWO_LINK, batch=3, compile=False)
        run = simulate(TieredPD(), TWO_LINK, batch=3)  # probes eagerly, then "compiles"
    assert run.backend == "compiled" and calls and set(calls) == {(False, False)}
    _assert_same(eager, run)
    assert not any(getattr(run, f).is_inference() for f in ("q", "tau", "rmse", "diverged_at"))


def test_the_cold_prior_of_a_new_configuration_grows_with_its_joints(panda_spec, monkeypatch):
    """A graph never compiled is expected to cost COLD_COMPILE_SECONDS per period times
    (n / 2)² for n > 2 joints: the Panda's compiled cold in 31-62 s against 4-10 s for the
    two-link arm's, and an estimate of n / 2 (17.5 s) once made panda_quick compile a 62-s
    graph it could not pay back."""
    from arnac_torch.sim import compiled
    from arnac_torch.sim.simulation import run_loop, run_steps

    monkeypatch.setattr(compiled, "CACHE", compiled.JitCache())
    runners = {
        name: compiled.runner("auto", PD(1.0, 1.0), spec, 8, True, run_steps, run_loop)
        for name, spec in (("two_link", TWO_LINK), ("panda", panda_spec))
    }
    assert runners["two_link"].compile_scale == 1.0  # one recorded period
    # its RK4 stages looped: half an unrolled period's graph (compiled.loops_stages)
    assert runners["panda"].compile_scale == pytest.approx(0.5 * 3.5**2)
