"""URDF → a flattened serial chain (SPEC §8), in float64 NumPy, ready to become tensors.

Reading is hardened: before any URDF parser sees the bytes, a stdlib ``expat`` pass refuses
DOCTYPE / ENTITY declarations (no entity is ever expanded, no external entity or DTD is ever
resolved), reports malformed XML with its line, and checks the root element is ``<robot>``.
Only then does pytorch-kinematics' URDF parser (``urdf_parser_py``) build the link/joint tree.
Its numbers are plain Python floats; every transform below is computed from them in float64
(pytorch-kinematics' own chain stores offsets in float32, so it is not used for dynamics).

The chain is the path root → ``end_link``. Moving joints on that path (revolute, continuous,
prismatic) are the degrees of freedom; every other joint is *locked at 0*: its child link, and
everything below it, is rigidly attached to its parent, and its inertia is lumped into the
moving body it hangs from. Links rigidly attached before the first moving joint belong to the
fixed base and carry no dynamics. This is exactly what Pinocchio's
``buildReducedModel(model, joints_to_lock, neutral(model))`` computes (the test oracle).

Frames follow the URDF specification: a joint origin is the parent link frame → joint frame;
the axis is in the joint frame (normalised); the inertial origin and inertia tensor are in the
link frame, the tensor expressed in the axes of the inertial origin's rpy (R = Rz·Ry·Rx).
"""

from __future__ import annotations

import contextlib
import difflib
import importlib.metadata
import os
import sys
import threading
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from xml.parsers import expat

import numpy as np


class RobotError(ValueError):
    """A robot description that cannot be used: one readable line naming the file and problem."""


SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
MOVING_JOINT_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class BuiltinRobot:
    """A robot that :func:`arnac_torch.robots.load_robot` knows by name."""

    package: str  # where the URDF comes from: "arnac_torch" or "example-robot-data"
    path: str  # path inside that package's data
    end_link: str  # default end link of the chain
    description: str


BUILTIN_ROBOTS = MappingProxyType(
    {
        "two_link": BuiltinRobot(
            "arnac_torch",
            "assets/two_link.urdf",
            "tip",
            "the paper's planar two-link arm (point masses, x-z plane, gravity -z)",
        ),
        "panda": BuiltinRobot(
            "example-robot-data",
            "panda_description/urdf/panda.urdf",
            "panda_link8",
            "Franka Emika Panda, 7 DoF (hand and fingers locked and lumped into link 7)",
        ),
        **{
            name: BuiltinRobot("example-robot-data", path, end_link, description)
            for name, path, end_link, description in (
                (
                    "ur3",
                    "ur_description/urdf/ur3_robot.urdf",
                    "tool0",
                    "Universal Robots UR3, 6 DoF",
                ),
                (
                    "ur5",
                    "ur_description/urdf/ur5_robot.urdf",
                    "tool0",
                    "Universal Robots UR5, 6 DoF",
                ),
                (
                    "ur10",
                    "ur_description/urdf/ur10_robot.urdf",
                    "tool0",
                    "Universal Robots UR10, 6 DoF",
                ),
                ("xarm7", "xarm_description/urdf/xarm7.urdf", "link_eef", "UFACTORY xArm7, 7 DoF"),
                (
                    "kinova",
                    "kinova_description/robots/kinova.urdf",
                    "j2s6s200_end_effector",
                    "Kinova Jaco2 j2s6s200, 6 DoF",
                ),
                ("z1", "z1_description/urdf/z1.urdf", "link06", "Unitree Z1, 6 DoF"),
                (
                    "so100",
                    "so_arm_description/urdf/so100.urdf",
                    "jaw",
                    "TheRobotStudio SO-ARM100, 6 DoF (the gripper is joint 6)",
                ),
                (
                    "so101",
                    "so_arm_description/urdf/so101.urdf",
                    "moving_jaw_so101_v1_link",
                    "TheRobotStudio SO-ARM101, 6 DoF (the gripper is joint 6)",
                ),
                (
                    "talos_arm",
                    "talos_data/robots/talos_left_arm.urdf",
                    "arm_left_7_link",
                    "PAL Talos, its left arm, 6 DoF",
                ),
            )
        },
    }
)


