"""URDF robot description: generate it from the arm's YAML, and build a Pinocchio model from it.

No rclpy. :func:`generate_urdf` writes the bare arm of a :class:`~puma_sim.robot.RobotDescription`
(no payload, no drive-train terms) as URDF text; the console script ``puma_urdf`` writes or checks
``urdf/puma560.urdf`` from ``config/puma560.yaml``, so the two cannot drift.

Frames (REP-103: metres, radians, kilograms, z up at the base):

- ``base_link`` is DH frame 0 (gravity along its -z);
- ``link<i>`` is the frame of joint i: DH frame i-1 turned by ``q_i`` about its z axis. URDF places a
  joint's axis through its child link's origin, so a link frame sits on its joint, not at DH frame i;
- joint i+1 sits in ``link<i>`` at ``X_i = Rz(theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, axis z;
- ``flange`` is fixed to ``link6`` at ``X_6``, i.e. it is DH frame 6 of the table;
- link i's inertial origin is ``X_i`` (mass, centre of mass and inertia as the YAML gives them in frame i).

:func:`build_model_from_urdf` loads a serial arm's URDF (this one, or any other whose joints are revolute:
:func:`parse_serial_arm`) with Pinocchio and adds what the URDF does not carry, as
:func:`puma_sim.robot.build_pinocchio_model` does: gravity, the payload point mass at the flange and the
armature ``G^2 Jm``. :func:`robot_from_urdf` makes the simulator's :class:`~puma_sim.robot.RobotDescription`
of such an arm (joint names and limits from the URDF).
"""
from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from puma_sim.robot import (
    FLANGE_FRAME_NAME,
    PACKAGE,
    DHRow,
    RobotDescription,
    RobotModelError,
    dh_transform,
    load_robot,
)
from puma_sim.errors import UrdfError

URDF_FILE = "urdf/puma560.urdf"
BASE_LINK = "base_link"
_EPS_M = 1e-9


def link_name(index: int) -> str:
    """Name of the link moved by joint ``index`` (1-based): ``link<index>``."""
    return f"link{index}"


def default_urdf_file() -> Path:
    """Return the installed ``share/puma_sim/urdf/puma560.urdf``, else the source-tree copy."""
    try:
        from gpc_msgs_py.executables import share_file

        return share_file(PACKAGE, URDF_FILE)
    except (FileNotFoundError, ImportError):
        return Path(__file__).resolve().parents[1] / URDF_FILE


def _num(x: float) -> str:
    x = float(x)
    if abs(x) < 1e-15:  # rounding residue of cos(pi/2) terms, not data
        return "0"
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _vec(values: Sequence[float]) -> str:
    return " ".join(_num(v) for v in values)


def _rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (URDF: ``R = Rz(yaw) Ry(pitch) Rx(roll)``) of a rotation matrix."""
    r = np.asarray(rotation, dtype=float)
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if abs(math.cos(pitch)) < 1e-12:  # gimbal lock: put everything in roll
        return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _dh_origin(row: DHRow) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``xyz`` and ``rpy`` of ``X_i`` (the DH transform at theta = 0)."""
    t = dh_transform(row, 0.0)
    xyz = (float(t[0, 3]), float(t[1, 3]), float(t[2, 3]))
    if row.theta_offset_rad == 0.0:
        return xyz, (row.alpha_rad, 0.0, 0.0)  # X_i's rotation is exactly Rx(alpha_i)
    return xyz, _rpy(t[:3, :3])


def _origin(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> str:
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>'


def _size(x: float) -> str:
    return _num(round(x, 4))


def _cylinder_visuals(row: DHRow, radius: float, housing: float, material: str) -> list[str]:
    """Cylinders of one link in its joint frame: the joint housing, then along d_i (z), then along a_i (x)."""
    shapes = [(f'<cylinder radius="{_size(radius * 1.15)}" length="{_size(housing)}"/>', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))]
    if abs(row.d_m) > _EPS_M:
        shapes.append((f'<cylinder radius="{_size(radius)}" length="{_num(abs(row.d_m))}"/>', (0.0, 0.0, row.d_m / 2.0), (0.0, 0.0, 0.0)))
    if abs(row.a_m) > _EPS_M:
        c, s = math.cos(row.theta_offset_rad), math.sin(row.theta_offset_rad)
        size = f"{_num(abs(row.a_m))} {_size(1.6 * radius)} {_size(1.6 * radius)}"
        shapes.append((f'<box size="{size}"/>', (c * row.a_m / 2.0, s * row.a_m / 2.0, row.d_m), (0.0, 0.0, row.theta_offset_rad)))
    out = []
    for geometry, xyz, rpy in shapes:
        body = f"{_origin(xyz, rpy)}<geometry>{geometry}</geometry>"
        out.append(f"    <visual>{body}<material name=\"{material}\"/></visual>")
        out.append(f"    <collision>{body}</collision>")
    return out


