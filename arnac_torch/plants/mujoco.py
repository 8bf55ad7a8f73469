"""MuJoCo as a second, independent plant: the same URDF, imported and integrated by MuJoCo.

The loader recipe (what :func:`load_model` does to the file :func:`~arnac_torch.load_robot`
read, and why):

* every ``<visual>`` / ``<collision>`` is dropped: vendor URDFs reference meshes by
  ``package://``, which MuJoCo cannot resolve; without geoms there are no contacts either
  (the package's plant has none);
* the joints the package locks (off the chain, e.g. the Panda's fingers) become ``fixed`` and
  lose their ``<mimic>``: otherwise MuJoCo imports them as slide joints tied by an equality
  constraint (nv = 9 on the Panda);
* ``<compiler boundinertia="1e-12" fusestatic="false"/>``: the two-link arm's point masses have
  zero inertia, which MuJoCo refuses (the bound moves M by ~1e-12 relative); bodies of fixed
  joints stay bodies, so the payload link exists to weld the payload to;
* the payload (eq. 29) is a welded point-mass body at the payload link's origin whose mass is
  set every step (``body_mass``), so the change at 3 s happens inside MuJoCo's dynamics;
* gravity is the robot's ``gravity_vector``; no armature (the package's model has none);
* friction: ``sgn`` zeroes MuJoCo's ``damping``/``frictionloss`` and applies the package's
  F(q̇) = viscous q̇ + coulomb sgn q̇ as a torque at every integrator stage; ``native`` sets
  ``dof_damping`` = viscous and ``dof_frictionloss`` = coulomb (MuJoCo's constraint-based dry
  friction, which can hold a joint at rest);
* joint ranges are MuJoCo constraints when ``joint_limits`` is on, off otherwise.

Stepping (:class:`MujocoEngine`): the closed loop
(:func:`arnac_torch.sim.simulation.closed_loop_step`)
stays the package's own; MuJoCo replaces only the integrator. Per control period and robot the
state q, q̇ is written into that robot's ``MjData``, τ (already clipped by the loop) is held, and
one ``mj_step`` of MuJoCo's RK4 (or Euler) at dt runs. τ − u − F (sgn) goes in as
``qfrc_applied`` from MuJoCo's control callback, which runs at every RK4 stage (stage times t,
t+h/2, t+h/2, t+h), so the disturbance u is evaluated at the stages exactly as the package's RK4
does. A plain loop over the batch: MuJoCo's ``rollout``/``Batch`` take no Python callback, and a
second thread gave nothing on a 2-core machine (measured-facts.md).
"""

from __future__ import annotations

import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import torch

from ..names import FRICTIONS, MUJOCO_INTEGRATORS
from ..robots import RobotModel, TwoLinkArm
from ..robots.urdf import _check_xml, resolve_source
from . import INSTALL_HINT

PAYLOAD_BODY = "arnac_payload"
BOUND_INERTIA = 1e-12
INTEGRATORS = MUJOCO_INTEGRATORS


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ImportError(
            f"the MuJoCo plant needs the mujoco package, which is not installed: {INSTALL_HINT}"
        ) from None
    return mujoco


