"""The fast path of :func:`arnac_torch.simulate`: the reference loop, compiled.

There is no second copy of any law here. :func:`arnac_torch.sim.simulation.run_steps` — a few
calls of :func:`~arnac_torch.sim.simulation.closed_loop_step`, which calls the controller's
``step`` and the robot's ``forward_dynamics`` — is handed to ``torch.compile`` (inductor: C++
on the CPU, Triton on a GPU), with the controller and the robot as ordinary arguments. Dynamo
traces whatever Python those objects run today, so an edited law, a user's ``Controller``
subclass or a URDF robot is compiled like the built-in ones; guards on the traced code make an
edit recompile instead of reusing a stale graph.

* An unrecorded rollout without autograd (an optimiser's population, a benchmark) of an arm
  with up to 4 joints compiles :func:`~arnac_torch.sim.simulation.run_loop`: the control period
  in one ``torch.while_loop``, compiled once, and the rest of the rollout in one call (calls of
  ``progress_every`` periods when ``simulate`` reports progress), so no Python runs between
  steps (two-link nnbc, B = 240: 0.25 s per 3-s rollout against 0.44 s unrolled; its graph
  compiled cold in ~10 s against ~15-20 s). Inductor's on-disk cache keeps it (see
  :data:`INDUCTOR_OPTIONS`). A 7-joint arm's loop compiled for minutes and paid nothing: it
  keeps one unrolled period per call.
* Otherwise a compiled call runs ``chunk`` control periods (unrolled in the graph), so the
  per-call overhead (~50 µs on a CPU) is shared by several steps; the chunk shrinks for robots
  with many joints, whose single step is already a big graph, and is 1 for a recorded rollout
  (a deployment runs once: a longer unroll's compile costs more than it saves,
  :data:`RECORD_CHUNK`). With autograd (``torch.while_loop``'s backward keeps every step's
  state) and with a trace to record, the unrolled chunks are the form compiled.
* Inductor's options: ``cpp.simdlen=1`` (the innermost dimensions are the n joints, 3-vectors
  and the r hidden units — too short for vector code, which inductor would mask),
  ``cpp_wrapper`` (a C++ launcher instead of Python glue: ~40 % less overhead per call),
  ``cpp.vec_isa_ok`` (no test builds of vector instruction sets) and ``cpp.threads=1``: a
  control step is dozens of tiny loops, and an OpenMP barrier after each cost more than the
  second core gave back — measured 166 µs per step single-threaded against
  6.7 ms with two threads at B = 240 when another process shared the machine. Run several
  rollouts in parallel (processes, Ray cells) to use more cores. A loop of control periods of
  a small batch adds :data:`SMALL_LOOP_OPTIONS` (stacks fused into their consumers instead of
  a buffer allocated every period).
* Graphs per (controller and robot structure, chunk, dtype, device, grad mode, record, and for
  a loop of periods whether the batch is small, :data:`SMALL_LOOP_BATCH`): a static one for
  the first batch size (the fastest code), and when a second size comes (ACROA's populations
  change size every iteration) one with a dynamic batch dimension that serves every size >= 2
  (of its half, for a loop: 2-64 and 65 up); inductor caches kernels on disk, so another
  process compiles the same configuration in a few seconds.
* With autograd (the gradient pretraining) the graph saves only each chunk's inputs and the
  backward pass recomputes the chunk (:data:`GRAD_OPTIONS`): cheaper than keeping ~170 tiny
  activations per chunk. The first steps of such a rollout run eagerly until the state's
  requires_grad pattern is steady, so that one graph is compiled, not two.
* ``compile="auto"`` is a tiered JIT (:func:`pays_back`): a configuration runs eagerly until
  a compile pays back — the eager work still to come (what is left of this rollout, as much
  again as its earlier rollouts in this process took, and the rest of an optimiser's stage,
  :func:`stage`) against what its compile is expected to cost (:func:`expected_compile_seconds`:
  measured per configuration and kept next to inductor's cache, so a warm cache is expected
  warm, ~0.4-5 s, and a new configuration cold, ~5 s per control period of the graph). Short
  rollouts stay eager, a compile late in a short stage is not started, ACROA's populations and
  the gradient passes compile at their first rollouts. Eager seconds are not carried from one
  run to the next: a 50-step test rollout then compiled because earlier runs on the machine
  had run its configuration for minutes.
* Every compile is logged (:data:`JitCache.log`, :func:`compile_report`; ``ARNAC_JIT_LOG=1``
  prints each and the table at exit), and :func:`on_compile` listeners hear when one runs
  (train's progress bars say "compiling…").
* Plant substeps (``spec.substeps`` > 1) are a loop inside the integrator function handed to
  :func:`run_steps` (:func:`~arnac_torch.sim.simulation.plant_step`); the graph unrolls it (but
  see the next point), and the number of substeps is part of a configuration's key. The graph
  grows with it, and so does its compile: "auto" weighs a new compile as :func:`compile_cost`
  times the substeps and the periods per call (and :data:`GRAD_COMPILE_FACTOR` with autograd).
* An RK4 plant on an arm of n >= 5 joints (one period per call) without autograd runs its
  stages and substeps as one ``torch.while_loop`` instead (:func:`loops_stages`,
  :func:`~arnac_torch.sim.simulation.rk4_loop`): the graph holds one forward dynamics, whatever
  the substeps, and compiles in about half the time (:data:`STAGE_LOOP_COMPILE_FACTOR`, in
  place of the substeps). A loop that cannot be compiled falls back to the unrolled form.
* A configuration that cannot be compiled (no C++ compiler, an untraceable controller) warns
  once, with the reason, and runs the eager loop: same numbers, slower.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch._functorch.config

#: "auto" is a tiered JIT: a configuration runs eagerly until a compile pays back (rent or
#: buy, :func:`pays_back`): the eager work a compile would save — what is left of this rollout,
#: projected from its first ``PROBE_STEPS`` steps, plus as much again as this configuration's
#: earlier rollouts took (the expected future) — must reach the compile's expected cost
#: (:func:`expected_compile_seconds`). A compile the rest of the run cannot pay back (a late
#: step of a short stage) is not started.
#:
#: A compile's expected cost: what this configuration's last compile from the same on-disk
#: cache took (a warm cache: tracing and loading, ~3-5 s), measured and kept in
#: :data:`COST_FILE` next to inductor's cache; ``COMPILE_SECONDS`` if that cache has compiled
#: it but no warm time is known yet; for a configuration the cache has never seen, a cold
#: compile: ``COLD_COMPILE_SECONDS`` per unit of :attr:`Runner.compile_scale`.
COMPILE_SECONDS = 5.0
#: A cold compile of one control period of a two-joint arm (the unit of
#: :attr:`Runner.compile_scale`: periods per call times plant substeps (or, for a loop of RK4
#: stages, :data:`STAGE_LOOP_COMPILE_FACTOR`), times (n / 2)² for n > 2
#: joints); measured on the 2-core machine (empty cache): two-link 4-10 s for a recorded
#: deployment graph of one period, 10-13 s for ACROA's loop (one period), 44-52 s for the
#: gradient graph of 4 periods with autograd (scale 8); the Panda's (n = 7) graphs of one
#: period 31-38 s static and 62 s with a dynamic batch (ACROA's populations): 6-12x the
#: two-link arm's, so (n / 2)² (12.25; n / 2, 3.5, expected 17.5 s, and a panda_quick run that
#: compiled ACROA's graph on that estimate took 90 s instead of 38 s).
COLD_COMPILE_SECONDS = 5.0
#: A graph with autograd is a forward and a backward graph (and the recomputing partition):
#: its compile weighs this many forward compiles.
GRAD_COMPILE_FACTOR = 2.0
#: A compiled control period's cost relative to an eager one (two-link, B = 1 to 50: ~0.1): a
#: compile saves ``1 - COMPILED_FRACTION`` of the eager work it replaces.
COMPILED_FRACTION = 0.1
#: The measured compile seconds per configuration, in inductor's cache directory (a fresh
#: ``TORCHINDUCTOR_CACHE_DIR`` starts with none: every compile is expected cold).
COST_FILE = "arnac_torch_jit.json"
PROBE_STEPS = 16
#: The probe's first steps are not timed (the first eager calls pay one-off costs).
PROBE_SKIP = 4
#: Control periods per call of the eager loop (run_steps): fewer slices of the step inputs,
#: stacks of the trace and Python between them than one period per call.
EAGER_CHUNK = 50
#: A configuration's first batch size gets a static graph when at least this large (static code
#: is faster per step; for a handful of robots inductor's static code was slower, measured
#: ~675 µs against ~90 µs per step at B = 2, so small batches start dynamic). With autograd the
#: first size is always static: the gradient pretraining keeps one batch size (its starts), and
#: its static graph was faster (24 starts x 3000 steps forward + backward: 0.78 s against 1.3 s).
STATIC_MIN_BATCH = 32
#: Unrolled control periods per compiled call, by number of joints (see :func:`chunk_for`).
MAX_CHUNK = 4
#: ... and for a recorded rollout (a deployment: one long rollout per configuration, where the
#: compile is most of the cost): the two-link nnbc arm at B = 1 compiled in ~31 s cold / 2.2 s
#: warm with 4 periods per call, ~11-17 s / 1.0 s with 2 and ~5-9 s / ~1 s with 1, and ran
#: 26, 36 and 60 µs per step: over a 10-s rollout (10 000 steps) one period per call costs
#: 0.35 s more and its compile ~20 s (cold) less.
RECORD_CHUNK = 1
#: ``cpp.vec_isa_ok``: trust /proc/cpuinfo for the vector instruction sets instead of
#: test-building and loading each one in a fresh Python process (~10 processes, ~1 s of every
#: process's first compile, warm cache included). With ``simdlen=1`` none is used anyway.
#: Not ``memory_planning`` (the intermediate buffers of a call in one pooled allocation: 176
#: against 190 µs per call of 4 periods at two-link B = 50): its planner recursed past Python's
#: limit on the Panda's graphs (InductorError: RecursionError), and the 7-joint arm fell back to
#: the eager loop.
#: ``unsafe_marked_cacheable_functions``: let inductor's on-disk caches keep graphs with a
#: ``torch.while_loop`` (:func:`~arnac_torch.sim.simulation.run_loop`), which they bypass by
#: default:
#: every process lowered ACROA's loop again (~5-6 s with a warm C++ cache, against ~2 s for a
#: cached graph). The loop's body and condition are sub-GraphModules, and their code is part of
#: the cache key (the key pickles the graph module with its submodules); a test edits a law
#: after a compile and checks that the edited loop is compiled, not loaded.
INDUCTOR_OPTIONS = {
    "cpp.simdlen": 1,
    "cpp_wrapper": True,
    "cpp.threads": 1,
    "cpp.vec_isa_ok": True,
    "unsafe_marked_cacheable_functions": {"torch.ops.higher_order.while_loop": torch.__version__},
}
#: Inductor's options on top of :data:`INDUCTOR_OPTIONS` for a loop of control periods
#: (:func:`~arnac_torch.sim.simulation.run_loop`) of at most :data:`SMALL_LOOP_BATCH` robots:
#: ``force_pointwise_cat``. On a CPU inductor makes every ``torch.stack``/``cat`` a buffer of
#: its own (a ``ConcatKernel``), and in the while loop's body every buffer is allocated and
#: freed in every control period: perf put ~45 % of a two-link B = 50 period in malloc/free
#: and tensor handles, ~36 % in the kernel and libm. Pointwise, the stacks fuse into their
#: consumers: the two-link nnbc loop's body went from 36 allocations and 23 loops per period to
#: 28 and 12, with the same values to the bit; µs per period (dynamic graph, alternated
#: processes) 21.5 -> 11.3 at B = 3, 26.5 -> 20.5 at B = 25, 35 -> 29.5 at B = 50, 50 -> 45 at
#: B = 100, about the same at B = 150. Larger batches recompute the stacks' inputs in every
#: consumer instead: ~15 % slower at B = 500 (161-199 against 186-286 µs), and paper.yaml's
#: ACROA stage (populations of 227-251 robots) took 35.7 s against 30.2 s. The Panda (a loop
#: of RK4 stages, not of periods) ran slower with it at B = 500 (6.3e4 against 9e4 /s).
SMALL_LOOP_OPTIONS = {"force_pointwise_cat": True}
SMALL_LOOP_BATCH = 64
#: AOTAutograd's options for a graph with autograd: save only the chunk's inputs and recompute
#: the chunk in the backward pass (``activation_memory_budget=0``, activation checkpointing of
#: the compiled region). The default partition saved ~170 tiny tensors per chunk, and their
#: allocation cost more than recomputing them: 24 starts x 3000 steps forward + backward took
#: 0.40 s against 0.78 s. The maths and the gradient are the same (to round-off, 2e-15).
GRAD_OPTIONS = {"activation_memory_budget": 0.0}

#: Positions of the controller, the carried state and the step inputs in the arguments of
#: :func:`~arnac_torch.sim.simulation.run_steps`, which a :class:`Runner` is called with.
_CONTROLLER, _STATE, _SERIES = 0, 6, 7


@dataclass(frozen=True)
class CompileRecord:
    """One compile of this process (:data:`JitCache.log`): what configuration, which graph
    (``kind`` "static" for one batch size, "dynamic" for every size >= 2), why it was compiled
    (``reason``) and what it cost (``seconds``; a graph inductor finds in its on-disk cache
    is cheaper: tracing and loading only)."""

    name: str  # controller/robot/integrator: "AdaptiveRBF/two_link/rk4", "PD/panda/rk4 stage-loop"
    kind: str  # "static" or "dynamic"
    batch: int
    grad: bool
    record: bool
    chunk: int  # control periods per call (unrolled), or 0: a while loop (run_loop)
    dtype: str
    reason: str  # "compile=True", or "auto: ..." with the cost model's numbers
    seconds: float

    def line(self) -> str:
        periods = f"chunk={self.chunk}" if self.chunk else "loop"
        flags = f"grad={int(self.grad)} record={int(self.record)} {periods}"
        return (
            f"{self.seconds:7.2f} s  {self.kind:7s} B={self.batch:<5d} {flags}  {self.name} "
            f"{self.dtype}  ({self.reason})"
        )


#: Print every compile to stderr as it happens, and the table at exit (``ARNAC_JIT_LOG=1``).
LOG_ENV = "ARNAC_JIT_LOG"


@dataclass
class JitCache:
    """What the tiered JIT knows in this process, on one object (not as module globals), so
    that a test or a long-lived process can start afresh with ``compiled.CACHE = JitCache()``.
    Every dict is keyed by a configuration (:func:`_key`)."""

    compiled_fns: dict[tuple, Callable] = field(default_factory=dict)  # (function, small_loop)
    batch_sizes: dict[tuple, set[int]] = field(default_factory=dict)  # sizes compiled for
    traced_code: dict[tuple, tuple] = field(default_factory=dict)  # code its graphs traced
    failed: dict[tuple, str] = field(default_factory=dict)  # could not compile, and why
    loop_failed: dict[tuple, str] = field(default_factory=dict)  # no while loop, and why
    dynamic: set[tuple] = field(default_factory=set)  # a graph for every batch size >= 2
    eager_seconds: dict[tuple, float] = field(default_factory=dict)  # eager s run by "auto"
    eager_sizes: dict[tuple, set[int]] = field(default_factory=dict)  # sizes run eagerly
    compile_seconds: list[float] = field(default_factory=list)  # this process's compiles
    cost_path: Path | None = None  # the COST_FILE read into cost_table
    digests: dict[tuple, str] = field(default_factory=dict)  # code_fingerprint -> code_digest
    cost_table: dict[str, dict] = field(default_factory=dict)
    log: list[CompileRecord] = field(default_factory=list)  # every compile, with its reason
    rows_ahead: int | None = None  # robots the current stage will still roll out (stage())

    def costs(self) -> dict[str, dict]:
        """The measured compiles of :data:`COST_FILE` (read once per cache directory)."""
        path = _cost_path()
        if self.cost_path != path:
            self.cost_path, self.cost_table = path, _read_costs(path)
        return self.cost_table

    def remember(self, name: str, seconds: float, scale: float, warm: bool | None = None) -> None:
        """Keep a measured compile: ``warm`` says whether inductor found the graph in its
        cache (a cold compile updates the cold cost, a warm one the warm cost); None (not
        known): the first of ``name`` with this cache is its cold cost, later ones its warm
        cost. Keyed by inductor's answer, a compile the cache missed (its key changed with an
        option) cannot pass for a 15-s warm compile that no later rollout would pay back."""
        table = self.costs()
        entry = table.setdefault(name, {})
        if warm is None:
            warm = "cold" in entry
        if warm:
            entry["warm"] = seconds
        else:
            entry.update(cold=seconds, scale=scale)
        _write_costs(self.cost_path, table)

    def forget_graphs(self) -> None:
        """A traced method changed: the graphs (and what was learnt of them) are stale."""
        torch._dynamo.reset()
        known = (self.traced_code, self.batch_sizes, self.dynamic, self.eager_sizes)
        for entries in (*known, self.loop_failed):
            entries.clear()


CACHE = JitCache()
#: Held while the JIT decides, probes or compiles (and while :func:`runner` picks a backend), so
#: that rollouts started from several threads keep its bookkeeping whole and compile a graph
#: once. A compiled rollout's steady calls do not take it (its kernels release the GIL).
LOCK = threading.RLock()


def _report_at_exit() -> None:
    if CACHE.log:
        print(f"arnac_torch compiles of this process:\n{compile_report()}", file=sys.stderr)


if os.environ.get(LOG_ENV):
    atexit.register(_report_at_exit)


def compile_report(log: list[CompileRecord] | None = None) -> str:
    """This process's compiles, one line each, and their total (``CACHE.log``)."""
    log = CACHE.log if log is None else log
    lines = [r.line() for r in log]
    lines.append(f"{sum(r.seconds for r in log):7.2f} s  total, {len(log)} compiles")
    return "\n".join(lines)