@dataclass(frozen=True, eq=False)
class ChainData:
    """A serial chain flattened from a URDF, every array float64.

    ``n`` moving joints; body ``i`` is the child link of moving joint ``i`` with everything
    rigidly attached to it; its frame is that child link's frame. Body ``-1`` is the fixed base
    (the root link's frame = the world frame of the dynamics).
    """

    name: str
    source: str  # the path or builtin name it was loaded from
    path: str  # the file actually read
    root_link: str
    end_link: str
    payload_link: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]  # "revolute" | "continuous" | "prismatic"
    locked_joints: tuple[str, ...]  # non-fixed joints off the chain, locked at 0
    axes: np.ndarray  # [n, 3] unit joint axes (joint frame = child body frame)
    tree_rotations: np.ndarray  # [n, 3, 3] body i-1 → joint i frame (columns: joint axes)
    tree_translations: np.ndarray  # [n, 3] joint i origin in body i-1
    limits: np.ndarray  # [n, 2] lower, upper (±inf for continuous)
    velocity_limits: np.ndarray  # [n] URDF <limit velocity> (inf where absent)
    damping: np.ndarray  # [n] URDF <dynamics damping>, viscous coefficient
    friction: np.ndarray  # [n] URDF <dynamics friction>, Coulomb coefficient
    mass: np.ndarray  # [n] lumped body masses
    com: np.ndarray  # [n, 3] lumped centres of mass in the body frame
    inertia_com: np.ndarray  # [n, 3, 3] lumped rotational inertia about the COM, body axes
    link_frames: dict[str, tuple[int, np.ndarray]] = field(repr=False)  # link → (body, 4x4)

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self.link_frames)

    def frame(self, link: str, *, role: str = "link") -> tuple[int, np.ndarray]:
        """(body index, 4x4 pose of ``link`` in that body's frame); RobotError if unknown."""
        if link not in self.link_frames:
            raise RobotError(_unknown_link(self.path, role, link, tuple(self.link_frames)))
        return self.link_frames[link]


# -- small float64 geometry ---------------------------------------------------------------------
def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw → rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _steiner(c: np.ndarray) -> np.ndarray:
    """|c|² 1 − c cᵀ: the parallel-axis (Steiner) term per unit mass."""
    return np.dot(c, c) * np.eye(3) - np.outer(c, c)


def _pose(origin) -> np.ndarray:
    """A URDF ``<origin>`` (or None) as a 4x4 homogeneous transform."""
    out = np.eye(4)
    if origin is not None:
        out[:3, :3] = rpy_matrix(origin.rpy if origin.rpy is not None else (0.0, 0.0, 0.0))
        out[:3, 3] = origin.xyz if origin.xyz is not None else (0.0, 0.0, 0.0)
    return out


# -- reading -----------------------------------------------------------------------------------
_PK_LOCK = threading.Lock()


def _unknown_link(where: str, role: str, name: str, links: tuple[str, ...]) -> str:
    guess = difflib.get_close_matches(name, links, n=1, cutoff=0.0)
    hint = f"; did you mean {guess[0]!r}?" if guess else ""
    return f"{where}: unknown {role} {name!r}{hint} (links: {', '.join(links)})"


def _example_robot_data_dir() -> Path:
    """The ``robots/`` folder of the installed example-robot-data (any packaging)."""
    candidates = []
    env = os.environ.get("EXAMPLE_ROBOT_DATA_MODEL_DIR")
    if env:
        candidates.append(Path(env))
    try:  # older releases ship a Python module
        import example_robot_data  # type: ignore[import-not-found]

        get = getattr(example_robot_data, "getModelPath", None)
        if get is not None:
            with contextlib.suppress(Exception):  # any failure: try the next place
                candidates.append(Path(get("panda_description/urdf/panda.urdf")))
    except ImportError:
        pass
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
        candidates.append(Path(dist.locate_file("share/example-robot-data/robots")))
    except importlib.metadata.PackageNotFoundError:
        pass
    candidates.append(Path(sys.prefix) / "share" / "example-robot-data" / "robots")
    for folder in candidates:
        if (folder / "panda_description").is_dir():
            return folder
        if (folder / "robots" / "panda_description").is_dir():
            return folder / "robots"
    raise RobotError(
        "the builtin robots other than two_link come from example-robot-data, which is not "
        "installed: "
        "pip install example-robot-data"
    )


