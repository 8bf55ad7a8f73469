"""Benchmark of the closed loop: ``python benchmarks/bench.py [--quick] [--cold] [--rows NAME ...]
[--json PATH] [--compare OLD.json]``.

Paper scenario (dt = 1 ms), float64. Measures, each as a *row*:

* molecule-steps/s of the ``nnbc`` closed loop (``simulate(record=False)``): the two-link arm in
  closed form at B = 1, 50, 500, 5000 (compiled; B = 50 eager too), through its URDF rigid-body
  model, the Franka Panda (7 joints) on the torch engine and on MuJoCo; against a plain
  per-molecule NumPy loop of the same closed loop (written below, checked against the torch
  path: the one independent reference);
* ms per control step of a stiff arm (xArm7, PD) with RK4 and the substeps ``auto`` picks, and
  implicit Euler;
* the seconds to compile a new configuration (a fresh process; cold: empty inductor cache);
* the latency of one controller step at B = 1 (eager, ``.pt2`` from Python and from C++);
* one gradient-pretraining step (seconds, peak-RSS growth);
* ``configs/quick.yaml`` end to end, cold and warm (``--cold``), and ``configs/paper.yaml``
  (skipped with ``--quick``).

Honest rollouts. Every rollout row is built from a config, as a run builds it
(:class:`~arnac_torch.pipeline.experiment.Experiment`): ``"paper"`` is the package's defaults (the
paper's two-link experiment, ``paper.GAINS``), a file name is one of configs/ (configs/panda.yaml:
the gains of its ``gains.rule`` on the loaded robot). So each robot is timed with gains that
track it; each variant records ``diverged``, the robots that left the envelope (their state is
zeroed from then on, so a diverged rollout times zeros), and the benchmark exits 1, naming the
rows on stderr, when a timed robot diverged. ``tests/test_bench.py`` runs every row briefly.

Rows. The JSON (``--json``) holds ``rows``, each ``{"row": name, "unit", "better", "T", "batch",
"variants": {variant: {"value", "diverged", ...}}}``: the variants of a row are the
alternatives the package exposes for one configuration, measured one after the other in the same
run. Adding one is one line in :data:`ROLLOUT_ROWS`, a :class:`Variant` of config overrides,
RolloutSpec fields, ``simulate`` options or a plant engine, e.g. a forward dynamics chosen by a
config key, or a JIT setting::

    variants={"crba": Variant(), "aba": Variant(overrides=("robot.dynamics=aba",))},
    variants={"compiled": Variant(), "eager": Variant(options={"compile": False})},

(``Variant(prepare=f)``: ``f(case) -> case`` for an alternative that is none of these.)
``--compare OLD.json`` prints each row's old value, new value and the speed-up, matched by row and
variant (a JSON of the benchmark from before rows existed is read too). ``--quick`` fits in a
few minutes: the URDF rows run eagerly on short horizons (``quick_eager``, ``quick_T``; each row
records its T, batch and backend), one gradient repeat, no compile timing (``--cold`` times
one), no export, no paper.yaml. ``--rows`` runs some rows only (a full name, or the start of
names).
Progress: one line per row on stderr as it starts and ends, with the seconds since the start.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arnac_torch.controllers import AdaptiveRBF
from arnac_torch.controllers.rbfnn import RBFNN
from arnac_torch.paper import GAINS
from arnac_torch.paper import Q0 as PAPER_Q0
from arnac_torch.robots import TwoLinkArm
from arnac_torch.sim.scenario import Scenario
from arnac_torch.sim.simulation import RolloutSpec, simulate
from arnac_torch.sim.trajectory import paper_trajectory

DT = 1e-3
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: seconds of the untimed rollout before a timed one (pays a compile of its batch size, or an
#: eager loop's first calls)
WARMUP_T = 0.02
_START = time.perf_counter()


def progress(message: str) -> None:
    """One line on stderr, with the seconds since the benchmark started."""
    print(f"[bench {time.perf_counter() - _START:6.1f} s] {message}", file=sys.stderr, flush=True)


# -- the plain NumPy reference loop, one molecule at a time ------------------------------------
def numpy_rollout(centres, widths, weights, steps, *, arm=None, scenario=None, floor=1e-3):
    """One molecule, per-step NumPy float64: eq. 20 torque, eq. 22 Euler update, RK4 + ZOH,
    friction, mass change and disturbance. Returns the final (q, q̇, Ŵ)."""
    arm = arm or TwoLinkArm()
    sc = scenario or Scenario()
    g = GAINS
    lam, kgain = np.array(g.lam), np.array(g.k)
    rate, robust = g.adaptation_rate, g.k_sigma + g.k_u
    visc, coul = np.array(arm.viscous_coefficients), np.array(arm.coulomb_coefficients)
    traj = paper_trajectory()
    amp, freq, phase = (np.array(v) for v in (traj.amplitude, traj.frequency, traj.phase))
    den = 2 * np.maximum(np.abs(widths), floor) ** 2
    w = weights.copy()
    q, qd = np.array(PAPER_Q0, dtype=float), np.zeros(2)
    tol = 1e-9

    def reference(t):
        ang = freq * t + phase
        s, c = np.sin(ang), np.cos(ang)
        return (amp * s).sum(0), (amp * freq * c).sum(0), -(amp * freq * freq * s).sum(0)

    def accel(q, qd, tau, m2, u):
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        a, b = m2 * arm.l2**2, m2 * arm.l1 * arm.l2 * c2
        m11, m12, m22 = (arm.m1 + m2) * arm.l1**2 + a + 2 * b, a + b, a
        h = m2 * arm.l1 * arm.l2 * s2
        g2 = m2 * arm.g * arm.l2 * math.cos(q[0] + q[1])
        g1 = (arm.m1 + m2) * arm.g * arm.l1 * math.cos(q[0]) + g2
        bias = np.array([-h * qd[1] * (2 * qd[0] + qd[1]) + g1, h * qd[0] * qd[0] + g2])
        if sc.friction:
            bias = bias + (visc * qd + coul * np.sign(qd))
        r = tau - bias - u
        det = m11 * m22 - m12 * m12
        return np.array([m22 * r[0] - m12 * r[1], m11 * r[1] - m12 * r[0]]) / det

    def dist(t, on):
        if not on:
            return np.zeros(2)
        a1, a2 = sc.disturbance_amplitude
        om = sc.disturbance_frequency
        return np.array([a1 * math.cos(om * t), a2 * math.sin(om * t)])

    for k in range(steps):
        t = k * DT
        qdes, qdot, qddot = reference(t)
        e, ed = qdes - q, qdot - qd
        delta = ed + lam * e
        x = np.concatenate((e, ed, qdes, qdot, qddot))
        phi = np.exp(-((x - centres) ** 2).sum(1) / den)
        tau = phi @ w + kgain * delta + robust * np.sign(delta)
        w = w + (DT * rate) * np.outer(phi, delta)
        m2 = arm.m2 + (
            sc.payload_mass if (sc.payload_time is not None and t >= sc.payload_time - tol) else 0.0
        )
        on = sc.disturbance_time is not None and t >= sc.disturbance_time - tol
        u0, u1, u2 = dist(t, on), dist(t + DT / 2, on), dist(t + DT, on)
        a1 = accel(q, qd, tau, m2, u0)
        v2 = qd + DT / 2 * a1
        a2 = accel(q + DT / 2 * qd, v2, tau, m2, u1)
        v3 = qd + DT / 2 * a2
        a3 = accel(q + DT / 2 * v2, v3, tau, m2, u1)
        v4 = qd + DT * a3
        a4 = accel(q + DT * v3, v4, tau, m2, u2)
        q, qd = q + DT / 6 * (qd + 2 * v2 + 2 * v3 + v4), qd + DT / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, qd, w


def _population(batch, seed=0):
    return RBFNN.random(population=batch, generator=torch.Generator().manual_seed(seed))


# -- the rollout rows ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    """One alternative of a row's configuration; the default is the row's configuration itself
    (compiled). ``timed=False``: run for its divergence only (e.g. a plant step known to be
    unstable): its time is not reported and its divergence does not fail the benchmark."""

    overrides: tuple[str, ...] = ()  # config key=value on top of the row's
    spec: Mapping[str, Any] = field(default_factory=dict)  # RolloutSpec fields to replace
    options: Mapping[str, Any] = field(default_factory=dict)  # simulate() keywords
    engine: str | None = None  # a plant (plants.plant_spec); None: the package's, no limits
    threads: int | None = None  # torch threads while it runs (None: as they are)
    T: float | None = None  # its own horizon in the benchmark, in place of the row's
    timed: bool = True
    prepare: Callable[[Case], Case] | None = None  # anything else: the case -> another case


@dataclass(frozen=True)
class RolloutRow:
    """A timed closed loop: ``controller`` (a registry name) on the experiment ``config``
    (``"paper"``: the package's defaults; else a file of configs/) plus ``overrides``, at
    ``batch`` robots for ``T`` seconds (``quick_T`` under ``--quick``; ``quick_eager``: there
    every variant runs eagerly, its compile alone taking minutes). ``{example_robot_data}`` in
    an override is the example-robot-data folder."""

    row: str
    what: str
    config: str = "paper"
    overrides: tuple[str, ...] = ()
    controller: str = "nnbc"
    batch: int = 50
    T: float = 0.5
    quick_T: float | None = None
    quick_eager: bool = False
    variants: Mapping[str, Variant] = field(default_factory=lambda: {"compiled": Variant()})
    unit: str = "molecule-steps/s"  # or "ms/step"
    needs: str | None = None  # "mujoco": skipped (with a line) where it is not installed

    def horizon(self, quick: bool) -> float:
        return self.quick_T if quick and self.quick_T is not None else self.T


_TWO_LINK = "two-link arm, closed form (paper scenario, paper.GAINS)"
_URDF = ("robot.dynamics=rigid_body",)
_XARM7 = (
    "robot.urdf={example_robot_data}/xarm_description/urdf/xarm7.urdf",
    "robot.end_link=link_eef",
)
_ONE_THREAD_EAGER = {"options": {"compile": False}, "threads": 1}

#: Every timed closed loop, in the order it runs (B >= 2 share one graph with a dynamic batch
#: dimension per configuration, B = 1 has its own: compiled.py).
ROLLOUT_ROWS: tuple[RolloutRow, ...] = (
    RolloutRow("two_link_nnbc_b1", _TWO_LINK, batch=1, T=2.0),
    RolloutRow("two_link_nnbc_b50", _TWO_LINK, batch=50, T=2.0,
               variants={"compiled": Variant(),  # the eager loop on 0.5 s (its own T)
                         "eager": Variant(T=0.5, options={"compile": False})}),
    RolloutRow("two_link_nnbc_b500", _TWO_LINK, batch=500, T=2.0),
    RolloutRow("two_link_nnbc_b5000", _TWO_LINK, batch=5000, T=0.5),
    RolloutRow("two_link_urdf_nnbc_b50", "two-link arm, URDF rigid-body model", overrides=_URDF,
               batch=50, T=0.5, quick_T=0.1, quick_eager=True, variants={"crba": Variant()}),
    RolloutRow("two_link_urdf_nnbc_b500", "two-link arm, URDF rigid-body model", overrides=_URDF,
               batch=500, T=0.5, quick_T=0.04, quick_eager=True, variants={"crba": Variant()}),
    RolloutRow("panda_nnbc_b50", "Franka Panda, configs/panda.yaml (its gains rule)",
               config="panda.yaml", batch=50, T=0.3, quick_T=0.1, quick_eager=True,
               variants={"crba": Variant()}),
    RolloutRow("panda_nnbc_b500", "Franka Panda, configs/panda.yaml (its gains rule)",
               config="panda.yaml", batch=500, T=0.3, quick_T=0.02, quick_eager=True,
               variants={"crba": Variant()}),
    RolloutRow("panda_mujoco_b50", "Franka Panda, panda.yaml: torch engine (compiled) vs MuJoCo "
               "plant (a loop over robots, eager)", config="panda.yaml",
               overrides=("plant.torque_limits=none",), batch=50, T=0.2, quick_T=0.1,
               quick_eager=True,
               variants={"torch": Variant(engine="torch"),
                         "mujoco": Variant(engine="mujoco", options={"compile": False})},
               needs="mujoco"),
    # a small run's deployments on a URDF arm: one robot, too short to compile (issue 22: >= 1e3)
    *(RolloutRow(f"panda_{name}_b1", f"Franka Panda, panda.yaml, {name}, one robot, eager",
                 config="panda.yaml", controller=name, batch=1, T=0.5, quick_T=0.3,
                 variants={"eager": Variant(**_ONE_THREAD_EAGER)})
      for name in ("pd", "ctc", "nnbc")),
    RolloutRow("xarm7_pd_b1", "stiff plant: xArm7 on panda.yaml's rules, PD, eager, B = 1, "
               "1 thread; RK4 at one step only for its time of divergence", config="panda.yaml",
               overrides=_XARM7, controller="pd", batch=1, T=0.05, unit="ms/step",
               variants={"rk4_x1": Variant(spec={"substeps": 1}, timed=False, **_ONE_THREAD_EAGER),
                         "rk4_auto": Variant(**_ONE_THREAD_EAGER),
                         "implicit_euler_x1": Variant(spec={"integrator": "implicit_euler",
                                                            "substeps": 1}, **_ONE_THREAD_EAGER)}),
)  # fmt: skip


def rollout_row(name: str) -> RolloutRow:
    """The row of :data:`ROLLOUT_ROWS` called ``name``."""
    for row in ROLLOUT_ROWS:
        if row.row == name:
            return row
    raise ValueError(f"no rollout row {name!r}; rows: {', '.join(r.row for r in ROLLOUT_ROWS)}")


def mujoco_ratio(T: float = 0.2) -> dict:
    """The ``panda_mujoco_b50`` row alone: the MuJoCo plant against the compiled torch engine."""
    return measure_rollout(dataclasses.replace(rollout_row("panda_mujoco_b50"), T=T), False, {})


def substep_cost(T: float = 0.05) -> dict:
    """The ``xarm7_pd_b1`` row alone: ms per control step of the stiff xArm7, per integrator."""
    return measure_rollout(dataclasses.replace(rollout_row("xarm7_pd_b1"), T=T), False, {})


class Unavailable(Exception):
    """A row that cannot run here (a package or a file missing): one line, the row skipped."""


@functools.cache
def experiment(config: str, overrides: tuple[str, ...] = ()):
    """The :class:`~arnac_torch.pipeline.experiment.Experiment` of ``config`` (``"paper"``: the
    package's
    defaults; else a file of configs/) with ``overrides``, built once per process."""
    from arnac_torch.pipeline.config import ConfigError, apply_override, from_dict
    from arnac_torch.pipeline.experiment import Experiment, check, load

    if any("{example_robot_data}" in item for item in overrides):
        from arnac_torch.robots.urdf import _example_robot_data_dir

        try:
            folder = _example_robot_data_dir()
        except ValueError as exc:
            raise Unavailable(str(exc)) from None
        overrides = tuple(item.format(example_robot_data=folder) for item in overrides)
    try:
        if config == "paper":
            data: dict = {}
            for item in overrides:
                apply_override(data, item)
            built = from_dict(data)
            check(built)
        else:
            path = CONFIGS / config
            if not path.is_file():
                raise Unavailable(f"no {path}")
            built = load(path, list(overrides))
    except ConfigError as exc:
        raise Unavailable(str(exc)) from None
    return Experiment(built)


@dataclass(frozen=True)
class Case:
    """What one variant of a row runs: the controller (its networks drawn as nnbc's, one seed
    per robot: every variant of a row gets the same ones), the spec and the simulate options."""

    experiment: Any
    controller: Any
    spec: RolloutSpec
    batch: int
    options: Mapping[str, Any]

    def replace(self, **changes) -> Case:
        return dataclasses.replace(self, **changes)


def case(row: RolloutRow, variant: str, batch: int | None = None, T: float | None = None) -> Case:
    """The closed loop of ``row``'s ``variant`` (Unavailable if it cannot run here)."""
    v = row.variants[variant]
    if row.needs == "mujoco":
        from arnac_torch.plants import mujoco_missing

        if mujoco_missing():
            raise Unavailable(mujoco_missing())
    batch = row.batch if batch is None else batch
    exp = experiment(row.config, (*row.overrides, *v.overrides))
    network = None
    if exp.entry(row.controller).network is not None:
        network = exp.random_networks(list(range(batch)))
    spec = exp.spec if v.engine is None else exp.deploy_spec(v.engine)
    spec = spec.replace(T=row.T if T is None else T, **v.spec)
    out = Case(exp, exp.controller(row.controller, network), spec, batch,
               {"compile": True, **v.options})  # fmt: skip
    return v.prepare(out) if v.prepare else out


def run_variant(row: RolloutRow, variant: str, *, T: float | None = None, batch: int | None = None,
                options: Mapping[str, Any] | None = None) -> dict:  # fmt: skip
    """Run one variant (after an untimed warm-up that pays a compile): its value in
    ``row.unit`` (None if untimed), ``diverged`` (robots out of the envelope), the time of the
    first divergence, the seconds, the backend that ran."""
    v = row.variants[variant]
    c = case(row, variant, batch, T)
    opts = {**c.options, **(options or {})}
    threads = torch.get_num_threads()
    if v.threads:
        torch.set_num_threads(v.threads)
    try:
        with torch.no_grad():
            if v.timed and c.spec.T > WARMUP_T:  # a compile; an eager loop's first calls
                simulate(c.controller, c.spec.replace(T=WARMUP_T), batch=c.batch, record=False,
                         **opts)  # fmt: skip
            start = time.perf_counter()
            run = simulate(c.controller, c.spec, batch=c.batch, record=False, **opts)
            seconds = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    diverged = int(run.diverged.sum())
    value = None
    if v.timed:
        steps = c.spec.steps
        value = (
            c.batch * steps / seconds if row.unit == "molecule-steps/s" else seconds / steps * 1e3
        )
    return {
        "value": value,
        "diverged": diverged,
        "diverged_at": float(run.diverged_at.min()) if diverged else None,
        "T": c.spec.T,
        "timed": v.timed,
        "seconds": seconds,
        "backend": run.backend,
        "integrator": c.spec.integrator,
        "substeps": c.spec.substeps,
    }


def _better(unit: str) -> str:
    return "higher" if unit.endswith("/s") else "lower"


def _row(name: str, unit: str, what: str, T=None, batch=None, **extra) -> dict:
    return {"row": name, "what": what, "unit": unit, "better": _better(unit), "T": T,
            "batch": batch, **extra, "variants": {}}  # fmt: skip


def measure_rollout(row: RolloutRow, quick: bool, graphs: dict[tuple, set[int]]) -> dict:
    """Every variant of ``row``, one after the other, with a progress line at each start and
    end. ``graphs``: the batch sizes each configuration has been compiled for in this run."""
    T = row.horizon(quick)
    eager = quick and row.quick_eager
    out = _row(row.row, row.unit, row.what, T=T, batch=row.batch)
    if eager:
        out["quick_eager"] = True
    for name, v in row.variants.items():
        T_v = v.T or T
        progress(f"{row.row} [{name}] B = {row.batch}, T = {T_v:g} s: start")
        try:
            result = run_variant(row, name, T=T_v, options={"compile": False} if eager else None)
        except Unavailable as exc:
            progress(f"{row.row} [{name}]: not available ({exc})")
            out["variants"][name] = {"value": None, "diverged": 0, "unavailable": str(exc)}
            continue
        if result["backend"] == "compiled":
            key = (row.config, row.overrides, v.overrides, v.engine, tuple(v.spec.items()))
            graphs.setdefault(key, set()).add(row.batch)
            # compiled.py: the batch dimension is dynamic from the first compile (B = 1: static)
            result["graph"] = "static" if row.batch == 1 else "dynamic batch"
        out["variants"][name] = result
        shown = "untimed" if result["value"] is None else f"{result['value']:.3e} {row.unit}"
        progress(f"{row.row} [{name}]: {shown}, diverged {result['diverged']} of {row.batch}")
    return out


def numpy_rate(n=2, steps=1500) -> dict:
    """molecule-steps/s of :func:`numpy_rollout` over ``n`` molecules, and how many of them
    left the envelope (|q| or |q̇| beyond the rollouts' 1e3, or not finite)."""
    net = _population(n, seed=2)
    limit = RolloutSpec().divergence_limit
    diverged = 0
    start = time.perf_counter()
    for i in range(n):
        q, qd, _ = numpy_rollout(
            net.centres[i].detach().numpy(),
            net.widths[i].detach().numpy(),
            net.weights[i].detach().numpy(),
            steps,
        )
        state = np.concatenate((q, qd))
        diverged += int(not (np.isfinite(state).all() and np.abs(state).max() <= limit))
    return {"value": n * steps / (time.perf_counter() - start), "diverged": diverged}


def _compile_probe() -> int:
    """The run :func:`compile_seconds` times in a fresh process: the two-link nnbc row at B = 2,
    4 ms, compiled, no warm-up. Returns the robots that diverged."""
    row = ROLLOUT_ROWS[0]
    c = case(row, "compiled", batch=2, T=0.004)
    with torch.no_grad():
        run = simulate(c.controller, c.spec, batch=2, record=False, compile=True)
    return int(run.diverged.sum())


def compile_seconds(kinds=("cold", "warm")) -> dict[str, dict]:
    """Seconds of the first compiled two_link nnbc rollout (B = 2) in a fresh process, imports
    included: "cold" with an empty inductor cache, "warm" with the cache the cold run left on
    disk (alone: the cache of this user, which the rows have filled)."""
    here = str(Path(__file__).resolve().parent)
    code = (
        f"import json, sys, time; t = time.perf_counter(); sys.path.insert(0, {here!r}); "
        "from bench import _compile_probe; d = _compile_probe(); "
        "print(json.dumps({'value': time.perf_counter() - t, 'diverged': d}))"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ)
        if "cold" in kinds:
            env["TORCHINDUCTOR_CACHE_DIR"] = cache
        for name in kinds:
            proc = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, env=env
            )
            if proc.returncode == 0:
                out[name] = json.loads(proc.stdout.strip().splitlines()[-1])
            else:
                out[name] = {"value": None, "diverged": 0, "failed": _tail(proc)}
    return out


