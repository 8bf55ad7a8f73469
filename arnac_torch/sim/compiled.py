"""The fast path of :func:`arnac_torch.simulate`: the reference loop, compiled.

No law is written here: :func:`~arnac_torch.sim.simulation.run_steps` or its while-loop form
:func:`~arnac_torch.sim.simulation.run_loop` is handed to ``torch.compile`` once per option set,
the controller and the robot inside a :class:`~arnac_torch.sim.simulation.ClosedLoop`, so an
edited law or a user's controller is compiled like the built-in ones. The batch dimension is
dynamic from the first compile (dynamo specialises B = 1): ACROA's populations share a graph.

**The rule of ``compile="auto"``** (:func:`wants_compile`) sees the work of one rollout alone
(:class:`Work`): its eager cost in calls — control periods × force-dynamics evaluations per
period (RK4: 4 per plant substep, Euler: 1) × (1 + robots / 64, the batch at which an eager step
stops being bound by the number of its kernels) × 2 with a gradient (the backward pass) × 4 when
unrecorded (an objective's evaluation, which an optimiser repeats; a recorded deployment runs
once) — and it compiles when that count reaches ``AUTO_CALLS`` (20 000) × joints / 2 (a graph's
compile grows with its joints). So the paper's 10-s deployments (40 000 calls) and its ACROA and
gradient passes over 3 s compile, short rollouts (tests, quick.yaml's 0.5-s pretraining) run
eagerly, and a 7-joint arm compiles from 70 000 calls. No clock, load, cache content or earlier
rollout enters it: a configuration takes the same path, and gives the same bits, in every run.
``sim.compile: true | false`` overrides it.

The compiled form is a fixed function of the work too (:func:`plan`). Warm starts are
inductor's on-disk caches (``TORCHINDUCTOR_CACHE_DIR``); logs are torch's
(``TORCH_LOGS=recompiles,graph_breaks``). A compile that fails (no C++ compiler, an
untraceable controller) warns once, and that configuration runs eagerly: same maths, slower.
Measurements behind the options: docs/decisions/2026-12-24-compile-rule.md.
"""

from __future__ import annotations

import os
import shutil
import threading
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import torch

AUTO_CALLS = 20_000  # the auto rule's threshold, in eager calls per 2 joints
EAGER_BATCH_KNEE = 64  # robots from which an eager period costs more than one robot's
OBJECTIVE_REPEATS = 4  # an unrecorded rollout counts this many times (optimisers repeat it)
EAGER_CHUNK = 50  # control periods per call of the eager loop
MAX_CHUNK, RECORD_CHUNK = 4, 1  # unrolled periods per compiled call; recorded: 1
#: cpp.threads=1: a step is dozens of tiny loops (an OpenMP barrier after each cost more than a
#: second core gave); cpp_wrapper: ~40 % less overhead per call; simdlen=1: the innermost
#: dimensions are 2-10 long; vec_isa_ok: no test builds of vector ISAs; while loops cacheable
#: on disk (their bodies are part of the key).
INDUCTOR_OPTIONS = {
    "cpp.simdlen": 1,
    "cpp_wrapper": True,
    "cpp.threads": 1,
    "cpp.vec_isa_ok": True,
    "unsafe_marked_cacheable_functions": {"torch.ops.higher_order.while_loop": torch.__version__},
}
#: Stacks fused into their consumers, not a buffer per period: two-link B = 50 35 -> 29.5 µs
#: per period; larger batches ran ~15 % slower with it.
SMALL_LOOP_OPTIONS = {"force_pointwise_cat": True}
SMALL_LOOP_BATCH = 64
#: The backward pass recomputes each chunk (24 starts x 3000 steps: 0.40 s against 0.78 s).
GRAD_OPTIONS = {"activation_memory_budget": 0.0}


@dataclass(frozen=True)
class Work:
    """What the ``auto`` rule and the compiled form see of a rollout."""

    robots: int
    steps: int  # control periods
    stages: int  # force-dynamics evaluations per control period
    joints: int
    grad: bool  # autograd records the rollout
    record: bool  # the time series are kept
    integrator: str = "rk4"

    @property
    def eager_calls(self) -> float:
        batch = 1.0 + self.robots / EAGER_BATCH_KNEE
        repeats = 1.0 if self.record else OBJECTIVE_REPEATS
        return self.steps * self.stages * batch * (2.0 if self.grad else 1.0) * repeats


def wants_compile(work: Work) -> bool:
    """``compile="auto"``: compile when the eager calls reach ``AUTO_CALLS`` per 2 joints."""
    return work.eager_calls >= AUTO_CALLS * max(1.0, work.joints / 2.0)


@dataclass(frozen=True)
class Plan:
    """How one rollout runs: eagerly, or compiled in one of the forms of :func:`plan`."""

    compiled: bool
    chunk: int  # control periods per call (a loop: any number >= 2)
    loop_periods: bool = False  # run_loop: the periods as one while loop
    loop_stages: bool = False  # rk4_loop: the RK4 stages as one while loop
    small_loop: bool = False  # with SMALL_LOOP_OPTIONS
    grad: bool = False