def compile_cost() -> float:
    """The expected seconds of a cold compile per unit of scale: :data:`COLD_COMPILE_SECONDS`.
    Not a mean of the cold compiles measured with this cache: they mix configurations (a
    Panda's periods compile ~8x slower than the two-link arm's), and such a mean once made
    paper.yaml expect 114 s for a 20-s compile and run ACROA and the gradient stage eagerly
    for minutes (701 s end to end against ~110 s)."""
    return COLD_COMPILE_SECONDS


def _cost_path() -> Path:
    from torch._inductor.runtime.cache_dir_utils import cache_dir

    return Path(cache_dir()) / COST_FILE


def _read_costs(path: Path) -> dict[str, dict]:
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return table if isinstance(table, dict) else {}


def _write_costs(path: Path, table: dict) -> None:
    """Atomically (another process may read it meanwhile); a read-only cache keeps none."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(table, indent=0, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass


def expected_compile_seconds(name: str, scale: float = 1.0) -> float:
    """What compiling configuration ``name`` (:meth:`Runner.cost_name`) is expected to cost:
    its last warm compile with this on-disk cache, :data:`COMPILE_SECONDS` if the cache has
    compiled it once, else a cold compile (:func:`compile_cost`) times ``scale``."""
    if not torch._inductor.config.fx_graph_cache:  # no on-disk cache: every compile is cold
        return compile_cost() * scale
    known = CACHE.costs().get(name)
    if known is None:
        return compile_cost() * scale
    return float(known.get("warm", min(COMPILE_SECONDS, known.get("cold", COMPILE_SECONDS))))


@contextmanager
def stage(rows: int):
    """Tell "auto" that the rollouts run in this block will cover about ``rows`` robots in all
    (an optimiser's budget over its seeds): a compile then pays back against the whole stage
    ahead, not only against what the stage has run so far. Without it a long stage (the
    gradient pretraining of paper.yaml) ran eagerly until its past work reached the expected
    cost of a cold compile: 64 s of eager passes before a 49-s compile."""
    previous = CACHE.rows_ahead
    CACHE.rows_ahead = int(rows)
    try:
        yield
    finally:
        CACHE.rows_ahead = previous


def pays_back(
    remaining: float, earlier: float, cost: float, fraction: float = COMPILED_FRACTION
) -> bool:
    """Rent or buy: compile when the eager seconds a compile would save reach its ``cost``.
    ``remaining``: this rollout's eager seconds still to run; ``earlier``: the eager seconds
    this configuration's earlier rollouts took, the estimate of what is still to come (as many
    again: the run is taken to be halfway through); a compiled step costs ``fraction`` of an
    eager one. Never more than about twice the better of the two choices."""
    return (remaining + earlier) * (1.0 - fraction) >= cost


def _cache_answers() -> tuple[int, int, int]:
    """Inductor's FX-graph cache answers so far: (hits, misses, bypasses)."""
    counters = torch._dynamo.utils.counters["inductor"]
    return (
        counters["fxgraph_cache_hit"],
        counters["fxgraph_cache_miss"],
        counters["fxgraph_cache_bypass"],
    )