def _tail(proc: subprocess.CompletedProcess) -> str:
    return ((proc.stderr or proc.stdout or "").strip().splitlines() or [""])[-1][:200]


def check_numpy(n=3, T=0.5, paths=("fast", "eager")):
    """Max |q_torch - q_numpy| after T over n molecules, per torch path (``"fast"``: compiled,
    ``"eager"``); the test suite runs the eager one on a short horizon."""
    net = _population(n, seed=1)
    with torch.no_grad():
        rollouts = {
            name: simulate(AdaptiveRBF(net), T=T, batch=n, compile=name == "fast") for name in paths
        }
    steps = round(T / DT)
    devs = dict.fromkeys(paths, 0.0)
    for i in range(n):
        q, _, _ = numpy_rollout(
            net.centres[i].detach().numpy(),
            net.widths[i].detach().numpy(),
            net.weights[i].detach().numpy(),
            steps,
        )
        for name, r in rollouts.items():
            # the rollout's q at sample `steps` is the state after `steps` integrations
            devs[name] = max(devs[name], float(np.abs(r.q[i, steps].numpy() - q).max()))
    return devs


def _percentiles(times_ns) -> dict[str, float]:
    ordered = sorted(times_ns)
    return {
        "median": statistics.median(ordered) / 1e3,
        "p99": ordered[min(len(ordered) - 1, len(ordered) * 99 // 100)] / 1e3,
    }


def controller_latency(repeats=3000, export=True) -> dict:
    """µs per controller step at B = 1, one thread, float64, for the paper's nnbc law: the
    eager ``AdaptiveRBF.step``, the exported ``.pt2`` step from Python, and from the C++ example
    (built here when cmake and a compiler exist); plus the seconds of the export itself, in a
    fresh process with an empty compile cache (cold) and again on that cache (warm)
    (``export=False``: the eager step only)."""
    from arnac_torch.deploy.checkpoint import save_controller
    from arnac_torch.deploy.export import StepFunction

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    ctrl = AdaptiveRBF(RBFNN.random(generator=torch.Generator().manual_seed(0)))
    q = torch.tensor([PAPER_Q0], dtype=torch.float64)
    qd = torch.zeros(1, 2, dtype=torch.float64)
    ref = paper_trajectory()(torch.zeros(1, dtype=torch.float64))
    inputs = (q, qd, ref[:, 0], ref[:, 1], ref[:, 2], ctrl.init_state(1, torch.float64, "cpu")[0])
    eager = StepFunction(ctrl, DT)
    result: dict = {}

    def timed(step) -> dict[str, float]:
        times = []
        with torch.no_grad():
            for _ in range(repeats):
                t0 = time.perf_counter_ns()
                step(*inputs)
                times.append(time.perf_counter_ns() - t0)
        return _percentiles(times)

    result["eager"] = timed(eager)
    if not export:
        torch.set_num_threads(threads)
        return result
    with tempfile.TemporaryDirectory() as folder:
        checkpoint, package = Path(folder) / "rbf_nnbc.pt", Path(folder) / "nnbc.pt2"
        save_controller(checkpoint, ctrl, name="nnbc", dt=DT, robot=TwoLinkArm())
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(Path(folder) / "cache")}
        command = [sys.executable, "-m", "arnac_torch.export", str(checkpoint), "--out",
                   str(package), "--overwrite"]  # fmt: skip
        # cold: an empty cache; new_code: its precompiled headers, g++ on every file (as for
        # code not exported before); warm: the objects of the same code reused as well
        for cache, extra in (("cold", []), ("new_code", ["--no-cache"]), ("warm", [])):
            t0 = time.perf_counter()
            subprocess.run(command + extra, check=True, capture_output=True, env=env)
            result[f"export_seconds_{cache}"] = time.perf_counter() - t0
        from torch._inductor.package import load_package

        result["pt2_python"] = timed(load_package(str(package), "step"))
        result["pt2_cpp"] = _cpp_latency(package, inputs, Path(folder))
    torch.set_num_threads(threads)
    return result


def _cpp_latency(package: Path, inputs, folder: Path) -> dict[str, float] | None:
    """Median and p99 µs per step of ``examples/cpp`` on the package, or None if it cannot be
    built here (no cmake / compiler, or no examples/ folder next to the package)."""
    import re
    import shutil

    source = Path(__file__).resolve().parents[1] / "examples" / "cpp"
    if not source.is_dir() or not shutil.which("cmake") or not shutil.which("c++"):
        return None
    from torch.utils import cmake_prefix_path

    build = folder / "cpp"
    try:
        subprocess.run(
            ["cmake", "-S", str(source), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
             f"-DCMAKE_PREFIX_PATH={cmake_prefix_path}"],
            check=True, capture_output=True,
        )  # fmt: skip
        subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    except subprocess.CalledProcessError:
        return None
    rows = 3000
    values = " ".join(repr(v) for x in inputs[:5] for v in x.flatten().tolist())
    (folder / "in.txt").write_text(f"{rows} 1 2\n" + (values + "\n") * rows)
    run = subprocess.run(
        [str(build / "arnac_step"), str(package), str(folder / "in.txt"), str(folder / "o.txt")],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    found = re.search(r"median ([\d.]+) us, p99 ([\d.]+) us", run.stderr)
    return {"median": float(found.group(1)), "p99": float(found.group(2))} if found else None


# -- the closed loop's controller step in C++, with and without the safety layer ----------------
def closed_loop_latency(steps: int = 1_000_000) -> dict[str, dict] | None:
    """µs per ``arnac::Controller::update`` (the reference and the step models) of
    ``examples/cpp``'s ``arnac_closed_loop`` over ``steps`` control periods of the two-link
    arm's nnbc run (MuJoCo's C API as the plant), exported with the safety layer (``on``) and
    without (``off``): median, p99, p99.9, max, heap allocations per update, deadline misses.
    None where it cannot be built here (no cmake / compiler / mujoco)."""
    import shutil

    source = Path(__file__).resolve().parents[1] / "examples" / "cpp"
    if not (source.is_dir() and shutil.which("cmake") and shutil.which("c++")):
        return None
    try:
        import mujoco
    except ImportError:
        return None
    from torch.utils import cmake_prefix_path

    from arnac_torch.deploy.checkpoint import DeployedPlant, save_controller
    from arnac_torch.deploy.export import export_controller

    exp = experiment("paper", (f"sim.T={steps * DT:g}",))
    net = RBFNN.random(generator=torch.Generator().manual_seed(0))
    result: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        build = folder / "cpp"
        subprocess.run(
            ["cmake", "-S", str(source), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
             f"-DCMAKE_PREFIX_PATH={cmake_prefix_path}",
             f"-DMUJOCO_DIR={Path(mujoco.__file__).parent}"],
            check=True, capture_output=True,
        )  # fmt: skip
        subprocess.run(["cmake", "--build", str(build), "--target", "arnac_closed_loop"],
                       check=True, capture_output=True)  # fmt: skip
        checkpoint = folder / "rbf_nnbc.pt"
        save_controller(checkpoint, exp.controller("nnbc", net), name="nnbc", dt=DT,
                        robot=exp.robot, metadata={"config": exp.config.to_dict()},
                        plant=DeployedPlant.of(exp.deploy_spec()))  # fmt: skip
        for safety in ("on", "off"):
            package, xml = folder / f"nnbc_{safety}.pt2", folder / "two_link.xml"
            export_controller(checkpoint, package, safety=safety == "on", mjcf=xml,
                              overwrite=True)  # fmt: skip
            run = subprocess.run([str(build / "arnac_closed_loop"), str(package), str(xml)],
                                 check=True, capture_output=True, text=True)  # fmt: skip
            found = json.loads(run.stdout.strip().splitlines()[-1])
            result[safety] = {**found["latency_us"], "steps": found["steps"],
                              "allocations_per_step": found["allocations_per_step"],
                              "deadline_misses": found["deadline_misses"]}  # fmt: skip
    return result


def closed_loop_rows(steps: int) -> list[dict]:
    """The ``closed_loop_step_b1`` row: one variant per safety setting."""
    found = closed_loop_latency(steps)
    row = _row("closed_loop_step_b1", "us", f"median µs per controller update of the C++ "
               f"closed loop (two-link nnbc, MuJoCo C API plant), {steps:g} periods",
               batch=1)  # fmt: skip
    for safety in ("on", "off"):
        latency = None if found is None else found[safety]
        row["variants"][f"safety_{safety}"] = (
            {"value": latency["p50"], **latency} if latency
            else {"value": None, "unavailable": "not built"})  # fmt: skip
    return [row]


def grad_step(starts: int = 24, repeats: int = 2):
    """Seconds per step of the gradient baseline: J of ``starts`` molecules on the 3-s design
    horizon (3000 control periods) forward, and its backward pass (the paper config's
    3 seeds x 8 starts), after one warm-up step that pays the compile; and the peak-RSS growth
    (MB, compile included, so an upper bound); ``diverged``: starts whose J is not finite."""
    from arnac_torch.pipeline.pretrain import PretrainProblem

    # compiled, not "auto": the row times the compiled pass, whatever the JIT would choose
    # for three passes (a cold compile of the gradient graph takes longer than they do eagerly)
    problem = PretrainProblem(compile=True)
    X = problem.sample(starts, torch.Generator().manual_seed(0))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    diverged = []

    def step():
        x = X.clone().requires_grad_(True)
        J = problem(x)
        diverged.append(int((~torch.isfinite(J)).sum()))
        J.sum().backward()

    start = time.perf_counter()
    step()
    warmup = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(repeats):
        step()
    seconds = (time.perf_counter() - start) / repeats
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "value": seconds,
        "diverged": max(diverged),
        "peak_memory_mb": (rss - rss0) / 1024,
        "warmup_seconds": warmup,
        "how": f"{starts} starts x 3000 steps, forward + backward, after a warm-up step",
    }


def _count_diverged(metrics) -> int:
    """Robots (controllers x seeds) with a ``diverged_at`` time anywhere in a metrics.json."""
    if isinstance(metrics, dict):
        found = metrics.get("diverged_at")
        own = sum(t is not None for t in found) if isinstance(found, list) else 0
        return own + sum(_count_diverged(v) for k, v in metrics.items() if k != "diverged_at")
    if isinstance(metrics, list):
        return sum(_count_diverged(v) for v in metrics)
    return 0


def train_seconds(config: str, cache: str | None = None) -> dict:
    """Wall seconds of ``python -m arnac_torch.train --config configs/<config> --quiet`` in a
    fresh process (``cache``: its TORCHINDUCTOR_CACHE_DIR), the stage timings of its
    metrics.json and the robots that diverged in it."""
    path = CONFIGS / config
    if not path.is_file():
        return {"value": None, "diverged": 0, "unavailable": f"no {path}"}
    env = dict(os.environ)
    if cache is not None:
        env["TORCHINDUCTOR_CACHE_DIR"] = cache
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "arnac_torch.train", "--config", str(path), "--quiet",
               "--out", str(out)]  # fmt: skip
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        seconds = time.perf_counter() - start
        metrics = out / "metrics.json"
        if proc.returncode != 0 or not metrics.exists():
            return {"value": None, "diverged": 0, "failed": _tail(proc)}
        data = json.loads(metrics.read_text())
    stages = data.get("timings", {})
    return {"value": seconds, "diverged": _count_diverged(data), "timings": stages}