def prepared_urdf(robot: RobotModel) -> str:
    """The robot's URDF text as MuJoCo will import it (see the module docstring)."""
    if robot.urdf is None:
        raise ValueError(f"robot {robot.name!r} has no URDF file for MuJoCo to import")
    shape = ("m1", "m2", "l1", "l2")
    if isinstance(robot, TwoLinkArm) and any(
        getattr(robot, k) != getattr(TwoLinkArm, k) for k in shape
    ):
        raise ValueError(
            "the MuJoCo plant imports two_link.urdf (Table 1's masses and lengths); this "
            f"TwoLinkArm differs from it: {robot}"
        )
    where, data, _ = resolve_source(robot.urdf)
    _check_xml(data, where)
    root = ET.fromstring(data)  # noqa: S314 - checked by _check_xml (no DTD, no entities)
    chain = getattr(robot, "chain", None)
    locked = set(chain.locked_joints) if chain is not None else set()
    for element in list(root):
        if element.tag == "link":
            for child in list(element):
                if child.tag in ("visual", "collision"):
                    element.remove(child)
        elif element.tag == "joint" and element.get("name") in locked:
            element.set("type", "fixed")
            for child in list(element):
                if child.tag in ("mimic", "limit"):
                    element.remove(child)
        elif element.tag in ("mujoco", "transmission", "gazebo"):
            root.remove(element)
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(
        extension,
        "compiler",
        boundinertia=repr(BOUND_INERTIA),
        fusestatic="false",
        discardvisual="true",
    )
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class MujocoModel:
    """A compiled model and what the engine needs to index it."""

    model: object  # mujoco.MjModel
    payload_body: int  # body id of the welded payload
    joint_names: tuple[str, ...]


def _spec(robot: RobotModel, dt: float, integrator: str):
    """The MjSpec of the recipe (module docstring) before compiling: the prepared URDF, the
    robot's gravity, dt, the integrator, and the welded payload body (mass 1 while compiling)."""
    mujoco = _mujoco()
    if integrator not in INTEGRATORS:
        raise ValueError(f"the MuJoCo plant has no integrator {integrator!r} ({INTEGRATORS})")
    spec = mujoco.MjSpec.from_string(prepared_urdf(robot))
    spec.option.gravity = robot.gravity_vector.detach().cpu().numpy().astype(float)
    spec.option.timestep = dt
    spec.option.integrator = (
        mujoco.mjtIntegrator.mjINT_RK4 if integrator == "rk4" else mujoco.mjtIntegrator.mjINT_EULER
    )
    parent = spec.body(robot.payload_link)
    if parent is None:
        raise ValueError(f"MuJoCo's import of {robot.urdf} has no body {robot.payload_link!r}")
    # Set every inertial field explicitly (an unset ipos would compile as pos) and keep the
    # body unfused; its mass is overwritten every step.
    payload = parent.add_body(name=PAYLOAD_BODY, pos=[0.0, 0.0, 0.0], quat=[1.0, 0.0, 0.0, 0.0])
    payload.explicitinertial = True
    payload.ipos = [0.0, 0.0, 0.0]
    payload.iquat = [1.0, 0.0, 0.0, 0.0]
    payload.mass = 1.0
    payload.inertia = [BOUND_INERTIA] * 3
    return spec


def load_model(
    robot: RobotModel,
    *,
    friction: str = "sgn",
    joint_limits: bool = False,
    dt: float = 1e-3,
    integrator: str = "rk4",
) -> MujocoModel:
    """Build the MuJoCo model of ``robot`` from its URDF (module docstring: the recipe)."""
    mujoco = _mujoco()
    if friction not in FRICTIONS:
        raise ValueError(f"plant.friction must be sgn or native, got {friction!r}")
    model = _spec(robot, dt, integrator).compile()
    names = tuple(model.joint(j).name for j in range(model.njnt))
    if model.nv != robot.dof or names != tuple(robot.joint_names):
        raise ValueError(
            f"MuJoCo's import of {robot.urdf} has joints {names}, the package's robot "
            f"{tuple(robot.joint_names)}"
        )
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    slide = mujoco.mjtJoint.mjJNT_SLIDE
    if any(int(t) not in (int(hinge), int(slide)) for t in model.jnt_type):
        raise ValueError(f"MuJoCo's import of {robot.urdf} has a joint that is not 1-DoF")
    model.body_mass[model.body(PAYLOAD_BODY).id] = 0.0
    model.body_inertia[model.body(PAYLOAD_BODY).id] = 0.0  # a point mass (eq. 29)
    if friction == "native":
        model.dof_damping[:] = robot.viscous.detach().cpu().numpy()
        model.dof_frictionloss[:] = robot.coulomb.detach().cpu().numpy()
    else:
        model.dof_damping[:] = 0.0
        model.dof_frictionloss[:] = 0.0
    model.dof_armature[:] = 0.0
    # MuJoCo's import read the same <limit lower upper>; continuous joints have none.
    limits = robot.joint_limits.detach().cpu().numpy()
    model.jnt_limited[:] = np.isfinite(limits).all(-1) if joint_limits else 0
    return MujocoModel(model, model.body(PAYLOAD_BODY).id, names)