def _fresh_series(args: tuple) -> tuple:
    """``args`` with the step inputs copied to storage offset 0. A loop's length is dynamic,
    and with it dynamo makes the inputs' storage offset symbolic and specialises 0 against
    >= 2: a rollout that started compiled at step 0 and one that switched to the loop after the
    tiered JIT's probe would need two graphs."""
    series = args[_SERIES]
    fresh = type(series)(*(t.clone() for t in series))
    return (*args[:_SERIES], fresh, *args[_SERIES + 1 :])


def _grad_signature(state) -> tuple:
    tensors = (state.q, state.qd, state.squared_error, *state.controller)
    return tuple(t.requires_grad for t in tensors)


def chunk_for(dof: int, record: bool = False) -> int:
    """Steps per compiled call: 4 for the two-link arm, 1 for a 7-joint arm (the graph of one
    RK4 step of a 7-joint arm is large enough on its own; unrolling only costs compile time),
    and :data:`RECORD_CHUNK` for a recorded rollout (a deployment, which runs once)."""
    return max(1, min(RECORD_CHUNK if record else MAX_CHUNK, 8 // dof))


def loops_periods(dof: int, record: bool, grad: bool) -> bool:
    """Whether a compiled rollout runs its control periods as one while loop
    (:func:`~arnac_torch.sim.simulation.run_loop`): no trace to record, no autograd, and an arm
    whose unrolled chunk holds more than one period (:func:`chunk_for`)."""
    return not (record or grad) and chunk_for(dof) > 1


#: A configuration whose RK4 stages are one loop (:func:`loops_stages`) is expected to compile
#: in this fraction of its unrolled period's time. The Panda's new configurations (B = 500,
#: static; the C++ headers warm), unrolled -> looped: PD 35.5 -> 17.4 s, CTC 57.5 -> 25.1 s,
#: nnbc 40.2 -> 22.4 s; the benchmark's nnbc graphs, empty cache: static B = 50 34.9 -> 21.6 s,
#: dynamic 37.3 -> 20.5 s.
STAGE_LOOP_COMPILE_FACTOR = 0.5


def loops_stages(spec, grad: bool) -> bool:
    """Whether a compiled rollout runs its plant's RK4 stages (and substeps) as one while loop
    (:func:`~arnac_torch.sim.simulation.rk4_loop`): RK4, on an arm whose one control period is a
    graph of its own (:func:`chunk_for` 1: n >= 5 joints), without autograd. Four forward
    dynamics of a 7-joint arm are most of its graph, and the loop traces and compiles one: the
    Panda's cold compiles took half the time (:data:`STAGE_LOOP_COMPILE_FACTOR`), and the speed
    moved within about ±10 % (side by side in one process, molecule-steps/s unrolled ->
    looped: static B = 500 1.11-1.22e5 -> 1.26-1.28e5, B = 50 6.4-7.2e4 -> 7.4-8.1e4; dynamic
    B = 240 1.20-1.25e5 -> 1.12-1.15e5, B = 500 1.14-1.26e5 -> 0.95-1.04e5, B = 507
    1.20-1.29e5 -> 1.33-1.35e5). The two-link arm keeps its unrolled stages: its rollouts are
    one loop of control periods (:func:`~arnac_torch.sim.simulation.run_loop`) that pays ~18 µs
    per iteration at B = 50, which a loop of stages would pay four times over. With autograd
    the stages stay unrolled (the recomputing partition of :data:`GRAD_OPTIONS` is made for
    unrolled chunks)."""
    return spec.integrator == "rk4" and chunk_for(spec.robot.dof) == 1 and not grad


def _compiled(function: Callable, small_loop: bool = False):
    """The compiled :func:`~arnac_torch.sim.simulation.run_steps` or
    :func:`~arnac_torch.sim.simulation.run_loop` (handed in by ``simulate``: this module imports
    nothing of the simulation, so that there is no import cycle); ``small_loop``: with
    :data:`SMALL_LOOP_OPTIONS` (a separate compiled function: dynamo keeps the graphs of
    each apart, as graphs of another backend)."""
    if (function, small_loop) not in CACHE.compiled_fns:
        # One code object serves every configuration: allow more than dynamo's default 8.
        config = torch._dynamo.config
        config.cache_size_limit = max(config.cache_size_limit, 64)
        config.accumulated_cache_size_limit = max(config.accumulated_cache_size_limit, 512)
        options = {**INDUCTOR_OPTIONS, **(SMALL_LOOP_OPTIONS if small_loop else {})}
        CACHE.compiled_fns[function, small_loop] = torch.compile(
            function, fullgraph=True, dynamic=None, options=options
        )
    return CACHE.compiled_fns[function, small_loop]


def _needs_grad(controller, spec) -> bool:
    if not torch.is_grad_enabled():
        return False
    if getattr(controller, "differentiable", False):
        return True
    if any(p.requires_grad for p in (*controller.parameters(), *controller.buffers())):
        return True  # buffers too: gains tuned by gradient are tensors of the autograd graph
    return any(isinstance(v, torch.Tensor) and v.requires_grad for v in (spec.q0, spec.qd0))


def _key(controller, spec, batch, record, grad) -> tuple:
    """A configuration: what its graphs are specialised on. The last entry says, for a rollout
    that compiles a loop of control periods (:func:`loops_periods`), whether its batch is small
    (:data:`SMALL_LOOP_BATCH`: compiled with :data:`SMALL_LOOP_OPTIONS`; its unrolled fallback
    keeps the entry, not the options); None for the others."""
    robot = spec.robot
    loops = loops_periods(robot.dof, record, grad)
    return (
        type(controller),
        type(robot),
        getattr(robot, "name", None),
        robot.dof,
        spec.integrator,
        spec.substeps,
        batch == 1,
        record,
        grad,
        spec.dtype,
        str(spec.device),
        batch <= SMALL_LOOP_BATCH if loops else None,
    )


def code_fingerprint(controller, robot) -> tuple:
    """The identity of every method the step can reach through the controller's and the robot's
    classes (and their sub-modules'). Dynamo guards the objects it traced, but not a method
    replaced on a class afterwards (an edited law, a monkeypatch); a changed fingerprint makes
    :func:`runner` drop the cached graphs, so the compiled path always runs today's code.

    torch's own base classes (``nn.Module``, ``object``) are left out: dynamo patches
    ``nn.Module.__init__`` and ``__setstate__`` on its first compile, which would change the
    fingerprint after every process's first compile and drop the graphs just built."""
    return tuple(
        (klass.__qualname__, name, id(func), id(func.__code__))
        for klass, name, func in _traced_methods(controller, robot)
    )


def _traced_methods(controller, robot):
    classes = {type(robot)}
    for module in controller.modules():
        classes.add(type(module))
        classes.update(type(v) for v in vars(module).values() if hasattr(v, "forward_dynamics"))
    for cls in sorted(classes, key=lambda c: (c.__module__, c.__qualname__)):
        for klass in cls.__mro__:
            if klass is object or klass.__module__.split(".")[0] == "torch":
                continue
            for name, value in vars(klass).items():
                func = getattr(value, "__func__", value)
                if getattr(func, "__code__", None) is not None:
                    yield klass, name, func


def code_digest(controller, robot) -> str:
    """A digest of the code :func:`code_fingerprint` names, the same in every process (the
    bytecode and constants, not object ids): an edited law is a configuration of its own in
    :data:`COST_FILE`, expected to compile cold."""
    # torch's version and the compile options: either changes inductor's cache keys
    options = repr(sorted(INDUCTOR_OPTIONS.items())) + repr(sorted(GRAD_OPTIONS.items()))
    digest = hashlib.sha1((torch.__version__ + options).encode())

    def add(code) -> None:  # nested code objects by their own bytecode, not their address
        digest.update(code.co_code)
        for const in code.co_consts:
            if hasattr(const, "co_code"):
                add(const)
            else:
                digest.update(repr(const).encode())

    for klass, name, func in _traced_methods(controller, robot):
        digest.update(f"{klass.__module__}.{klass.__qualname__}.{name}".encode())
        add(func.__code__)
    return digest.hexdigest()[:16]


def _warn_once(key, reason: str) -> None:
    if key in CACHE.failed:
        return
    CACHE.failed[key] = reason
    warnings.warn(
        f"arnac_torch: the compiled rollout is not available ({reason}); running the eager "
        "loop (same results, slower)",
        RuntimeWarning,
        stacklevel=4,
    )


#: Called with ``True`` before a configuration's first compiled call (a compile may run: from
#: a second to a minute) and with ``False`` after it; :func:`on_compile` adds one for a while.
LISTENERS: list[Callable[[bool], None]] = []


@contextmanager
def on_compile(callback: Callable[[bool], None]):
    """``callback(True)`` when a compile starts and ``callback(False)`` when it ends, within
    the ``with`` block (train's progress bars say "compiling" so)."""
    LISTENERS.append(callback)
    try:
        yield callback
    finally:
        LISTENERS.remove(callback)


def _notify(compiling: bool) -> None:
    for callback in list(LISTENERS):
        try:
            callback(compiling)
        except Exception as exc:  # noqa: BLE001 - a display must not stop a rollout
            warnings.warn(f"arnac_torch: compile listener failed: {exc}", stacklevel=3)


@dataclass
class Runner:
    """Runs ``chunk`` control periods per call (a compiled while loop, :attr:`loop`: any
    number >= 2 of them): the eager reference (``backend`` "eager"), the compiled path
    ("compiled"), or "tiered" ("auto" before it has decided: eager steps, timed,
    until :data:`PROBE_STEPS` tell what the rollout would cost eagerly)."""

    backend: str
    chunk: int
    key: tuple | None = None
    batch: int = 1
    calls: int = 0
    steps: int = 0  # control periods of the whole rollout
    grad: bool = False
    compiled_chunk: int = 1
    done: int = 0
    seconds: float = 0.0  # eager seconds of this rollout's probe
    settling: bool = False
    reference: Callable | None = None  # simulation.run_steps: the eager steps (and compiled)
    #: simulation.run_loop, compiled instead of ``reference`` for an unrecorded rollout without
    #: autograd: the rollout's periods in one call (any number >= 2 of them)
    loop: Callable | None = None
    unrolled_chunk: int = 1  # the periods per call of run_steps, should the loop fail
    compile_scale: float = 1.0  # a new compile's cost in compile_cost() units (graph size)
    reason: str = "compile=True"  # why this rollout compiles (CompileRecord.reason)
    digest: str = ""  # code_digest of the controller and the robot
    rollouts_ahead: float = 0.0  # rollouts of this size the stage will still run (stage())
    loop_stages: bool = False  # the compiled calls loop the RK4 stages (loops_stages())
    small_batch: bool = False  # a loop of periods would be a small one (the key's last entry)

    def __post_init__(self) -> None:
        if self.backend == "compiled" and self.grad:
            self._settle()

    @property
    def target(self) -> Callable:
        """The function compiled: run_loop where it serves, else run_steps."""
        return self.loop or self.reference

    @property
    def small_loop(self) -> bool:
        """Whether the compiled function is a loop of a small batch (:data:`SMALL_LOOP_OPTIONS`)."""
        return self.loop is not None and self.small_batch

    def _compiled(self) -> Callable:
        return _compiled(self.target, self.small_loop)

    def takes(self, periods: int) -> bool:
        """Whether a call of ``periods`` control periods runs here (else: the eager steps)."""
        if self.backend == "compiled" and self.loop is not None and not self.settling:
            return periods >= 2  # a loop's length is dynamic, but 0/1 sizes are specialised
        return periods == self.chunk

    @property
    def runs_eagerly(self) -> bool:
        """Whether the next call runs the eager steps (the reference, or the tiered probe)."""
        return self.backend in ("eager", "tiered")

    def _inputs(self, args: tuple) -> tuple:
        """The arguments the compiled function is called with (a loop's, at offset 0)."""
        return _fresh_series(args) if self.loop is not None else args

    def _settle(self) -> None:
        """With autograd the state's requires_grad pattern changes over the first steps (q(0)
        is a constant, q(dt) depends on the parameters); a graph traced then would be
        recompiled a step later. Run single eager steps until the pattern is steady."""
        self.settling, self.chunk = True, 1

    def __call__(self, *args):
        if self.backend == "eager":
            return self.reference(*args)
        if self.calls and not self.settling and self.backend == "compiled":
            self.calls += 1  # the steady state: compiled for this batch already
            return self._compiled()(*self._inputs(args))
        with LOCK:
            return self._decide(*args)

    def _decide(self, *args):
        if self.key in CACHE.failed:  # another thread's compile of this configuration failed
            self.backend = "eager"
            return self.reference(*args)
        if self.backend == "tiered":
            return self._probe(*args)
        if self.settling:
            out = self.reference(*args)
            self.done += args[_SERIES].time.shape[0]
            if _grad_signature(out[0]) == _grad_signature(args[_STATE]) or self.done >= 8:
                self.settling, self.chunk = False, self.compiled_chunk
            return out
        with torch._functorch.config.patch(**GRAD_OPTIONS) if self.grad else nullcontext():
            return self._first_call(args)

    def _first_call(self, args):
        sizes = CACHE.batch_sizes.setdefault(self.key, set())
        ready = self.batch in sizes or (self.batch > 1 and self.key in CACHE.dynamic)
        sizes.add(self.batch)
        if ready:
            return self._compile(args)
        _notify(True)
        try:
            return self._compile(args)
        finally:
            _notify(False)

    def _compile(self, args):
        counters = torch._dynamo.utils.counters
        graphs = counters["stats"]["unique_graphs"]
        answers = _cache_answers()
        inputs = self._inputs(args)
        start = time.perf_counter()
        try:
            # The step inputs: a loop's length is dynamic (one graph for every rollout length);
            # an unrolled chunk's are static, or dynamo would make their length dynamic (it saw
            # other chunk lengths on the same code) and with it their storage offset, which it
            # specialises to >= 2: the first chunk of the next rollout (offset 0) recompiled.
            for t in inputs[_SERIES]:
                if self.loop is not None:
                    torch._dynamo.maybe_mark_dynamic(t, 0)
                else:
                    torch._dynamo.mark_static(t)
            if self.graph_kind() == "dynamic":
                # A second batch size for this configuration (ACROA's populations change size
                # every iteration; "auto" may have seen them on the eager loop already):
                # compile one graph for every size >= 2. A population network's parameters
                # carry the batch dimension too; dynamo would otherwise keep every parameter's
                # shape static. An unrolled graph's first size keeps its static graph, which is
                # faster per step.
                mark_batch_dynamic(args[_CONTROLLER], args[_STATE])
                with torch._dynamo.config.patch(force_parameter_static_shapes=False):
                    out = self._compiled()(*inputs)
                CACHE.dynamic.add(self.key)
                kind = "dynamic"
            else:
                out = self._compiled()(*inputs)
                kind = "static"
        except Exception as exc:  # noqa: BLE001 - any compile failure means: run eagerly
            reason = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:200]}"
            if self.loop is not None or self.loop_stages:  # e.g. a controller whose tensors
                self._unroll(reason)  # alias one another: compile without while loops
                return self.reference(*args)
            _warn_once(self.key, reason)
            self.backend = "eager"
            return self.reference(*args)
        seconds = time.perf_counter() - start
        new_graph = counters["stats"]["unique_graphs"] > graphs
        if new_graph:
            hit, missed, bypassed = (a > b for a, b in zip(_cache_answers(), answers, strict=True))
            CACHE.compile_seconds.append(seconds)
            # Cold if the cache missed, warm if it hit. A graph inductor cannot keep (bypassed)
            # costs its full compile in every process: the old rule (first cold, later warm)
            # then records what a later run really pays. The forward graph alone is seen here:
            # a backward graph is lowered at its first pass.
            warm = None if bypassed or not (hit or missed) else not missed
            CACHE.remember(self.cost_name(kind), seconds, self.compile_scale, warm)
            self._log(kind, seconds)
        self.calls = 1
        return out

    def _unroll(self, reason: str) -> None:
        """A while loop (of control periods, or of RK4 stages) could not be compiled: the rest
        of this rollout runs eagerly, and later rollouts of this configuration compile unrolled
        periods and stages."""
        if self.key not in CACHE.loop_failed:
            warnings.warn(
                f"arnac_torch: no compiled while loop for this rollout ({reason}); compiling "
                "unrolled control periods instead (same results)",
                RuntimeWarning,
                stacklevel=5,
            )
        CACHE.loop_failed[self.key] = reason
        CACHE.batch_sizes.get(self.key, set()).discard(self.batch)
        CACHE.dynamic.discard(self.key)
        self.loop, self.loop_stages, self.backend = None, False, "eager"  # the rest: eagerly
        self.chunk = self.compiled_chunk = self.unrolled_chunk

    def graph_kind(self) -> str:
        """ "dynamic" (one graph for every batch size >= 2) for a configuration seen at several
        sizes (compiled or eager), for small batches without autograd and for a loop
        (run_loop) of more than one robot, else "static"."""
        sizes = CACHE.batch_sizes.get(self.key, set()) | CACHE.eager_sizes.get(self.key, set())
        small = self.batch < STATIC_MIN_BATCH and not self.grad
        varied = len(sizes | {self.batch}) > 1
        if self.loop is not None:
            # A loop's static code was no faster (two-link, B = 240: 0.26 against 0.27 s per
            # rollout), and one dynamic graph spares ACROA's stage its second compile.
            return "dynamic" if self.batch > 1 else "static"
        # Not history-dependent (an earlier run's dynamic graph is no reason to start dynamic):
        # the same graphs every run is what makes the second run find them in inductor's cache;
        # starting dynamic after a run that compiled static-then-dynamic cost paper.yaml two
        # cold dynamic compiles (~20 s each) in its second run.
        return "dynamic" if self.batch > 1 and (varied or small) else "static"

    def base_name(self) -> str:
        """The configuration's name in :data:`COST_FILE`: its key, chunk and a digest of the
        traced code (the same in every process)."""
        key = self.key
        # The key's last entry (a small loop) is named by the loop's "small-<its options>"
        # alone, so that the other configurations keep the names (and the measured costs) of
        # earlier releases.
        parts = [f"{key[0].__module__}.{key[0].__qualname__}", *map(str, key[1:-1])]
        periods = "loop" if self.loop is not None else f"chunk{self.compiled_chunk}"
        options = repr(sorted(SMALL_LOOP_OPTIONS.items())).encode()
        small = [f"small-{hashlib.sha1(options).hexdigest()[:8]}"] if self.small_loop else []
        # the key is the same as an unrolled graph's (of an earlier release, or a fallback)
        stages = ["stage-loop"] if self.loop_stages else []
        return "|".join([*parts, periods, *small, *stages, self.digest])

    def cost_name(self, kind: str | None = None) -> str:
        """The name of one graph of the configuration: :meth:`base_name`, the graph kind
        (:meth:`graph_kind`) and, for a static graph, the batch size."""
        kind = kind or self.graph_kind()
        return f"{self.base_name()}|{kind}" + (f"|B{self.batch}" if kind == "static" else "")

    def _log(self, kind: str, seconds: float) -> None:
        key = self.key
        name = f"{key[0].__name__}/{key[2] or key[1].__name__}/{key[4]}" + (
            f"x{key[5]}" if key[5] > 1 else ""
        )
        name += " stage-loop" if self.loop_stages else ""
        record = CompileRecord(
            name,
            kind,
            self.batch,
            self.grad,
            key[7],
            0 if self.loop is not None else self.chunk,
            str(key[9]).split(".")[-1],
            self.reason,
            seconds,
        )
        CACHE.log.append(record)
        if os.environ.get(LOG_ENV):
            print(f"arnac_torch compile: {record.line()}", file=sys.stderr, flush=True)

    def _probe(self, *args):
        start = time.perf_counter()
        out = self.reference(*args)
        if self.done >= PROBE_SKIP:
            self.seconds += time.perf_counter() - start
        self.done += args[_SERIES].time.shape[0]
        if self.done < min(PROBE_STEPS, self.steps):
            return out
        # The rollout's eager cost, projected; a backward pass through eager steps costs about
        # as much again.
        timed = max(1, self.done - PROBE_SKIP)
        per_step = self.seconds / timed * (2.0 if self.grad else 1.0)
        projected, remaining = per_step * self.steps, per_step * (self.steps - self.done)
        spent = CACHE.eager_seconds.get(self.key, 0.0)
        ahead = projected * self.rollouts_ahead  # the rest of the stage, where it is known
        CACHE.eager_sizes.setdefault(self.key, set()).add(self.batch)
        cost = expected_compile_seconds(self.cost_name(), self.compile_scale)
        if self.done < self.steps and pays_back(remaining + ahead, spent, cost):
            self.backend, self.chunk = "compiled", self.compiled_chunk
            self.reason = (
                f"auto: {remaining:.2f} s left + {ahead:.2f} s in the stage ahead + "
                f"{spent:.2f} s before >= {cost:.2f} s compile"
            )
            if self.grad and _grad_signature(out[0]) != _grad_signature(args[_STATE]):
                self._settle()
        else:
            self.backend, self.chunk = "eager", EAGER_CHUNK
            CACHE.eager_seconds[self.key] = spent + projected
        return out

    @property
    def used(self) -> str:
        """The backend that ran (most of) the rollout."""
        return "eager" if self.backend == "tiered" else self.backend