def train_rows(cold: bool, paper: bool) -> list[dict]:
    """``--cold``: configs/quick.yaml end to end with an empty inductor cache, then warm (the
    same cache, a second process). Without ``--quick``: configs/paper.yaml, warm (this user's
    cache)."""
    rows = []
    if cold:
        row = _row("train_quick_yaml", "s", "python -m arnac_torch.train --config "
                   "configs/quick.yaml --quiet, a fresh process")  # fmt: skip
        with tempfile.TemporaryDirectory() as cache:
            for name in ("cold", "warm"):
                progress(f"train_quick_yaml [{name}]: start")
                row["variants"][name] = train_seconds("quick.yaml", cache)
                progress(f"train_quick_yaml [{name}]: {_shown(row['variants'][name], 's')}")
        rows.append(row)
    if paper:
        row = _row("train_paper_yaml", "s", "python -m arnac_torch.train --config "
                   "configs/paper.yaml --quiet, a fresh process")  # fmt: skip
        progress("train_paper_yaml [warm]: start")
        row["variants"]["warm"] = train_seconds("paper.yaml")
        progress(f"train_paper_yaml [warm]: {_shown(row['variants']['warm'], 's')}")
        rows.append(row)
    return rows


def _shown(result: dict, unit: str) -> str:
    value = result.get("value")
    if value is None:
        return result.get("unavailable") or result.get("failed") or "untimed"
    return f"{value:.3g} {unit}, diverged {result.get('diverged', 0)}"


