"""Benchmark of the closed loop: ``python -m arnac_torch.bench [--quick] [--json PATH]``.

Paper scenario (``Scenario()``, ``paper_trajectory``, dt = 1 ms), float64, the ``nnbc``
controller (``AdaptiveRBF`` with a population RBFNN, r = 10, p = 10). Measures:

* molecule-steps/s of the batched rollout (``simulate(record=False)``, fast path) at
  B = 1, 50, 500, 5000, the eager loop at B = 50, and a plain per-molecule NumPy loop of the same
  closed loop (written below, checked against the torch path);
* the median latency of one ``AdaptiveRBF.step`` on B = 1 (no_grad);
* seconds and peak memory (max-RSS delta, ``resource.getrusage``) of one gradient-pretraining
  step (24 starts, 3-s design-model horizon, forward + backward);
* the same nnbc closed loop on other robots (``rollout_robot``): the two-link arm through its
  URDF rigid-body model vs the closed form, and the Franka Panda (7 joints);
* the seconds to compile a new configuration, cold (empty inductor cache) and warm;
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

from .controllers import PD, AdaptiveRBF
from .paper import GAINS
from .paper import Q0 as PAPER_Q0
from .rbfnn import RBFNN
from .robots import TwoLinkArm, load_robot
from .scenario import Scenario
from .simulation import RolloutSpec, simulate
from .trajectory import auto_trajectory, paper_trajectory

DT = 1e-3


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


def _rate(batch, T, compile, spec: RolloutSpec | None = None, warm: bool = True):
    """molecule-steps/s of the nnbc closed loop (``spec``: default the paper's), after a short
    warm-up rollout that pays the compile of this batch size."""
    spec = spec or RolloutSpec()
    dof = spec.robot.dof
    net = RBFNN.random(
        inputs=5 * dof, outputs=dof, population=batch, generator=torch.Generator().manual_seed(0)
    )
    ctrl = AdaptiveRBF(net, lam=5.0 if dof != 2 else GAINS.lam, k=20.0 if dof != 2 else GAINS.k)
    with torch.no_grad():
        if warm and compile:
            simulate(ctrl, spec, T=0.02, batch=batch, record=False, compile=compile)
        start = time.perf_counter()
        simulate(ctrl, spec, T=T, batch=batch, record=False, compile=compile)
        elapsed = time.perf_counter() - start
    return batch * round(T / DT) / elapsed


def panda_spec() -> RolloutSpec:
    """Panda (example-robot-data, chain to panda_link8) on its auto trajectory."""
    robot = load_robot("panda", "panda_link8")
    trajectory = auto_trajectory(robot.joint_limits, amplitude=0.25, frequencies=(0.5, 1.0))
    q0 = trajectory(torch.zeros((), dtype=torch.float64))[0] + 0.1
    return RolloutSpec(
        robot=robot,
        trajectory=trajectory,
        q0=q0,
        scenario=Scenario(disturbance_amplitude=2.0),
    )


def compile_seconds() -> dict[str, float]:
    """Seconds of the first compiled two_link nnbc rollout (B = 2) in a fresh process: "cold"
    with an empty inductor cache, "warm" with the cache the cold run left on disk."""
    code = (
        "import time, torch; t = time.perf_counter(); "
        "from arnac_torch.bench import _rate; _rate(2, 0.004, True, warm=False); "
        "print(time.perf_counter() - t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        for name in ("cold", "warm"):
            proc = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, env=env
            )
            out[name] = (
                float(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else None
            )
    return out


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


def _percentiles(times_ns) -> dict[str, float]:
    ordered = sorted(times_ns)
    return {
        "median": statistics.median(ordered) / 1e3,
        "p99": ordered[min(len(ordered) - 1, len(ordered) * 99 // 100)] / 1e3,
    }


def controller_latency(repeats=3000) -> dict:
    """µs per controller step at B = 1, one thread, float64, for the paper's nnbc law: the
    eager ``AdaptiveRBF.step``, the exported ``.pt2`` step from Python, and from the C++ example
    (built here when cmake and a compiler exist); plus the seconds of the export itself, in a
    fresh process with an empty compile cache."""
    from .checkpoint import save_controller
    from .export import StepFunction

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
    with tempfile.TemporaryDirectory() as folder:
        checkpoint, package = Path(folder) / "rbf_nnbc.pt", Path(folder) / "nnbc.pt2"
        save_controller(checkpoint, ctrl, name="nnbc", dt=DT, robot=TwoLinkArm())
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(Path(folder) / "cache")}
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "arnac_torch.export", str(checkpoint), "--out", str(package)],
            check=True, capture_output=True, env=env,
        )  # fmt: skip
        result["export_seconds_cold"] = time.perf_counter() - t0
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


def mujoco_ratio(batch: int = 50, T: float = 0.2) -> dict | None:
    """The Panda (configs/panda.yaml's gains: no robot diverges) under nnbc at ``batch``:
    molecule-steps/s of the MuJoCo plant (a plain loop over robots, eager controller) against
    the torch engine (compiled), in this process; None without mujoco or the configs folder."""
    from .experiment import Experiment, load
    from .plants import mujoco_missing

    config = Path(__file__).resolve().parents[1] / "configs" / "panda.yaml"
    if mujoco_missing() or not config.is_file():
        return None
    exp = Experiment(load(config, ["plant.torque_limits=none"]))
    controller = exp.controller("nnbc", exp.random_networks(list(range(batch))))
    row: dict = {"batch": batch}
    for engine in ("torch", "mujoco"):
        spec = exp.deploy_spec(engine).replace(T=T)
        compile = engine == "torch"
        with torch.no_grad():
            if compile:  # pay the compile of this configuration first
                simulate(controller, spec, T=0.02, batch=batch, record=False, compile=True)
            start = time.perf_counter()
            run = simulate(controller, spec, batch=batch, record=False, compile=compile)
            elapsed = time.perf_counter() - start
        row[f"{engine}_molecule_steps_per_s"] = batch * spec.steps / elapsed
        row[f"{engine}_diverged"] = int(run.diverged.sum())
    row["ratio"] = row["mujoco_molecule_steps_per_s"] / row["torch_molecule_steps_per_s"]
    return row


def substep_cost(T: float = 0.05) -> list[dict]:
    """ms per control step of a stiff arm (the xArm7 of example-robot-data: M⁻¹D up to 1.5e4
    1/s) with RK4 and the substeps ``auto`` picks, and implicit Euler at one step; eager,
    B = 1, PD, one thread. RK4 at one step is run for its time of divergence only (a diverged
    rollout is not timed). Empty when example-robot-data is missing."""
    from .robots.urdf import RobotError, _example_robot_data_dir
    from .simulation import plant_stiffness

    try:
        robot = load_robot(
            _example_robot_data_dir() / "xarm_description" / "urdf" / "xarm7.urdf", "link_eef"
        )
    except (RobotError, ValueError):
        return []
    trajectory = auto_trajectory(robot.joint_limits, robot.velocity_limits)
    q0 = trajectory(torch.zeros((), dtype=torch.float64))[0]
    base = RolloutSpec(robot=robot, trajectory=trajectory, q0=q0, T=T,
                       scenario=Scenario(disturbance_amplitude=1.0))  # fmt: skip
    auto = plant_stiffness(robot, DT, "rk4", "auto", True).substeps
    rows = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    for integrator, substeps in (("rk4", 1), ("rk4", auto), ("implicit_euler", 1)):
        spec = base.replace(integrator=integrator, substeps=substeps)
        with torch.no_grad():
            start = time.perf_counter()
            run = simulate(PD(10.0, 1.0), spec, record=False, compile=False)
            ms = (time.perf_counter() - start) / spec.steps * 1e3
        diverged = bool(run.diverged.any())
        rows.append({"integrator": integrator, "substeps": substeps,
                     "ms_per_step": None if diverged else ms,
                     "diverged_at": float(run.diverged_at[0]) if diverged else None})  # fmt: skip
    torch.set_num_threads(threads)
    return rows


def grad_step(starts: int = 24, repeats: int = 2):
    """Seconds per step of the gradient baseline: J of ``starts`` molecules on the 3-s design
    horizon (3000 control periods) forward, and its backward pass (the paper config's
    3 seeds x 8 starts), after one warm-up step that pays the compile; and the peak-RSS growth
    (MB, compile included, so an upper bound)."""
    from .pretrain import PretrainProblem

    problem = PretrainProblem()
    X = problem.sample(starts, torch.Generator().manual_seed(0))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    def step():
        x = X.clone().requires_grad_(True)
        problem(x).sum().backward()

    start = time.perf_counter()
    step()
    warmup = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(repeats):
        step()
    seconds = (time.perf_counter() - start) / repeats
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "seconds": seconds,
        "peak_memory_mb": (rss - rss0) / 1024,
        "warmup_seconds": warmup,
        "how": f"{starts} starts x 3000 steps, forward + backward, after a warm-up step",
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
    parser = argparse.ArgumentParser(
        prog="python -m arnac_torch.bench",
        description="Benchmark of the batched closed loop against a per-robot NumPy loop.",
    )
    parser.add_argument("--quick", action="store_true", help="skip the paper-config timing")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, dt = 1 ms")

    compile_s = compile_seconds()
    print(
        "compile of a new configuration (fresh process, two_link nnbc): "
        + ", ".join(f"{k} {'failed' if s is None else f'{s:.1f} s'}" for k, s in compile_s.items())
    )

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

    robot_rows = []
    specs = {"two_link (closed form)": RolloutSpec()}
    specs["two_link (URDF, rigid body)"] = RolloutSpec(robot=load_robot("two_link"))
    try:
        specs["panda"] = panda_spec()
    except ValueError as exc:  # example-robot-data missing
        print(f"panda: not available ({exc})")
    print(f"\n{'robot':>28} {'B':>5} {'molecule-steps/s':>17}  graph")
    # A configuration's first batch size gets a static graph, later ones the dynamic-batch graph
    # (compiled.py); the rollout table above has compiled the closed form at four sizes already.
    seen = {"two_link (closed form)"}
    for name, spec in specs.items():
        for batch in (50, 500):
            graph = "dynamic batch" if name in seen else "static"
            seen.add(name)
            rate = _rate(batch, 0.3 if "panda" in name else 0.5, True, spec)
            robot_rows.append(
                {"robot": name, "batch": batch, "molecule_steps_per_s": rate, "graph": graph}
            )
            print(f"{name:>28} {batch:>5} {rate:>17.3e}  {graph}")

    engines = mujoco_ratio()
    if engines:
        print(
            f"\nPanda nnbc B = {engines['batch']}: MuJoCo plant "
            f"{engines['mujoco_molecule_steps_per_s']:.3e} molecule-steps/s, torch engine "
            f"(compiled) {engines['torch_molecule_steps_per_s']:.3e}: {engines['ratio']:.2f}x "
            f"(diverged: {engines['mujoco_diverged']} / {engines['torch_diverged']})"
        )
    substeps = substep_cost()
    if substeps:
        print(f"\n{'stiff plant (xArm7, eager, B=1, 1 thread)':>40} {'ms/step':>10}")
        for row in substeps:
            label = f"{row['integrator']} x{row['substeps']}"
            ms = row["ms_per_step"]
            shown = f"{ms:>10.2f}" if ms else f"diverged at t = {row['diverged_at']:g} s"
            print(f"{label:>40} {shown}")
    latency = controller_latency()
    print(f"\n{'controller step (nnbc, B=1, 1 thread)':>40} {'median us':>10} {'p99 us':>8}")
    for path, label in (("eager", "eager Python"), ("pt2_python", ".pt2 from Python"),
                        ("pt2_cpp", ".pt2 from C++ (examples/cpp)")):  # fmt: skip
        row = latency[path]
        shown = f"{row['median']:>10.1f} {row['p99']:>8.1f}" if row else f"{'not built':>19}"
        print(f"{label:>40} {shown}")
    print(f"export of the controller (empty compile cache): {latency['export_seconds_cold']:.1f} s")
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
            "rollout_robot": robot_rows,
            "controller_step_us": latency,
            "substeps_xarm7": substeps,
            "mujoco_vs_torch_panda": engines,
            "grad_step": {k: grad[k] for k in ("seconds", "peak_memory_mb")},
            "paper_config_seconds": paper,
        }
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