def _numbers(values) -> str:
    """Numbers as MJCF text, each exact (repr: the shortest string that reads back the same
    double; MjSpec.to_xml keeps ~6 significant digits, 1e-7 off in M)."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(values))


def mjcf(robot: RobotModel, *, joint_limits: bool = False, dt: float = 1e-3,
         integrator: str = "rk4") -> str:  # fmt: skip
    """The MJCF text of :func:`load_model`'s model with ``friction="sgn"`` (no MuJoCo damping
    or frictionloss: the loop applies F(q̇) as a torque), every number exact: a C program that
    loads it (``mj_loadXML``) compiles the same model. Two steps of the recipe are the
    loader's to do after loading, as :func:`load_model` does them: the payload body
    ``arnac_payload`` is written with mass 1 (MuJoCo refuses a massless body with inertia
    while compiling): set its ``body_mass`` to the payload (0 before it appears) and its
    ``body_inertia`` to 0 (a point mass)."""
    spec = _spec(robot, dt, integrator)
    limits = robot.joint_limits.detach().cpu().numpy()
    spec.compile()  # the names and the element order to_xml writes
    root = ET.fromstring(spec.to_xml())  # noqa: S314 - MuJoCo's own output
    option = root.find("option")
    if option is None:
        option = ET.Element("option")
        root.insert(1, option)
    option.set("timestep", repr(float(dt)))
    option.set("gravity", _numbers(spec.option.gravity))
    option.set("integrator", "RK4" if integrator == "rk4" else "Euler")
    for element in root.iter("body"):
        body = spec.body(element.get("name"))
        element.set("pos", _numbers(body.pos))
        element.set("quat", _numbers(body.quat))
        inertial = element.find("inertial")
        if inertial is None:
            continue
        for key in ("quat", "diaginertia", "fullinertia"):
            inertial.attrib.pop(key, None)
        inertial.set("pos", _numbers(body.ipos))
        inertial.set("mass", repr(float(body.mass)))
        if np.isfinite(body.fullinertia).all() and element.get("name") != PAYLOAD_BODY:
            inertial.set("fullinertia", _numbers(body.fullinertia))
        else:
            inertial.set("quat", _numbers(body.iquat))
            inertial.set("diaginertia", _numbers(body.inertia))
    index = {name: j for j, name in enumerate(robot.joint_names)}
    for element in root.iter("joint"):
        joint = spec.joint(element.get("name"))
        element.set("pos", _numbers(joint.pos))
        element.set("axis", _numbers(joint.axis))
        j = index.get(element.get("name"))
        bounded = j is not None and joint_limits and bool(np.isfinite(limits[j]).all())
        element.set("limited", "true" if bounded else "false")
        if bounded:
            element.set("range", _numbers(limits[j]))
        for key in ("damping", "frictionloss", "armature"):
            element.set(key, "0")
    ET.indent(root)
    header = (
        f"<!-- {robot.name} by arnac_torch.plants.mujoco.mjcf (exact numbers; set body "
        f"{PAYLOAD_BODY}'s mass to the payload and its inertia to 0 after loading) -->\n"
    )
    return header + ET.tostring(root, encoding="unicode") + "\n"


def dynamics_terms(mj: MujocoModel, q, qd, payload: float = 0.0):
    """(M [n, n], C q̇ + G [n]) from MuJoCo at one state (``mj_fullM``, ``qfrc_bias``)."""
    mujoco = _mujoco()
    model = mj.model
    data = mujoco.MjData(model)
    model.body_mass[mj.payload_body] = payload
    data.qpos[:] = q
    data.qvel[:] = qd
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    return mass, data.qfrc_bias.copy()


# The control callback is process-global in MuJoCo; the engine that steps sets what it reads.
_LOCK = threading.Lock()


class MujocoEngine:
    """MuJoCo in place of the package's integrator, for a batch of independent robots.

    ``engine.integrator(spec, batch)`` returns a callable with the signature of
    :func:`arnac_torch.sim.simulation.rk4_step`, which :func:`arnac_torch.simulate` calls when a
    :class:`~arnac_torch.sim.simulation.RolloutSpec` carries this engine.
    """

    def __init__(self, friction: str = "sgn", joint_limits: bool = False) -> None:
        self.friction = friction
        self.joint_limits = joint_limits

    def __repr__(self) -> str:
        return f"MujocoEngine(friction={self.friction!r}, joint_limits={self.joint_limits})"

    def describe(self) -> dict:
        return {"engine": "mujoco", "friction": self.friction, "joint_limits": self.joint_limits}

    def integrator(self, spec, batch: int):
        if spec.substeps != 1:  # the stage-wise disturbance below assumes one step of dt
            raise ValueError(
                f"the MuJoCo plant runs one integrator step per control period, but this robot "
                f"needs sim.substeps = {spec.substeps} (a stiff plant): use plant.engine: torch, "
                "or a smaller sim.dt"
            )
        mujoco = _mujoco()
        robot = spec.robot
        mj = load_model(
            robot,
            friction=self.friction,
            joint_limits=self.joint_limits,
            dt=spec.dt,
            integrator=spec.integrator,
        )
        model = mj.model
        datas = [mujoco.MjData(model) for _ in range(batch)]
        viscous = robot.viscous.detach().cpu().numpy().astype(float)
        coulomb = robot.coulomb.detach().cpu().numpy().astype(float)
        sgn = self.friction == "sgn"
        quarter, three_quarters = 0.25 * spec.dt, 0.75 * spec.dt
        current: dict = {}

        def control(m, d) -> None:
            # d.time is reset to 0 at each step: stage times 0, h/2, h/2, h → u rows 0, 1, 1, 2
            t = d.time
            u = current["u"][0 if t < quarter else 1 if t < three_quarters else 2]
            force = current["tau"] - u
            if current["friction"]:
                force = force - (viscous * d.qvel + coulomb * np.sign(d.qvel))
            d.qfrc_applied[:] = force

        def integrate(robot_, q, qd, tau, payload, disturbance, dt, friction):
            qn = q.detach().cpu().numpy()
            qdn = qd.detach().cpu().numpy()
            taun = tau.detach().cpu().numpy()
            u = disturbance.detach().cpu().numpy()
            model.body_mass[mj.payload_body] = float(payload)
            if not sgn:  # native friction: MuJoCo's own, switched by the scenario
                model.dof_damping[:] = viscous if friction else 0.0
                model.dof_frictionloss[:] = coulomb if friction else 0.0
            current["u"] = u
            current["friction"] = bool(friction) and sgn
            q_next = np.empty_like(qn)
            qd_next = np.empty_like(qdn)
            with _LOCK:
                saved = mujoco.get_mjcb_control()
                mujoco.set_mjcb_control(control)
                try:
                    for b, d in enumerate(datas):
                        d.time = 0.0
                        d.qpos[:] = qn[b]
                        d.qvel[:] = qdn[b]
                        current["tau"] = taun[b]
                        mujoco.mj_step(model, d)
                        q_next[b] = d.qpos
                        qd_next[b] = d.qvel
                finally:
                    mujoco.set_mjcb_control(saved)
            return (
                torch.as_tensor(q_next, dtype=q.dtype, device=q.device),
                torch.as_tensor(qd_next, dtype=qd.dtype, device=qd.device),
            )

        return integrate