# -- the table, the comparison, the verdict ------------------------------------------------------
def table(rows: list[dict]) -> list[str]:
    """The rows as text, one line per variant."""
    lines = [f"{'row':<24} {'variant':<17} {'T s':>5} {'B':>5} {'value':>10} {'unit':<16} "
             f"{'diverged':>8}  note"]  # fmt: skip
    for r in rows:
        for name, v in r["variants"].items():
            value = v.get("value")
            notes = [v.get("backend"), v.get("graph"), v.get("unavailable"), v.get("failed")]
            if "vs_numpy" in v:
                notes.append(f"{v['vs_numpy']:.1f}x the NumPy loop")
            if "p99" in v:
                notes.append(f"p99 {v['p99']:.1f} us")
            if "substeps" in v and r["unit"] == "ms/step":
                notes.append(f"{v['integrator']} x{v['substeps']}")
            if not v.get("timed", True):
                at = v.get("diverged_at")
                notes.append("untimed" + ("" if at is None else f": diverged at t = {at:g} s"))
            T = v.get("T", r.get("T"))
            T = "" if T is None else f"{T:g}"
            B = "" if r.get("batch") is None else str(r["batch"])
            shown = f"{value:>10.3e}" if value is not None else f"{'-':>10}"
            note = ", ".join(n for n in notes if n)
            head = f"{r['row']:<24} {name:<17} {T:>5} {B:>5} {shown} {r['unit']:<16}"
            lines.append(f"{head} {v.get('diverged', 0):>8}  {note}")
    return lines