def generate_urdf(robot: RobotDescription) -> str:
    """Return the URDF text of the bare arm ``robot`` (deterministic: same input, same bytes).

    Links ``base_link``, ``link1`` … ``link<n>`` and ``flange``; revolute joints named as
    ``robot.joint_names`` with position, velocity and effort limits; inertials equal to the YAML's
    (``robot.links``); cylinders and boxes sized from the DH lengths as visual and collision
    geometry. The payload and the drive-train terms are left out: the simulator adds them.
    """
    reach = sum(abs(r.a_m) + abs(r.d_m) for r in robot.dh) or 1.0
    base_r = 0.06 * reach
    lines = [
        '<?xml version="1.0"?>',
        f"<!-- {robot.name}: generated by puma_urdf from the robot YAML (puma_sim/config); do not edit by hand. -->",
        "<!-- Bare arm: no payload, no drive-train terms. Frames and units per REP-103. -->",
        f'<robot name="{robot.name}">',
        '  <material name="pedestal"><color rgba="0.30 0.30 0.32 1"/></material>',
        '  <material name="arm"><color rgba="0.85 0.85 0.80 1"/></material>',
        '  <material name="wrist"><color rgba="0.20 0.35 0.60 1"/></material>',
        '  <material name="flange"><color rgba="0.80 0.40 0.10 1"/></material>',
        f'  <link name="{BASE_LINK}">',
    ]
    pedestal = abs(robot.dh[1].a_m) if robot.nq > 1 and abs(robot.dh[1].a_m) > _EPS_M else 0.5 * reach
    body = f'{_origin((0.0, 0.0, -pedestal / 2.0))}<geometry><cylinder radius="{_size(base_r)}" length="{_num(pedestal)}"/></geometry>'
    lines += [f'    <visual>{body}<material name="pedestal"/></visual>', f"    <collision>{body}</collision>", "  </link>"]
    parent = BASE_LINK
    parent_xyz, parent_rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for i, (joint, row, link) in enumerate(zip(robot.joint_names, robot.dh, robot.links), start=1):
        wrist = i > (robot.nq + 1) // 2
        radius = base_r * (0.5 if wrist else 0.8)
        xyz, rpy = _dh_origin(row)
        # The inertial frame is X_i itself moved to the centre of mass, so the tensor keeps frame-i axes.
        com = dh_transform(row, 0.0)[:3, :3] @ np.asarray(link.com_m) + np.asarray(xyz)
        inertia = link.inertia_kgm2
        lines += [
            f'  <joint name="{joint}" type="revolute">',
            f'    <parent link="{parent}"/><child link="{link_name(i)}"/>',
            f"    {_origin(parent_xyz, parent_rpy)}",
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_num(robot.q_min_rad[i - 1])}" upper="{_num(robot.q_max_rad[i - 1])}" '
            f'effort="{_num(robot.tau_max_nm[i - 1])}" velocity="{_num(robot.qd_max_rad_s[i - 1])}"/>',
            "  </joint>",
            f'  <link name="{link_name(i)}">',
            "    <inertial>",
            f"      {_origin(com, rpy)}",
            f'      <mass value="{_num(link.mass_kg)}"/>',
            f'      <inertia ixx="{_num(inertia[0, 0])}" ixy="{_num(inertia[0, 1])}" ixz="{_num(inertia[0, 2])}" '
            f'iyy="{_num(inertia[1, 1])}" iyz="{_num(inertia[1, 2])}" izz="{_num(inertia[2, 2])}"/>',
            "    </inertial>",
            *_cylinder_visuals(row, radius, 2.4 * radius, "wrist" if wrist else "arm"),
            "  </link>",
        ]
        parent, parent_xyz, parent_rpy = link_name(i), xyz, rpy
    flange_r = 0.5 * base_r
    body = f'{_origin((0.0, 0.0, -0.005))}<geometry><cylinder radius="{_size(flange_r)}" length="0.01"/></geometry>'
    lines += [
        f'  <joint name="{FLANGE_FRAME_NAME}_joint" type="fixed">',
        f'    <parent link="{parent}"/><child link="{FLANGE_FRAME_NAME}"/>',
        f"    {_origin(parent_xyz, parent_rpy)}",
        "  </joint>",
        f'  <link name="{FLANGE_FRAME_NAME}">',
        f'    <visual>{body}<material name="flange"/></visual>',
        "  </link>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def read_urdf(source: str | Path | None = None) -> str:
    """URDF text from ``source``: text starting with ``<``, a file path, or ``None``/``''`` for the default file."""
    if source is None or str(source).strip() == "":
        path = default_urdf_file()
    elif isinstance(source, str) and source.lstrip().startswith("<"):
        return source
    else:
        path = Path(source)
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UrdfError(f"robot description file {str(path)!r} cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UrdfError(f"robot description file {str(path)!r} is not UTF-8 text") from None


@dataclass(frozen=True)
class SerialArm:
    """The serial chain of a URDF: its revolute joints in chain order with their limits, and its end links."""

    name: str
    root: str
    tip: str
    joint_names: tuple[str, ...]
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    qd_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray


def _limit(joint: ET.Element, key: str) -> float:
    name = joint.get("name")
    el = joint.find("limit")
    text = None if el is None else el.get(key)
    if text is None:
        raise UrdfError(f"joint {name!r} has no <limit {key}=...>; a revolute joint needs lower, upper, velocity and effort")
    try:
        value = float(text)
    except ValueError:
        raise UrdfError(f"joint {name!r} <limit {key}={text!r}> is not a number") from None
    if not math.isfinite(value):
        raise UrdfError(f"joint {name!r} <limit {key}={text!r}> must be finite")
    return value


def _numbers(el: ET.Element | None, key: str, n: int, where: str, default: str | None = None) -> list[float]:
    text = default if el is None else el.get(key, default)
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        values = []
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UrdfError(f"{where} {key}={text!r} must be {n} finite number{'s' if n > 1 else ''}")
    return values


def _check_inertials(root: ET.Element) -> None:
    """Check every ``<inertial>`` (Pinocchio's URDF reader only warns on a bad one and loads the link without it)."""
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        where = f"link {link.get('name')!r} inertial"
        origin = inertial.find("origin")
        _numbers(origin, "xyz", 3, f"{where} origin", "0 0 0")
        _numbers(origin, "rpy", 3, f"{where} origin", "0 0 0")
        mass_el = inertial.find("mass")
        if mass_el is None:
            raise UrdfError(f"{where} has no <mass>")
        (mass,) = _numbers(mass_el, "value", 1, f"{where} mass")
        if mass < 0.0:
            raise UrdfError(f"{where} mass value={mass:g} must be >= 0")
        inertia_el = inertial.find("inertia")
        if inertia_el is None:
            raise UrdfError(f"{where} has no <inertia>")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            _numbers(inertia_el, key, 1, f"{where} inertia")


def parse_serial_arm(urdf: str) -> SerialArm:
    """Read the chain of revolute joints of URDF text and check it is a serial arm.

    The joints are the ``<joint>`` children of ``<robot>`` (joints inside ``<transmission>`` are not);
    only ``revolute`` and ``fixed`` ones are accepted. Each revolute joint must lie below the previous
    one (a serial chain; fixed branches such as sensor frames are allowed) and carry ``<limit lower
    upper velocity effort>`` with ``lower < upper`` and positive velocity and effort, and every link's
    ``<inertial>`` must hold finite numbers and a mass >= 0. The tip is the
    link named ``flange`` if there is one, else the child of the last revolute joint followed down
    while it has exactly one fixed child (e.g. ``wrist_3_link`` → ``tool0``).

    Raises
    ------
    UrdfError
        The text is not XML or not a ``<robot>``, a joint of another type, a tree that is not a single
        serial chain, no revolute joint, a missing or bad limit or inertial; the message names the
        joint or link.
    """
    from puma_sim.kinematic_tree import KinematicTree, KinematicTreeError

    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise UrdfError(f"robot description is not XML: {exc}") from None
    if root.tag != "robot":
        raise UrdfError(f"robot description's root element is <{root.tag}>, expected <robot>")
    _check_inertials(root)
    elements = {}
    for joint in root.findall("joint"):
        if joint.get("type") not in ("revolute", "fixed"):
            raise UrdfError(f"joint {joint.get('name')!r} is {joint.get('type')}; only revolute (and fixed) joints are supported")
        elements[joint.get("name")] = joint
    try:
        tree = KinematicTree.from_urdf(urdf)
    except KinematicTreeError as exc:
        raise UrdfError(str(exc)) from None
    parent_joint = {j.child: j for j in tree.joints}
    revolute = [j for j in tree.joints if j.type == "revolute"]
    if not revolute:
        raise UrdfError("robot description has no revolute joint")
    for prev, joint in zip(revolute, revolute[1:]):
        link = joint.parent
        while link in parent_joint and parent_joint[link].name != prev.name:
            link = parent_joint[link].parent
        if link not in parent_joint:
            raise UrdfError(f"joints {prev.name!r} and {joint.name!r} are on different branches: the revolute joints are not a serial chain")
    links = {e.get("name") for e in root.findall("link")}
    if FLANGE_FRAME_NAME in links:
        tip = FLANGE_FRAME_NAME
    else:
        tip = revolute[-1].child
        while len(below := [j for j in tree.joints if j.parent == tip]) == 1 and below[0].type == "fixed":
            tip = below[0].child
    names = tuple(j.name for j in revolute)
    lim = {key: np.array([_limit(elements[n], key) for n in names]) for key in ("lower", "upper", "velocity", "effort")}
    for i, n in enumerate(names):
        if not lim["lower"][i] < lim["upper"][i]:
            raise UrdfError(f"joint {n!r} <limit lower={lim['lower'][i]:g}> must be < upper={lim['upper'][i]:g}")
        for key in ("velocity", "effort"):
            if not lim[key][i] > 0.0:
                raise UrdfError(f"joint {n!r} <limit {key}={lim[key][i]:g}> must be > 0")
    return SerialArm(name=root.get("name") or "robot", root=tree.root, tip=tip, joint_names=names,
                     q_min_rad=lim["lower"], q_max_rad=lim["upper"], qd_max_rad_s=lim["velocity"], tau_max_nm=lim["effort"])


def build_model_from_urdf(
    urdf: str,
    *,
    gravity_m_s2: float,
    payload_mass_kg: float = 0.0,
    payload_com_m: Sequence[float] = (0.0, 0.0, 0.0),
    armature_kgm2: Sequence[float] | None = None,
    flange_frame: str | None = None,
) -> "pin.Model":  # noqa: F821
    """Build a Pinocchio model from URDF text, adding what a bare-arm URDF does not carry.

    Parameters
    ----------
    urdf : str
        URDF text of a serial arm (a fixed base; revolute and fixed joints; :func:`parse_serial_arm`).
    gravity_m_s2 : float
        |g|, along -z of the root link.
    payload_mass_kg, payload_com_m
        A point mass at ``payload_com_m`` in the ``flange_frame`` (added to the flange's parent joint).
    armature_kgm2 : sequence of float, optional
        The joint-side armature ``G^2 Jm`` per joint (``model.armature``); zeros if omitted.
    flange_frame : str, optional
        The link that carries the payload. Default: the arm's tip (:func:`parse_serial_arm`); if it is
        not named ``flange``, a frame ``flange`` is added at it, so ``/flange_pose`` is the tip's pose.

    Raises
    ------
    UrdfError
        The text is not a serial arm of revolute joints, Pinocchio cannot load it, the armature has the
        wrong length, or ``flange_frame`` is not a link of the description.
    """
    import pinocchio as pin

    arm = parse_serial_arm(urdf)
    try:
        model = pin.buildModelFromXML(urdf)
    except (RuntimeError, ValueError) as exc:
        raise UrdfError(f"robot description is not a loadable URDF: {' '.join(str(exc).split())}") from None
    if tuple(model.names)[1:] != arm.joint_names or model.nq != model.nv:
        raise UrdfError(f"robot description loads as joints {list(model.names)[1:]}, expected the chain {list(arm.joint_names)}")
    frame_name = arm.tip if flange_frame is None else flange_frame
    if not model.existFrame(frame_name):
        raise UrdfError(f"robot description has no link {frame_name!r}")
    frame = model.frames[model.getFrameId(frame_name)]
    if not model.existFrame(FLANGE_FRAME_NAME):
        model.addFrame(pin.Frame(FLANGE_FRAME_NAME, frame.parentJoint, model.getFrameId(frame_name), frame.placement,
                                 pin.FrameType.OP_FRAME))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -float(gravity_m_s2), 0.0, 0.0, 0.0]))
    if payload_mass_kg > 0.0:
        point = pin.Inertia(float(payload_mass_kg), np.asarray(payload_com_m, dtype=float), np.zeros((3, 3)))
        model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + frame.placement.act(point)
    armature = np.zeros(model.nv) if armature_kgm2 is None else np.asarray(armature_kgm2, dtype=float)
    if armature.shape != (model.nv,):
        raise UrdfError(f"armature has {armature.size} values, expected {model.nv} (one per joint)")
    model.armature = armature.copy()
    return model