EAGER = Plan(False, EAGER_CHUNK)


def plan(compile: bool | str, work: Work, device="cpu") -> Plan:
    """How a rollout runs for ``simulate(..., compile=compile)``. Compiled without a trace or
    a gradient, an arm of at most 4 joints runs its periods as one while loop (pointwise stacks
    for at most 64 robots), an RK4 plant of 5 or more joints loops its stages
    (:func:`~arnac_torch.sim.simulation.rk4_loop`); otherwise ``min(4, 8 // joints)`` periods
    are unrolled per call (1 when recorded)."""
    if compile not in (True, False, "auto"):
        raise ValueError(f"compile must be True, False or 'auto', got {compile!r}")
    if not (wants_compile(work) if compile == "auto" else compile):
        return EAGER
    if missing := _compiler_missing(device):
        _warn_once(("compiler", str(device)), missing)
        return EAGER
    unrolled = max(1, min(MAX_CHUNK, 8 // work.joints))  # periods in a graph: 8 // n joints
    loops = not (work.record or work.grad) and unrolled > 1
    stages = work.integrator == "rk4" and unrolled == 1 and not work.grad
    small = loops and work.robots <= SMALL_LOOP_BATCH
    chunk = RECORD_CHUNK if work.record else unrolled
    return Plan(True, chunk, loops, stages, small, work.grad)


def _compiler_missing(device) -> str | None:
    """Inductor needs a C++ compiler for CPU code; say which one is missing, if it is."""
    # private: inductor's configured compiler has no public accessor
    cxx = os.environ.get("CXX") or torch._inductor.config.cpp.cxx[-1] or "g++"
    if torch.device(device).type != "cpu" or shutil.which(cxx):
        return None
    return f"no C++ compiler {cxx!r} found for inductor"


_FUNCTIONS: dict[tuple, Callable] = {}
_FAILED: dict[tuple, str] = {}  # configurations that could not compile, and why
_SEEN: set[tuple] = set()  # configurations called compiled in this process
_TRACED: dict[tuple, tuple] = {}  # the code each configuration's graphs traced
LOCK = threading.RLock()  # held over a first compiled call: threads compile a graph once


def compiled_function(function: Callable, small_loop: bool = False) -> Callable:
    """``torch.compile`` of ``function``, once per option set."""
    if (function, small_loop) not in _FUNCTIONS:
        # private config, no public API: one function serves every configuration's graphs
        config = torch._dynamo.config
        config.cache_size_limit = max(config.cache_size_limit, 64)
        config.accumulated_cache_size_limit = max(config.accumulated_cache_size_limit, 512)
        options = {**INDUCTOR_OPTIONS, **(SMALL_LOOP_OPTIONS if small_loop else {})}
        _FUNCTIONS[function, small_loop] = torch.compile(function, fullgraph=True, options=options)
    return _FUNCTIONS[function, small_loop]


def mark_batch_dynamic(loop, state) -> None:
    """Mark the batch dimension of the carried state and of the controller's per-robot tensors
    (a population network ``[B, ...]``; an [n] gain is none) dynamic: one graph for B >= 2."""
    batch, module = state.q.shape[0], loop.controller  # size 1 is always specialised
    per_robot = [t for t in (*module.parameters(), *module.buffers()) if t.dim() >= 2]
    per_robot += loop.robot.per_robot_tensors()  # a batch of draws: each robot its own arm
    if loop.lag is not None:
        per_robot.append(loop.lag)
    for t in (*state[:2], *state.controller, *state[3:], *per_robot):
        if t.shape[0] == batch > 1:
            torch._dynamo.maybe_mark_dynamic(t, 0)


def _grad_pattern(state) -> tuple:
    return tuple(t.requires_grad for t in (*state[:2], state.squared_error, *state.controller))


class Runner:
    """Runs one rollout's control periods as its :class:`Plan` says: ``runner(closed_loop,
    state, series, record)``; ``steps``/``loop``: simulation.run_steps/run_loop."""

    def __init__(self, plan: Plan, key: tuple, steps: Callable, loop: Callable) -> None:
        self.plan, self.key, self.steps = plan, key, steps
        self.function = loop if plan.loop_periods else steps
        self.compiled_calls = 0
        # with autograd q(0) is a constant and q(dt) depends on the parameters: single eager
        # periods until the state's requires_grad pattern is steady (at most 8), one graph
        self.settling = 8 if plan.compiled and plan.grad else 0
        self.failed = key in _FAILED

    @property
    def runs_eagerly(self) -> bool:
        return not self.plan.compiled or self.failed or self.settling > 0

    used = property(lambda self: "eager" if not self.plan.compiled or self.failed else "compiled")

    def periods(self, left: int, progress_every: int | None) -> int:
        """Control periods of the next call, of the ``left`` ones."""
        if not self.plan.compiled or self.failed:
            return min(EAGER_CHUNK, left)
        if self.plan.loop_periods and not self.settling:  # the rest, or up to a progress report
            return left if progress_every is None else min(left, progress_every)
        return 1 if self.settling else min(self.plan.chunk, left)

    def takes(self, periods: int) -> bool:
        """Whether a call of ``periods`` runs compiled (dynamo specialises lengths 0 and 1)."""
        if self.runs_eagerly:
            return False
        return periods >= 2 if self.plan.loop_periods else periods == self.plan.chunk

    def __call__(self, loop, state, series, record: bool):
        if not self.takes(series.time.shape[0]):
            out = self.steps(loop, state, series, record)
            if self.settling:
                steady = _grad_pattern(out[0]) == _grad_pattern(state)
                self.settling = 0 if steady else self.settling - 1
            return out
        if self.compiled_calls:
            self.compiled_calls += 1
            return self._call(loop, state, series, record)
        with LOCK:
            return self._first_call(loop, state, series, record)

    def _call(self, loop, state, series, record, first=False):
        if self.plan.loop_periods:  # copies at offset 0: an offset would be a guard of its own
            series = type(series)(*(t.clone() for t in series))
        mark = torch._dynamo.maybe_mark_dynamic if self.plan.loop_periods else None
        for t in series if first else ():  # a loop's length is dynamic, a chunk's static
            mark(t, 0) if mark else torch._dynamo.mark_static(t)
        if self.plan.loop_periods:
            return self.function(loop, state, series)
        return self.function(loop, state, series, record)

    def _first_call(self, loop, state, series, record):
        if not self.plan.grad:  # a gradient's batch (its starts) is fixed: static 0.71-0.76 s
            mark_batch_dynamic(loop, state)  # per pass against 0.89-0.93 s dynamic (B = 24)
        self.function = compiled_function(self.function, self.plan.small_loop)
        listeners = [] if self.key in _SEEN else list(LISTENERS)  # a compile may run
        # private configs (no public API): populations' parameters are batched; GRAD_OPTIONS
        options = GRAD_OPTIONS if self.plan.grad else {}  # a gradient's batch stays static
        dynamic = {} if self.plan.grad else {"force_parameter_static_shapes": False}
        if self.plan.loop_periods:  # a float gain that changed (a tuned X, k_σ) stays a constant:
            dynamic["specialize_float"] = True  # inductor cannot lower a symbolic one in a loop
        try:
            with torch._functorch.config.patch(**options), torch._dynamo.config.patch(**dynamic):
                [callback(True) for callback in listeners]
                out = self._call(loop, state, series, record, first=True)
        except Exception as exc:  # noqa: BLE001 - any compile failure means: run eagerly
            _warn_once(self.key, f"{type(exc).__name__}: {str(exc).strip()[:200]}")
            self.failed = True
            return self.steps(loop, state, series, record)
        finally:
            [callback(False) for callback in listeners]
        _SEEN.add(self.key)
        self.compiled_calls = 1
        return out


def key(controller, spec, plan: Plan) -> tuple:
    """A configuration (failures, first compiles); an edited law drops every graph."""
    robot = spec.robot
    found = (type(controller), type(robot), getattr(robot, "name", None), robot.dof)
    found += (spec.integrator, spec.substeps, spec.dtype, str(spec.device), plan)
    if plan.compiled:
        with LOCK:
            fingerprint = code_fingerprint(controller, robot)
            if _TRACED.setdefault(found, fingerprint) != fingerprint:
                torch.compiler.reset()  # a method changed since its graphs were traced
                _SEEN.clear(), _TRACED.clear()
                _TRACED[found] = fingerprint
    return found


def code_fingerprint(controller, robot) -> tuple:
    """Every method reachable through the controller's and the robot's classes (not torch's,
    which dynamo patches): dynamo does not guard a method replaced on a class (an edited law)."""
    classes = {type(robot)}
    for module in controller.modules():
        classes.add(type(module))
        classes.update(type(v) for v in vars(module).values() if hasattr(v, "forward_dynamics"))
    found = []
    for cls in sorted(classes, key=lambda c: (c.__module__, c.__qualname__)):
        for klass in cls.__mro__:
            if klass is object or klass.__module__.split(".")[0] == "torch":
                continue
            for name, value in vars(klass).items():
                func = getattr(value, "__func__", value)
                if getattr(func, "__code__", None) is not None:
                    found.append((klass.__qualname__, name, id(func), id(func.__code__)))
    return tuple(found)


def _warn_once(key, reason: str) -> None:
    if key not in _FAILED:
        _FAILED[key] = reason
        message = f"the compiled rollout is not available ({reason}); running the eager loop"
        warnings.warn(f"arnac_torch: {message} (same maths, slower)", RuntimeWarning, stacklevel=5)


#: Called with True before a configuration's first compiled call in this process, False after.
LISTENERS: list[Callable[[bool], None]] = []


@contextmanager
def on_compile(callback: Callable[[bool], None]):
    """``callback(True)``/``callback(False)`` around a compile within the block (progress bars)."""
    LISTENERS.append(callback)
    try:
        yield callback
    finally:
        LISTENERS.remove(callback)