def divergence_lines(rows: list[dict]) -> list[str]:
    """One line per timed variant in which a robot diverged (the benchmark then exits 1)."""
    lines = []
    for r in rows:
        for name, v in r["variants"].items():
            if v.get("timed", True) and v.get("diverged"):
                of = f" of {r['batch']}" if r.get("batch") else ""
                at = v.get("diverged_at")
                when = "" if at is None else f", the first at t = {at:g} s"
                lines.append(
                    f"bench: row {r['row']} [{name}]: {v['diverged']}{of} robots diverged{when}"
                    ": its time is not that of a tracking closed loop"
                )
    return lines


def legacy_rows(old: dict) -> list[dict]:
    """The rows of a JSON written before rows existed (its horizons, batches and backends as
    that benchmark ran them), matched by name. Its Panda rows had λ = 5, K = 20 on every joint
    (every robot diverged; that JSON does not say so) and its xArm7 row PD(10, 1)."""
    rows: dict[str, dict] = {}

    def put(name, unit, variant, value, T=None, batch=None, **extra):
        row = rows.setdefault(name, _row(name, unit, "(older benchmark)", T=T, batch=batch))
        row["T"] = row["T"] if row["T"] is not None else T
        row["batch"] = row["batch"] if row["batch"] is not None else batch
        row["variants"][variant] = {"value": value, **extra}

    rate = "molecule-steps/s"
    horizons = {1: 2.0, 50: 2.0, 500: 2.0, 5000: 0.5}
    for r in old.get("rollout") or []:
        b = r["batch"]
        put(f"two_link_nnbc_b{b}", rate, "compiled", r.get("molecule_steps_per_s"),
            horizons.get(b), b, backend="compiled")  # fmt: skip
    if "eager_b50_molecule_steps_per_s" in old:
        value = old["eager_b50_molecule_steps_per_s"]
        put("two_link_nnbc_b50", rate, "eager", value, 2.0, 50, backend="eager")
        rows["two_link_nnbc_b50"]["variants"]["eager"]["T"] = 0.2  # the old eager row's own T
    robots = {"two_link (URDF, rigid body)": ("two_link_urdf_nnbc", "crba", 0.5),
              "panda": ("panda_nnbc", "crba", 0.3)}  # fmt: skip
    for r in old.get("rollout_robot") or []:
        if r.get("robot") in robots:
            prefix, variant, T = robots[r["robot"]]
            extra = {"note": "old: λ = 5, K = 20 on every joint"} if prefix == "panda_nnbc" else {}
            put(f"{prefix}_b{r['batch']}", rate, variant, r.get("molecule_steps_per_s"), T,
                r["batch"], backend="compiled", graph=r.get("graph"), **extra)  # fmt: skip
    engines = old.get("mujoco_vs_torch_panda") or {}
    for engine in ("torch", "mujoco"):
        if f"{engine}_molecule_steps_per_s" in engines:
            put(f"panda_mujoco_b{engines['batch']}", rate, engine,
                engines[f"{engine}_molecule_steps_per_s"], 0.2, engines["batch"],
                backend="compiled" if engine == "torch" else "eager",
                diverged=engines.get(f"{engine}_diverged"))  # fmt: skip
    for kind, seconds in (old.get("compile_seconds") or {}).items():
        put("compile_two_link_b2", "s", kind, seconds, 0.004, 2)
    latency = old.get("controller_step_us") or {}
    for path in ("eager", "pt2_python", "pt2_cpp"):
        if latency.get(path):
            put("controller_step_b1", "us", path, latency[path]["median"], batch=1)
    if latency.get("export_seconds_cold") is not None:
        put("export_nnbc", "s", "cold", latency["export_seconds_cold"])
    for r in old.get("substeps_xarm7") or []:
        name = "implicit_euler_x1" if r["integrator"] != "rk4" else "rk4_x1"
        if r["integrator"] == "rk4" and r["substeps"] != 1:
            name = "rk4_auto"
        put("xarm7_pd_b1", "ms/step", name, r.get("ms_per_step"), 0.05, 1, backend="eager",
            note="old: PD(10, 1), its own trajectory")  # fmt: skip
    if (old.get("grad_step") or {}).get("seconds") is not None:
        put("grad_step_24x3000", "s", "compiled", old["grad_step"]["seconds"], 3.0, 24)
    if (old.get("paper_config_seconds") or {}).get("total") is not None:
        put("train_paper_yaml", "s", "warm", old["paper_config_seconds"]["total"])
    return list(rows.values())


