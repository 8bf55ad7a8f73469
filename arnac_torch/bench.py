"""Benchmark of the closed loop: ``python -m arnac_torch.bench [--quick] [--json PATH]``.

Paper scenario (``Scenario()``, ``paper_trajectory``, dt = 1 ms), float64, the ``nnbc``
controller (``AdaptiveRBF`` with a population RBFNN, r = 10, p = 10). Measures:

* molecule-steps/s of the batched rollout (``simulate(record=False)``, fast path) at
  B = 1, 50, 500, 5000, the eager loop at B = 50, and a plain per-molecule NumPy loop of the same
  closed loop (written below, checked against the torch path);
* the median latency of one ``AdaptiveRBF.step`` on B = 1 (no_grad);
* seconds and peak memory (max-RSS delta, ``resource.getrusage``) of one gradient-pretraining
  step (``pretrain.pretrain_gradient``, B = 8 starts, 3-s design-model horizon);
* the stage timings of ``configs/paper.yaml`` (skipped with ``--quick``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from . import _compiled
from .controllers import AdaptiveRBF
from .dynamics import Scenario, TwoLinkArm
from .rbfnn import RBFNN
from .simulation import PAPER_Q0, simulate
from .trajectory import paper_trajectory

DT = 1e-3


# -- the plain NumPy reference loop, one molecule at a time ------------------------------------
def numpy_rollout(centres, widths, weights, steps, *, arm=None, scenario=None, floor=1e-3):
    """One molecule, per-step NumPy float64: eq. 20 torque, eq. 22 Euler update, RK4 + ZOH,
    friction, mass change and disturbance. Returns the final (q, q̇, Ŵ)."""
    arm = arm or TwoLinkArm()
    sc = scenario or Scenario()
    lam, kgain, rate, robust = np.array([10.0, 5.0]), np.array([55.0, 40.0]), 20.0, 1.0
    visc, coul = np.array(arm.viscous), np.array(arm.coulomb)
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
        m2 = (
            sc.m2_after
            if (sc.mass_change_time is not None and t >= sc.mass_change_time - tol)
            else arm.m2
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


def _rate(batch, T, compile):
    ctrl = AdaptiveRBF(_population(batch))
    with torch.no_grad():
        start = time.perf_counter()
        simulate(ctrl, T=T, batch=batch, record=False, compile=compile)
        elapsed = time.perf_counter() - start
    return batch * round(T / DT) / elapsed


def check_numpy(n=3, T=0.5):
    """Max |q_torch - q_numpy| after T over n molecules (fast and eager torch paths)."""
    net = _population(n, seed=1)
    with torch.no_grad():
        fast = simulate(AdaptiveRBF(net), T=T, batch=n, compile=True)
        eager = simulate(AdaptiveRBF(net), T=T, batch=n, compile=False)
    steps = round(T / DT)
    devs = {"fast": 0.0, "eager": 0.0}
    for i in range(n):
        q, _, _ = numpy_rollout(
            net.centres[i].detach().numpy(),
            net.widths[i].detach().numpy(),
            net.weights[i].detach().numpy(),
            steps,
        )
        for name, r in (("fast", fast), ("eager", eager)):
            # the rollout's q at sample `steps` is the state after `steps` integrations
            devs[name] = max(devs[name], float(np.abs(r.q[i, steps].numpy() - q).max()))
    return devs


def numpy_rate(n=2, steps=1500):
    net = _population(n, seed=2)
    start = time.perf_counter()
    for i in range(n):
        numpy_rollout(
            net.centres[i].detach().numpy(),
            net.widths[i].detach().numpy(),
            net.weights[i].detach().numpy(),
            steps,
        )
    return n * steps / (time.perf_counter() - start)


def controller_step_us(repeats=3000):
    ctrl = AdaptiveRBF(RBFNN.random(generator=torch.Generator().manual_seed(0)))
    state = ctrl.init_state(1, torch.float64, "cpu")
    q = torch.tensor([PAPER_Q0], dtype=torch.float64)
    qd = torch.zeros(1, 2, dtype=torch.float64)
    ref = paper_trajectory()(torch.zeros(1, dtype=torch.float64))
    times = []
    with torch.no_grad():
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            ctrl.step(state, q, qd, ref, DT)
            times.append(time.perf_counter_ns() - t0)
    return statistics.median(times) / 1e3


def grad_step(steps: int = 3):
    """Seconds per gradient-pretraining step (8 starts, 3-s horizon) and the peak-RSS growth
    over the warm-up and timed steps (MB; compile included, so an upper bound).

    A one-step warm-up run first pays the compile of the differentiable step (cached after).
    Call it before the big rollouts, so that their memory does not hide this peak.
    """
    from .pretrain import PretrainProblem, pretrain_gradient

    problem = PretrainProblem(horizon=3.0)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    pretrain_gradient(problem, seeds=(0,), starts=8, steps=1)
    warmup = time.perf_counter() - start
    start = time.perf_counter()
    pretrain_gradient(problem, seeds=(0,), starts=8, steps=steps)
    seconds = (time.perf_counter() - start) / steps
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "seconds": seconds,
        "peak_memory_mb": (rss - rss0) / 1024,
        "warmup_seconds": warmup,
        "how": f"pretrain_gradient(starts=8, steps={steps}) after a 1-step warm-up",
    }


def paper_config():
    nulls = dict.fromkeys(("total", "baselines", "acroa", "grad", "outputs"))
    config = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"
    try:
        import arnac_torch.train  # noqa: F401
    except ImportError:
        return nulls, "not available (no arnac_torch.train)"
    if not config.exists():
        return nulls, f"not available (no {config})"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "arnac_torch.train", "--config", str(config)]
        proc = subprocess.run([*cmd, "--out", str(out), "--quiet"], capture_output=True, text=True)
        metrics = out / "metrics.json"
        if proc.returncode != 0 or not metrics.exists():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
            return nulls, f"not available (train failed: {tail[0][:200]})"
        timings = json.loads(metrics.read_text()).get("timings", {})
    return {k: timings.get(k) for k in nulls}, "ok"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the paper-config timing")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, dt = 1 ms")

    start = time.perf_counter()
    _compiled.native_kernel(torch.float64)
    with torch.no_grad():
        simulate(AdaptiveRBF(_population(2)), T=0.02, batch=2, record=False, compile=True)
    compile_s = time.perf_counter() - start
    cached = "(C build + load; ~0 when already in the on-disk cache)"
    print(f"fast-path compile/load seconds: {compile_s:.2f} {cached}")

    grad = grad_step()  # first: the rollouts below would mask its memory peak
    devs = check_numpy()
    print(
        f"numpy vs torch, max |q| deviation after 0.5 s (3 molecules): fast {devs['fast']:.2e},"
        f" eager {devs['eager']:.2e}"
    )
    np_rate = numpy_rate()
    eager50 = _rate(50, 0.2, False)
    horizons = {1: 2.0, 50: 2.0, 500: 2.0, 5000: 0.5}
    rows = []
    print(f"\n{'B':>6} {'path':>7} {'molecule-steps/s':>17} {'numpy loop':>11} {'ratio':>8}")
    print(f"{50:>6} {'eager':>7} {eager50:>17.3e} {np_rate:>11.3e} {eager50 / np_rate:>8.1f}")
    for batch, T in horizons.items():
        rate = _rate(batch, T, True)
        rows.append(
            {
                "batch": batch,
                "molecule_steps_per_s": rate,
                "numpy_loop_molecule_steps_per_s": np_rate,
                "ratio": rate / np_rate,
            }
        )
        print(f"{batch:>6} {'fast':>7} {rate:>17.3e} {np_rate:>11.3e} {rate / np_rate:>8.1f}")

    step_us = controller_step_us()
    print(f"\ncontroller step (AdaptiveRBF.step, B=1, no_grad): median {step_us:.1f} us")
    print(
        f"gradient step: {grad['seconds']:.2f} s, peak RSS growth {grad['peak_memory_mb']:.0f} MB"
        f" ({grad['how']}; max-RSS delta via resource.getrusage)"
    )
    if args.quick:
        paper, status = dict.fromkeys(("total", "baselines", "acroa", "grad", "outputs")), "skipped"
    else:
        paper, status = paper_config()
    print(f"configs/paper.yaml: {status}")
    if status == "ok":
        print("  " + ", ".join(f"{k} {v:.1f} s" for k, v in paper.items() if v is not None))

    if args.json:
        result = {
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "compile_seconds": compile_s,
            "numpy_check_max_dev": devs,
            "eager_b50_molecule_steps_per_s": eager50,
            "rollout": rows,
            "controller_step_us": {"median": step_us},
            "grad_step": {k: grad[k] for k in ("seconds", "peak_memory_mb")},
            "paper_config_seconds": paper,
        }
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