def mark_batch_dynamic(controller, state) -> None:
    """One graph for every batch size: mark the batch dimension of the carried state and of
    the controller's per-robot tensors (a population network ``[B, ...]``) as dynamic.

    ACROA's populations change size every iteration; without this each size would compile
    anew. ``maybe_mark_dynamic`` lets dynamo specialise where the maths needs a fixed size.
    """
    batch = state.q.shape[0]
    if batch < 2:  # size-1 dimensions are always specialised
        return
    tensors = [state.q, state.qd, state.alive, state.diverged_at, state.squared_error]
    tensors += list(state.controller)
    tensors += [
        t
        for t in (*controller.parameters(), *controller.buffers())
        if t.dim() >= 2 and t.shape[0] == batch
    ]
    for t in tensors:
        torch._dynamo.maybe_mark_dynamic(t, 0)


def _compiler_missing(device) -> str | None:
    """Inductor needs a C++ compiler for CPU code; say which one is missing, if it is."""
    if torch.device(device).type != "cpu":
        return None
    from shutil import which

    cxx = os.environ.get("CXX") or torch._inductor.config.cpp.cxx[-1] or "g++"
    return None if which(cxx) else f"no C++ compiler {cxx!r} found for inductor"


def runner(
    compile, controller, spec, batch: int, record: bool, reference: Callable, loop=None
) -> Runner:
    """Pick the backend of one rollout (see :func:`arnac_torch.simulate`'s ``compile``).
    ``reference``: :func:`~arnac_torch.sim.simulation.run_steps`; ``loop``:
    :func:`~arnac_torch.sim.simulation.run_loop`, compiled instead for an unrecorded rollout
    without autograd."""
    with LOCK:
        return _runner(compile, controller, spec, batch, record, reference, loop)