def resolve_source(source: str | os.PathLike) -> tuple[str, bytes, BuiltinRobot | None]:
    """(where, bytes, builtin or None) for a path or builtin name; RobotError if missing."""
    builtin = BUILTIN_ROBOTS.get(source) if isinstance(source, str) else None
    if builtin is not None and builtin.package == "arnac_torch":
        res = resources.files("arnac_torch.robots").joinpath(builtin.path)
        where = str(res)
        try:
            return where, res.read_bytes(), builtin
        except OSError as exc:
            raise RobotError(f"{where}: URDF file not found ({exc.strerror})") from None
    path = Path(source) if builtin is None else _example_robot_data_dir() / builtin.path
    where = str(path)
    if not path.is_file():
        known = ", ".join(BUILTIN_ROBOTS)
        raise RobotError(f"{where}: URDF file not found (builtin robots: {known})")
    return where, path.read_bytes(), builtin


def _check_xml(data: bytes, where: str) -> list[tuple[str, str]]:
    """Hardened well-formedness pass; returns the (name, type) of every top-level joint.

    Any DOCTYPE (external DTD) or ENTITY declaration is refused when the parser reaches it,
    before anything is defined or expanded.
    """
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    state = {"depth": 0, "root": None}
    joints: list[tuple[str, str]] = []

    def doctype(name, system_id, public_id, has_internal_subset):
        if system_id or public_id:
            raise RobotError(
                f"{where}: refused: the XML references an external DTD "
                f"({system_id or public_id!s}); external entities are not allowed in a URDF "
                "(nothing was loaded)"
            )

    def entity(name, is_parameter, value, base, system_id, public_id, notation):
        if system_id or public_id:
            raise RobotError(
                f"{where}: refused: the XML declares an external entity {name!r} "
                f"(SYSTEM {system_id!r}); external entities are not allowed in a URDF "
                "(nothing was loaded)"
            )
        raise RobotError(
            f"{where}: refused: the XML declares an entity {name!r} (entity declarations, "
            "e.g. an XML bomb, are not allowed in a URDF; nothing was expanded)"
        )

    def end_doctype():
        raise RobotError(
            f"{where}: refused: the XML has a DOCTYPE declaration (not allowed in a URDF)"
        )

    def external(context, base, system_id, public_id):
        raise RobotError(f"{where}: refused: external entity reference {system_id!r}")

    def start(name, attrs):
        if state["root"] is None:
            state["root"] = name
            if name != "robot":
                raise RobotError(
                    f"{where}: not a URDF: the root element is <{name}>, expected <robot>"
                )
        if state["depth"] == 1 and name == "joint":
            joints.append((attrs.get("name", "?"), attrs.get("type", "?")))
        state["depth"] += 1

    def end(name):
        state["depth"] -= 1

    parser.StartDoctypeDeclHandler = doctype
    parser.EndDoctypeDeclHandler = end_doctype
    parser.EntityDeclHandler = entity
    parser.UnparsedEntityDeclHandler = lambda name, *rest: entity(name, False, None, *rest)
    parser.ExternalEntityRefHandler = external
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise RobotError(
            f"{where}: not valid XML (line {exc.lineno}, column {exc.offset}: "
            f"{expat.ErrorString(exc.code)})"
        ) from None
    if state["root"] is None:  # pragma: no cover - expat reports "no element found" first
        raise RobotError(f"{where}: not a URDF: no <robot> element")
    return joints


def _parse_tree(data: bytes, where: str):
    """pytorch-kinematics' URDF parser on already-checked bytes (its warnings silenced)."""
    from pytorch_kinematics.urdf_parser_py import xml_reflection as xmlr
    from pytorch_kinematics.urdf_parser_py.urdf import URDF
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    with _PK_LOCK:  # the parser reports unknown tags through a module-level hook
        saved = core.on_error, xmlr.on_error
        core.on_error = xmlr.on_error = lambda message: None
        try:
            return URDF.from_xml_string(data)
        except Exception as exc:  # noqa: BLE001 - its errors are assertions and bare Exceptions
            text = " ".join(str(exc).split())
            raise RobotError(f"{where}: invalid URDF ({text})") from None
        finally:
            core.on_error, xmlr.on_error = saved


def _finite(where: str, what: str, values) -> None:
    if not np.all(np.isfinite(np.asarray(values, dtype=float))):
        raise RobotError(f"{where}: {what} has a non-finite number ({list(values)})")