def rows_of(result: dict) -> list[dict]:
    """The rows of a benchmark JSON (this one's, or those of the older layout)."""
    return result["rows"] if "rows" in result else legacy_rows(result)


def values(result: dict) -> dict[tuple[str, str], float | None]:
    """(row, variant) -> value of a benchmark JSON."""
    return {
        (r["row"], n): v.get("value") for r in rows_of(result) for n, v in r["variants"].items()
    }


def compare(old: dict, new: dict) -> list[str]:
    """Old value, new value and speed-up (> 1: the new one is better, whichever way the unit
    counts) of every (row, variant) of ``new``, then the old ones ``new`` lacks."""
    before = values(old)
    old_rows = {r["row"]: r for r in rows_of(old)}
    lines = [f"{'row':<24} {'variant':<17} {'old':>10} {'new':>10} {'speed-up':>9}  unit"]
    seen = set()

    def differences(r: dict, name: str) -> str:
        """What differs from the old row besides the code: T, batch, backend, divergence."""
        o = old_rows.get(r["row"])
        if o is None:
            return ""
        ov, nv = o["variants"].get(name, {}), r["variants"][name]
        notes = [f"{k} {ov.get(k, o.get(k))} -> {nv.get(k, r.get(k))}" for k in ("T", "batch")
                 if ov.get(k, o.get(k)) != nv.get(k, r.get(k))]  # fmt: skip
        if ov.get("backend") and nv.get("backend") and ov["backend"] != nv["backend"]:
            notes.append(f"{ov['backend']} -> {nv['backend']}")
        if ov.get("diverged") and ov.get("timed", True):
            notes.append(f"old: {ov['diverged']} diverged")
        if ov.get("note"):
            notes.append(ov["note"])
        return f" ({'; '.join(notes)})" if notes else ""

    def cell(x):
        return f"{x:>10.3e}" if x is not None else f"{'-':>10}"

    for r in new["rows"]:
        for name, v in r["variants"].items():
            seen.add((r["row"], name))
            o, n = before.get((r["row"], name)), v.get("value")
            ratio = "-"
            if o and n:
                ratio = f"{(n / o if r['better'] == 'higher' else o / n):.2f}x"
            lines.append(
                f"{r['row']:<24} {name:<17} {cell(o)} {cell(n)} {ratio:>9}  {r['unit']}"
                + differences(r, name)
            )
    for (row, name), o in before.items():
        if (row, name) not in seen:
            lines.append(f"{row:<24} {name:<17} {cell(o)} {cell(None)} {'-':>9}  (not run)")
    return lines