def build_model_for_robot(robot: RobotDescription, urdf: str, *, armature: bool = True) -> "pin.Model":  # noqa: F821
    """The URDF model with ``robot``'s gravity, payload and (optionally) armature, as the simulator builds it."""
    return build_model_from_urdf(
        urdf, gravity_m_s2=robot.gravity_m_s2, payload_mass_kg=robot.payload_mass_kg,
        payload_com_m=robot.payload_com_m, armature_kgm2=robot.armature_kgm2 if armature else None,
    )


def default_gravity_m_s2() -> float:
    """|g| of the default robot YAML (``puma560.yaml``: 9.8062 m/s^2), for a URDF given without one."""
    return load_robot().gravity_m_s2


def robot_from_urdf(
    urdf: str,
    *,
    gravity_m_s2: float | None = None,
    payload_mass_kg: float = 0.0,
    payload_com_m: Sequence[float] = (0.0, 0.0, 0.0),
) -> RobotDescription:
    """The :class:`RobotDescription` of a URDF serial arm, with what a URDF does not carry given here.

    Joint names and position, velocity and effort limits come from the URDF's revolute joints; the
    inertials and kinematics stay in the URDF (``robot.urdf``; ``dh`` and ``links`` are empty), which
    :class:`puma_sim.dynamics.ArmDynamics` loads with :func:`build_model_for_robot`. The URDF's
    ``<dynamics>`` elements are not read.

    Parameters
    ----------
    gravity_m_s2 : float, optional
        |g| along -z of the root link; default :func:`default_gravity_m_s2`.
    payload_mass_kg, payload_com_m
        The point mass at the tip (:func:`parse_serial_arm`), in the tip's frame.

    The arm has no drive train (armature and friction zero): :func:`dataclasses.replace` adds one
    (:func:`puma_sim.setup_from_parameters.robot_from_parameters` takes it from ``model_file``).

    Raises
    ------
    UrdfError
        As :func:`build_model_from_urdf`.
    """
    arm = parse_serial_arm(urdf)
    zeros = np.zeros(len(arm.joint_names))
    robot = RobotDescription(
        name=arm.name, joint_names=arm.joint_names, dh=(), links=(),
        gravity_m_s2=default_gravity_m_s2() if gravity_m_s2 is None else float(gravity_m_s2),
        payload_mass_kg=float(payload_mass_kg), payload_com_m=np.asarray(payload_com_m, dtype=float),
        q_min_rad=arm.q_min_rad, q_max_rad=arm.q_max_rad, qd_max_rad_s=arm.qd_max_rad_s, tau_max_nm=arm.tau_max_nm,
        armature_kgm2=zeros, viscous_nm_s_rad=zeros.copy(), coulomb_pos_nm=zeros.copy(), coulomb_neg_nm=zeros.copy(),
        urdf=urdf,
    )
    build_model_for_robot(robot, urdf)  # Pinocchio's own checks, now rather than when the simulator starts
    return robot


def description_urdf(robot: RobotDescription) -> str:
    """The URDF of ``robot``: the text it was read from, else the one generated from its DH table."""
    return robot.urdf or generate_urdf(robot)


def main(argv: Sequence[str] | None = None) -> int:
    """``puma_urdf``: write (or ``--check``) the URDF generated from a robot YAML."""
    parser = argparse.ArgumentParser(prog="puma_urdf", description="Generate the URDF of the arm from its robot YAML.")
    parser.add_argument("--robot", default="", help="robot YAML (default: the installed puma560.yaml)")
    parser.add_argument("-o", "--output", default="-", help="URDF file to write, '-' for stdout (default)")
    parser.add_argument("--check", action="store_true", help="exit 1 if --output differs from the generated text")
    args = parser.parse_args(argv)
    try:
        text = generate_urdf(load_robot(args.robot or None))
    except RobotModelError as exc:
        print(f"puma_urdf: {exc}", file=sys.stderr)
        return 2
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    out = Path(args.output)
    if args.check:
        same = out.is_file() and out.read_text(encoding="utf-8") == text
        if not same:
            print(f"puma_urdf: {out} is not what {args.robot or 'puma560.yaml'} generates; regenerate it", file=sys.stderr)
        return 0 if same else 1
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