def _link_inertia(where: str, link) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com [3], inertia about the com in link axes [3, 3]) of one URDF link, checked."""
    inertial = getattr(link, "inertial", None)
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    mass = float(inertial.mass if inertial.mass is not None else 0.0)
    pose = _pose(inertial.origin)
    inertia = np.zeros((3, 3))
    if inertial.inertia is not None:
        inertia = np.array(inertial.inertia.to_matrix(), dtype=float)
    _finite(where, f"link {link.name!r} inertial", [mass, *pose.ravel(), *inertia.ravel()])
    if mass < 0:
        raise RobotError(f"{where}: link {link.name!r} has a negative mass ({mass:g} kg)")
    moments = np.linalg.eigvalsh(inertia)
    tol = 1e-9 * max(float(np.abs(moments).sum()), 1e-300)
    if moments[0] < -tol:
        raise RobotError(
            f"{where}: link {link.name!r} has an inertia tensor that is not positive "
            f"semi-definite (principal moments {', '.join(f'{m:.6g}' for m in moments)})"
        )
    if moments[2] > moments[0] + moments[1] + tol:
        raise RobotError(
            f"{where}: link {link.name!r} has an inertia tensor that violates the triangle "
            f"inequality (principal moments {', '.join(f'{m:.6g}' for m in moments)}: "
            f"{moments[2]:.6g} > {moments[0]:.6g} + {moments[1]:.6g})"
        )
    rot = pose[:3, :3]
    return mass, pose[:3, 3].copy(), rot @ inertia @ rot.T


def parse_chain(
    source: str | os.PathLike,
    end_link: str | None = None,
    payload_link: str | None = None,
) -> ChainData:
    """Read, check and flatten a URDF (path or builtin name) into a :class:`ChainData`."""
    where, data, builtin = resolve_source(source)
    top_joints = _check_xml(data, where)
    for name, jtype in top_joints:
        if jtype not in SUPPORTED_JOINT_TYPES:
            raise RobotError(
                f"{where}: joint {name!r} has unsupported type {jtype!r} "
                f"(supported: {', '.join(SUPPORTED_JOINT_TYPES)})"
            )
    robot = _parse_tree(data, where)

    links = tuple(link.name for link in robot.links)
    if not links:
        raise RobotError(f"{where}: invalid URDF (no <link>)")
    parent_of: dict[str, object] = {}
    children: dict[str, list] = {name: [] for name in links}
    for joint in robot.joints:
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in children:
                raise RobotError(
                    f"{where}: joint {joint.name!r} names an unknown {role} link {link!r}"
                )
        if joint.child in parent_of:
            raise RobotError(f"{where}: link {joint.child!r} has two parent joints")
        parent_of[joint.child] = joint
        children[joint.parent].append(joint)
    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        raise RobotError(
            f"{where}: invalid URDF: the links must form one tree (roots: {', '.join(roots)})"
        )
    root = roots[0]

    def path_joints(link: str) -> list:
        path = []
        while link != root:
            joint = parent_of[link]
            path.append(joint)
            link = joint.parent
            if len(path) > len(links):
                raise RobotError(f"{where}: invalid URDF: the joints form a cycle")
        return path[::-1]

    # -- the end link ----------------------------------------------------------------------
    if end_link is None and builtin is not None:
        end_link = builtin.end_link
    if end_link is None:
        leaves = [name for name in links if not children[name]]
        moving = {j.name for j in robot.joints if j.type in MOVING_JOINT_TYPES}
        tips = [
            leaf
            for leaf in leaves
            if {j.name for j in path_joints(leaf) if j.type in MOVING_JOINT_TYPES} == moving
        ]
        if len(tips) != 1:
            raise RobotError(
                f"{where}: the kinematic tree branches; pass end_link= one of the leaf links: "
                f"{', '.join(leaves)}"
            )
        end_link = tips[0]
    if end_link not in children:
        raise RobotError(_unknown_link(where, "end_link", end_link, links))

    chain = path_joints(end_link)
    moving = [j for j in chain if j.type in MOVING_JOINT_TYPES]
    if not moving:
        raise RobotError(
            f"{where}: no moving joint between the root {root!r} and end_link {end_link!r}"
        )
    for joint in moving:
        if joint.mimic is not None:
            raise RobotError(
                f"{where}: joint {joint.name!r} on the chain mimics {joint.mimic.joint!r}; "
                "mimic joints are only supported off the chain (locked)"
            )
    index = {joint.name: i for i, joint in enumerate(moving)}

    # -- every link: which body it is rigidly part of, and its pose in that body ----------
    link_frames: dict[str, tuple[int, np.ndarray]] = {root: (-1, np.eye(4))}
    tree_pose: dict[int, np.ndarray] = {}  # moving joint i: body(i-1) → joint frame
    locked: list[str] = []
    stack = [root]
    while stack:
        parent = stack.pop()
        body, pose = link_frames[parent]
        for joint in children[parent]:
            origin = _pose(joint.origin)
            _finite(where, f"joint {joint.name!r} origin", origin.ravel())
            if joint.name in index:
                i = index[joint.name]
                tree_pose[i] = pose @ origin
                link_frames[joint.child] = (i, np.eye(4))
            else:  # fixed, or locked at q = 0 (origin only)
                if joint.type != "fixed":
                    locked.append(joint.name)
                link_frames[joint.child] = (body, pose @ origin)
            stack.append(joint.child)
    link_frames = {name: link_frames[name] for name in links}  # URDF order

    # -- per moving joint -----------------------------------------------------------------
    n = len(moving)
    axes = np.zeros((n, 3))
    limits = np.zeros((n, 2))
    velocity_limits = np.full(n, np.inf)
    damping = np.zeros(n)
    friction = np.zeros(n)
    for i, joint in enumerate(moving):
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), float)
        _finite(where, f"joint {joint.name!r} axis", axis)
        norm = float(np.linalg.norm(axis))
        if norm < 1e-12:
            raise RobotError(f"{where}: joint {joint.name!r} has a zero axis")
        axes[i] = axis / norm
        lower, upper = -np.inf, np.inf
        if joint.type != "continuous" and joint.limit is not None:
            lower, upper = float(joint.limit.lower), float(joint.limit.upper)
            if not lower <= upper:
                raise RobotError(
                    f"{where}: joint {joint.name!r} has lower limit {lower:g} > upper {upper:g}"
                )
        limits[i] = lower, upper
        velocity = getattr(joint.limit, "velocity", None) if joint.limit is not None else None
        if velocity is not None and float(velocity) > 0:
            velocity_limits[i] = float(velocity)
        if joint.dynamics is not None:
            damping[i] = float(joint.dynamics.damping or 0.0)
            friction[i] = float(joint.dynamics.friction or 0.0)
        _finite(where, f"joint {joint.name!r} dynamics", (damping[i], friction[i]))

    # -- lumped inertia per body (about the body origin first, then about the COM) --------
    mass = np.zeros(n)
    first = np.zeros((n, 3))  # sum of m c
    about_origin = np.zeros((n, 3, 3))
    for link in robot.links:
        body, pose = link_frames[link.name]
        if body < 0:
            continue
        m, c, inertia = _link_inertia(where, link)
        rot = pose[:3, :3]
        c = rot @ c + pose[:3, 3]
        mass[body] += m
        first[body] += m * c
        about_origin[body] += rot @ inertia @ rot.T + m * _steiner(c)
    com = np.where(mass[:, None] > 0, first / np.where(mass > 0, mass, 1.0)[:, None], 0.0)
    inertia_com = about_origin - mass[:, None, None] * np.stack([_steiner(c) for c in com])
    inertia_com = 0.5 * (inertia_com + inertia_com.transpose(0, 2, 1))

    tree = np.stack([tree_pose[i] for i in range(n)])
    payload_link = end_link if payload_link is None else payload_link
    out = ChainData(
        name=(source if builtin is not None else (robot.name or Path(where).stem)),
        source=str(source),
        path=where,
        root_link=root,
        end_link=end_link,
        payload_link=payload_link,
        joint_names=tuple(j.name for j in moving),
        joint_types=tuple(j.type for j in moving),
        locked_joints=tuple(locked),
        axes=axes,
        tree_rotations=tree[:, :3, :3].copy(),
        tree_translations=tree[:, :3, 3].copy(),
        limits=limits,
        velocity_limits=velocity_limits,
        damping=damping,
        friction=friction,
        mass=mass,
        com=com,
        inertia_com=inertia_com,
        link_frames=link_frames,
    )
    body, _ = out.frame(payload_link, role="payload_link")
    if body < 0:
        raise RobotError(
            f"{where}: payload_link {payload_link!r} is fixed to the base; a payload there "
            "would not move (choose a link at or after the first moving joint)"
        )
    return out