def main(argv=None) -> int:
    """The benchmark's command line; torch's default dtype is the caller's again afterwards
    (the rows run with float64 as default: a test calling main must not leak it into the
    tests after it, where it changed doctest outputs and the golden run's draws)."""
    previous = torch.get_default_dtype()
    try:
        return _main(argv)
    finally:
        torch.set_default_dtype(previous)


def _main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python benchmarks/bench.py",
        description="Benchmark of the batched closed loop against a per-robot NumPy loop; "
        "exits 1 when a timed robot diverged.",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="shorter horizons; no cold compile, no configs/paper.yaml",
    )
    parser.add_argument(
        "--cold",
        action="store_true",
        help="also time configs/quick.yaml end to end with an empty inductor cache, then warm",
    )
    parser.add_argument(
        "--rows",
        nargs="+",
        metavar="NAME",
        help="run only these rows (a full row name, or the start of row names)",
    )
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument(
        "--compare", metavar="OLD.json", help="print each row's value in OLD.json beside this run's"
    )
    args = parser.parse_args(argv)  # fmt: skip
    old = None
    if args.compare:
        try:
            old = json.loads(Path(args.compare).read_text())
        except (OSError, ValueError) as exc:
            print(f"bench: --compare {args.compare}: cannot read it ({exc})", file=sys.stderr)
            return 2
    names = [r.row for r in ROLLOUT_ROWS] + [
        "two_link_numpy_loop", "grad_step_24x3000", "compile_two_link_b2",
        "controller_step_b1", "export_nnbc", "closed_loop_step_b1", "train_quick_yaml",
        "train_paper_yaml"]  # fmt: skip
    if args.rows:
        unknown = [p for p in args.rows if not any(n.startswith(p) for n in names)]
        if unknown:
            print(f"bench: --rows {' '.join(unknown)}: no such row (rows: {', '.join(names)})",
                  file=sys.stderr)  # fmt: skip
            return 2

    def wanted(name: str) -> bool:  # a row's full name is that row only, else a prefix
        return not args.rows or any(
            name == p or (p not in names and name.startswith(p)) for p in args.rows
        )

    torch.set_default_dtype(torch.float64)
    load = os.getloadavg()
    wall = time.perf_counter()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, dt = 1 ms, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
          f"{', --quick' if args.quick else ''}")  # fmt: skip
    rows: list[dict] = []
    if wanted("grad_step"):  # first: the rollouts below would mask its memory peak
        progress("grad_step_24x3000: start")
        grad = grad_step(repeats=1 if args.quick else 2)
        rows.append(_row("grad_step_24x3000", "s", grad.pop("how"), batch=24, T=3.0))
        rows[-1]["variants"]["compiled"] = grad
        progress(f"grad_step_24x3000: {_shown(grad, 's')}")
    devs = None
    closed_form = [r.row for r in ROLLOUT_ROWS if r.config == "paper" and not r.overrides]
    if wanted("two_link_numpy_loop") or any(wanted(name) for name in closed_form):
        paths = ("eager",) if args.quick else ("fast", "eager")
        progress(f"numpy check ({', '.join(paths)}): start")
        devs = check_numpy(paths=paths)
        progress(
            "numpy check: max |q| deviation " + ", ".join(f"{k} {d:.1e}" for k, d in devs.items())
        )
        reference = numpy_rate()
        rows.append(_row("two_link_numpy_loop", "molecule-steps/s", "the closed loop as a "
                         "plain NumPy loop, one molecule at a time", T=1.5, batch=2))  # fmt: skip
        rows[-1]["variants"]["numpy"] = reference
    graphs: dict[tuple, set[int]] = {}
    for row in ROLLOUT_ROWS:
        if wanted(row.row):
            rows.append(measure_rollout(row, args.quick, graphs))
            if row.row in closed_form and devs is not None:
                for v in rows[-1]["variants"].values():
                    if v.get("value"):
                        v["vs_numpy"] = v["value"] / reference["value"]
    if wanted("compile_two_link_b2") and not args.quick:  # --quick: see --cold
        progress("compile_two_link_b2 (cold, warm: fresh processes): start")
        row = _row("compile_two_link_b2", "s", "first compiled two-link nnbc rollout of a fresh "
                   "process, imports included; cold: empty inductor cache, warm: the cache it "
                   "left", T=0.004, batch=2)  # fmt: skip
        row["variants"] = compile_seconds()
        rows.append(row)
        progress("compile_two_link_b2: " + ", ".join(
            f"{k} {_shown(v, 's')}" for k, v in row["variants"].items()))  # fmt: skip
    if wanted("controller_step") or wanted("export_nnbc"):
        paths = "eager" if args.quick else "eager, .pt2 from Python and C++; export"
        progress(f"controller_step_b1 ({paths}): start")
        latency = controller_latency(repeats=3000, export=not args.quick)
        row = _row("controller_step_b1", "us", "median µs per nnbc controller step, B = 1, "
                   "1 thread, no rollout", batch=1)  # fmt: skip
        for path in ("eager", "pt2_python", "pt2_cpp"):
            if path not in latency:
                continue  # --quick: no export
            found = latency[path]
            row["variants"][path] = ({"value": found["median"], "p99": found["p99"]} if found
                                     else {"value": None, "unavailable": "not built"})  # fmt: skip
        rows.append(row)
        if "export_seconds_cold" in latency:
            what = ("python -m arnac_torch.export of the nnbc controller: empty compile cache "
                    "(cold); then on it with --no-cache (new_code: g++ on every file); then "
                    "reusing the objects of the same code (warm)")  # fmt: skip
            rows.append(_row("export_nnbc", "s", what))
            for variant in ("cold", "new_code", "warm"):
                value = latency[f"export_seconds_{variant}"]
                rows[-1]["variants"][variant] = {"value": value}
        progress(f"controller_step_b1: eager {latency['eager']['median']:.1f} us")
    if wanted("closed_loop_step_b1") and not args.quick:
        progress("closed_loop_step_b1 (C++, safety on and off): start")
        rows.extend(closed_loop_rows(1_000_000))
    rows.extend(train_rows(args.cold and wanted("train_quick_yaml"),
                           not args.quick and wanted("train_paper_yaml")))  # fmt: skip

    print()
    for line in table(rows):
        print(line)
    if devs is not None:
        print("NumPy loop vs torch, max |q| deviation after 0.5 s (3 molecules): "
              + ", ".join(f"{k} {d:.2e}" for k, d in devs.items()))  # fmt: skip
    result = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "quick": args.quick,
        "load_average": {"start": load, "end": os.getloadavg()},
        "wall_seconds": time.perf_counter() - wall,
        "numpy_check_max_dev": devs,
        "rows": rows,
    }
    print(f"wall {result['wall_seconds']:.0f} s, load average at the end "
          + " ".join(f"{x:.2f}" for x in result["load_average"]["end"]))  # fmt: skip
    if old is not None:
        print(f"\ncompared with {args.compare}:")
        for line in compare(old, result):
            print(line)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    problems = divergence_lines(rows)
    for line in problems:
        print(line, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    from arnac_torch._cli import exit_program

    exit_program(main())