def _runner(compile, controller, spec, batch, record, reference, loop) -> Runner:
    if compile not in (True, False, "auto"):
        raise ValueError(f"compile must be True, False or 'auto', got {compile!r}")
    grad = _needs_grad(controller, spec)
    key = _key(controller, spec, batch, record, grad)
    if compile is False:
        return Runner("eager", EAGER_CHUNK, reference=reference)
    if key in CACHE.failed:
        return Runner("eager", EAGER_CHUNK, reference=reference)
    missing = _compiler_missing(spec.device)
    if missing:
        _warn_once(key, missing)
        return Runner("eager", EAGER_CHUNK, reference=reference)
    fingerprint = code_fingerprint(controller, spec.robot)
    if CACHE.traced_code.setdefault(key, fingerprint) != fingerprint:
        CACHE.forget_graphs()  # a method changed since the cached graphs were traced
        CACHE.traced_code[key] = fingerprint
    chunk = chunk_for(spec.robot.dof, record)
    # A loop carries no trace and no autograd, and it replaces an unrolled chunk: for a robot
    # whose single step is a big graph (chunk 1) it paid nothing. The Panda's loop compiled cold
    # in 350 s, against 31-125 s for its one-period graph, and ran at B = 500 no faster (1.1e5
    # against 1.2e5 molecule-steps/s).
    unrolled = chunk
    loop = loop if loops_periods(spec.robot.dof, record, grad) else None
    loop = None if key in CACHE.loop_failed else loop
    # The graph's size: its periods, and its joints (a 7-joint arm's one-period graph compiled
    # cold in 31-62 s, the two-link arm's in 4-10 s: the cold prior grows with (n / 2)²); a
    # stage loop holds one RK4 stage of one substep, whatever their number.
    stages = loops_stages(spec, grad) and key not in CACHE.loop_failed
    periods = 1 if loop else chunk
    size = STAGE_LOOP_COMPILE_FACTOR if stages else spec.substeps
    scale = float(periods) * size * max(1.0, spec.robot.dof / 2) ** 2
    if loop is not None:
        chunk = spec.steps  # the whole rollout per call
    ready = batch in CACHE.batch_sizes.get(key, ()) or (batch > 1 and key in CACHE.dynamic)
    backend = "tiered" if compile == "auto" and not ready else "compiled"
    ahead = 0.0
    if CACHE.rows_ahead is not None:  # inside stage(): this rollout's robots are spent
        CACHE.rows_ahead = max(0, CACHE.rows_ahead - batch)
        ahead = CACHE.rows_ahead / batch
    return Runner(
        backend,
        1 if backend == "tiered" else chunk,
        key,
        batch,
        reason="compile=True" if compile is True else "auto: compiled before",
        steps=spec.steps,
        grad=grad,
        compiled_chunk=chunk,
        compile_scale=scale * (GRAD_COMPILE_FACTOR if grad else 1.0),
        digest=CACHE.digests.setdefault(fingerprint, code_digest(controller, spec.robot)),
        reference=reference,
        loop=loop,
        unrolled_chunk=unrolled,
        rollouts_ahead=ahead,
        loop_stages=stages,
        small_batch=bool(key[-1]),
    )
