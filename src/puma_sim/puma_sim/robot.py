"""Robot description: load and validate the arm's YAML, and build a Pinocchio model from a DH table.

No rclpy. The YAML layout (``robot.dh``, ``robot.links``, ``robot.limits``, ``robot.drive``) is documented
in ``config/puma560.yaml``; :func:`load_robot` checks every key and names the key and value on error.

The model follows the standard (distal) DH convention of the seed paper's Table I: the transform from
frame i-1 to frame i is ``Rz(theta_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, and joint i turns
about ``z_(i-1)``. Link i's inertial data are given in frame i.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import yaml
from puma_sim.errors import RobotModelError

if TYPE_CHECKING:
    import pinocchio as pin

PACKAGE = "puma_sim"
ROBOT_FILE = "config/puma560.yaml"
FLANGE_FRAME_NAME = "flange"
_MAX_PAYLOAD_KG = 1000.0


@dataclass(frozen=True)
class DHRow:
    """One standard-DH row: ``Rz(theta + theta_offset_rad) Tz(d_m) Tx(a_m) Rx(alpha_rad)``."""

    alpha_rad: float
    a_m: float
    d_m: float
    theta_offset_rad: float = 0.0


@dataclass(frozen=True)
class LinkInertial:
    """Mass, centre of mass (in frame i) and 3x3 inertia about the COM (frame-i axes) of one link."""

    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray


@dataclass(frozen=True)
class RobotDescription:
    """Everything the simulator and the controllers need to know about the arm (SI units, radians)."""

    name: str
    joint_names: tuple[str, ...]
    dh: tuple[DHRow, ...]
    links: tuple[LinkInertial, ...]
    gravity_m_s2: float
    payload_mass_kg: float
    payload_com_m: np.ndarray
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    qd_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray
    armature_kgm2: np.ndarray
    viscous_nm_s_rad: np.ndarray
    coulomb_pos_nm: np.ndarray
    coulomb_neg_nm: np.ndarray
    urdf: str = ""
    """The URDF text the arm was read from (:func:`puma_sim.urdf.robot_from_urdf`); ``""`` for a DH-table
    arm, whose ``dh`` and ``links`` then define it (they are empty for a URDF arm)."""

    @property
    def nq(self) -> int:
        """Number of joints."""
        return len(self.joint_names)


def default_robot_file() -> Path:
    """Return the installed ``share/puma_sim/config/puma560.yaml``, else the source-tree copy."""
    try:
        from gpc_msgs_py.executables import share_file

        return share_file(PACKAGE, ROBOT_FILE)
    except (FileNotFoundError, ImportError):
        return Path(__file__).resolve().parents[1] / ROBOT_FILE


def _get(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, dict):
        raise RobotModelError(f"{where} must be a mapping, got {type(mapping).__name__}")
    if key not in mapping:
        raise RobotModelError(f"{where}.{key} is missing")
    return mapping[key]


def _float(value: Any, where: str, *, min_value: float | None = None, max_value: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RobotModelError(f"{where}={value!r} must be a number")
    x = float(value)
    if not math.isfinite(x):
        raise RobotModelError(f"{where}={value!r} must be finite")
    if min_value is not None and x < min_value:
        raise RobotModelError(f"{where}={value!r} must be >= {min_value:g}")
    if max_value is not None and x > max_value:
        raise RobotModelError(f"{where}={value!r} must be <= {max_value:g}")
    return x


def _vector(value: Any, n: int, where: str, *, min_value: float | None = None, max_value: float | None = None) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise RobotModelError(f"{where}={value!r} must be a list of {n} numbers")
    if len(value) != n:
        raise RobotModelError(f"{where} has {len(value)} values, expected {n}")
    return np.array([_float(v, f"{where}[{i}]", min_value=min_value, max_value=max_value) for i, v in enumerate(value)])


def _inertia_matrix(values: np.ndarray, where: str) -> np.ndarray:
    ixx, iyy, izz, ixy, ixz, iyz = values
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    # No triangle-inequality check: link 1 carries only its inertia about the joint axis (not a rigid body).
    eig = np.linalg.eigvalsh(inertia)
    tol = 1e-12 * max(1.0, float(np.max(np.abs(eig))))
    if eig[0] < -tol:
        raise RobotModelError(f"{where}={values.tolist()} is not positive semi-definite (eigenvalue {eig[0]:.3g})")
    return inertia


def parse_robot(data: Any, *, payload_mass_kg: float | None = None) -> RobotDescription:
    """Validate the parsed YAML mapping (top key ``robot``) and return a :class:`RobotDescription`.

    Raises
    ------
    RobotModelError
        A missing key, a wrong length, a non-finite or out-of-range value; the message names the key
        path (e.g. ``robot.links[2].mass_kg``) and the value.
    """
    r = _get(data, "robot", "<file>")
    name = _get(r, "name", "robot")
    if not isinstance(name, str) or not name:
        raise RobotModelError(f"robot.name={name!r} must be a non-empty string")
    joints = _get(r, "joints", "robot")
    if not isinstance(joints, list) or not joints or not all(isinstance(j, str) and j for j in joints):
        raise RobotModelError(f"robot.joints={joints!r} must be a non-empty list of names")
    if len(set(joints)) != len(joints):
        raise RobotModelError(f"robot.joints={joints!r} has duplicates")
    n = len(joints)
    conv = r.get("dh_convention", "standard")
    if conv != "standard":
        raise RobotModelError(f"robot.dh_convention={conv!r} must be 'standard'")

    dh_list = _get(r, "dh", "robot")
    if not isinstance(dh_list, list) or len(dh_list) != n:
        raise RobotModelError(f"robot.dh has {len(dh_list) if isinstance(dh_list, list) else dh_list!r} entries, expected {n} (one per joint)")
    dh = tuple(
        DHRow(
            alpha_rad=_float(_get(row, "alpha_rad", f"robot.dh[{i}]"), f"robot.dh[{i}].alpha_rad"),
            a_m=_float(_get(row, "a_m", f"robot.dh[{i}]"), f"robot.dh[{i}].a_m"),
            d_m=_float(_get(row, "d_m", f"robot.dh[{i}]"), f"robot.dh[{i}].d_m"),
            theta_offset_rad=_float(row.get("theta_offset_rad", 0.0), f"robot.dh[{i}].theta_offset_rad"),
        )
        for i, row in enumerate(dh_list)
    )

    link_list = _get(r, "links", "robot")
    if not isinstance(link_list, list) or len(link_list) != n:
        raise RobotModelError(f"robot.links has {len(link_list) if isinstance(link_list, list) else link_list!r} entries, expected {n} (one per joint)")
    links = []
    for i, row in enumerate(link_list):
        w = f"robot.links[{i}]"
        mass = _float(_get(row, "mass_kg", w), f"{w}.mass_kg", min_value=0.0)
        com = _vector(_get(row, "com_m", w), 3, f"{w}.com_m")
        inertia = _inertia_matrix(_vector(_get(row, "inertia_kgm2", w), 6, f"{w}.inertia_kgm2"), f"{w}.inertia_kgm2")
        links.append(LinkInertial(mass_kg=mass, com_m=com, inertia_kgm2=inertia))

    gravity = _float(_get(r, "gravity_m_s2", "robot"), "robot.gravity_m_s2", min_value=0.0)
    payload = _get(r, "payload", "robot")
    p_mass = _float(_get(payload, "mass_kg", "robot.payload"), "robot.payload.mass_kg", min_value=0.0, max_value=_MAX_PAYLOAD_KG)
    if payload_mass_kg is not None:
        p_mass = _float(payload_mass_kg, "payload_mass_kg", min_value=0.0, max_value=_MAX_PAYLOAD_KG)
    p_com = _vector(_get(payload, "com_m", "robot.payload"), 3, "robot.payload.com_m")

    lim = _get(r, "limits", "robot")
    q_min = _vector(_get(lim, "position_min_rad", "robot.limits"), n, "robot.limits.position_min_rad")
    q_max = _vector(_get(lim, "position_max_rad", "robot.limits"), n, "robot.limits.position_max_rad")
    bad = np.flatnonzero(q_min >= q_max)
    if bad.size:
        i = int(bad[0])
        raise RobotModelError(f"robot.limits.position_min_rad[{i}]={q_min[i]:g} must be < position_max_rad[{i}]={q_max[i]:g}")
    qd_max = _vector(_get(lim, "velocity_max_rad_s", "robot.limits"), n, "robot.limits.velocity_max_rad_s")
    tau_max = _vector(_get(lim, "effort_max_nm", "robot.limits"), n, "robot.limits.effort_max_nm")
    for key, arr in (("velocity_max_rad_s", qd_max), ("effort_max_nm", tau_max)):
        bad = np.flatnonzero(arr <= 0.0)
        if bad.size:
            i = int(bad[0])
            raise RobotModelError(f"robot.limits.{key}[{i}]={arr[i]:g} must be > 0")

    drive = r.get("drive") or {}
    zeros = [0.0] * n
    armature = _vector(drive.get("armature_kgm2", zeros), n, "robot.drive.armature_kgm2", min_value=0.0)
    viscous = _vector(drive.get("viscous_nm_s_rad", zeros), n, "robot.drive.viscous_nm_s_rad", min_value=0.0)
    c_pos = _vector(drive.get("coulomb_pos_nm", zeros), n, "robot.drive.coulomb_pos_nm", min_value=0.0)
    c_neg = _vector(drive.get("coulomb_neg_nm", zeros), n, "robot.drive.coulomb_neg_nm", max_value=0.0)

    return RobotDescription(
        name=name, joint_names=tuple(joints), dh=dh, links=tuple(links), gravity_m_s2=gravity,
        payload_mass_kg=p_mass, payload_com_m=p_com, q_min_rad=q_min, q_max_rad=q_max, qd_max_rad_s=qd_max,
        tau_max_nm=tau_max, armature_kgm2=armature, viscous_nm_s_rad=viscous, coulomb_pos_nm=c_pos,
        coulomb_neg_nm=c_neg,
    )


def load_robot(path: str | Path | None = None, *, payload_mass_kg: float | None = None) -> RobotDescription:
    """Load and validate a robot YAML file (default: :func:`default_robot_file`), or a ``.urdf`` file.

    Parameters
    ----------
    path : str or Path, optional
        The YAML file; ``None`` or ``''`` means the package default. A path ending in ``.urdf`` is read
        by :func:`puma_sim.urdf.robot_from_urdf`: joints and limits from the URDF, the default YAML's
        gravity, no drive train, no payload unless ``payload_mass_kg`` is given.
    payload_mass_kg : float, optional
        Overrides ``robot.payload.mass_kg``.

    Raises
    ------
    RobotModelError
        Unreadable or invalid file; the message names the key and value.
    """
    p = default_robot_file() if path is None or str(path) == "" else Path(path)
    if p.suffix.lower() == ".urdf":
        from puma_sim.urdf import read_urdf, robot_from_urdf

        return robot_from_urdf(read_urdf(p), payload_mass_kg=payload_mass_kg or 0.0)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RobotModelError(f"robot file {str(p)!r} cannot be read: {exc.strerror}") from None
    try:
        data = _parse_yaml(text)
    except yaml.YAMLError as exc:
        raise RobotModelError(f"robot file {str(p)!r} is not valid YAML: {exc}") from None
    return parse_robot(data, payload_mass_kg=payload_mass_kg)


@functools.lru_cache(maxsize=8)
def _parse_yaml(text: str) -> Any:
    """``yaml.safe_load(text)`` through libyaml when PyYAML has it; the same text is parsed once.

    The stack reads the robot file many times at start-up (simulator, controllers' limits, planner);
    :func:`parse_robot` does not modify the document, so one parse serves them all.
    """
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def dh_transform(row: DHRow, theta_rad: float) -> np.ndarray:
    """Homogeneous 4x4 ``Rz(theta + offset) Tz(d) Tx(a) Rx(alpha)`` of one standard-DH row."""
    th = theta_rad + row.theta_offset_rad
    ct, st = math.cos(th), math.sin(th)
    ca, sa = math.cos(row.alpha_rad), math.sin(row.alpha_rad)
    return np.array([
        [ct, -st * ca, st * sa, row.a_m * ct],
        [st, ct * ca, -ct * sa, row.a_m * st],
        [0.0, sa, ca, row.d_m],
        [0.0, 0.0, 0.0, 1.0],
    ])


def _se3(t: np.ndarray) -> pin.SE3:
    import pinocchio as pin

    return pin.SE3(np.ascontiguousarray(t[:3, :3]), np.ascontiguousarray(t[:3, 3]))


def build_pinocchio_model(robot: RobotDescription, *, armature: bool = True) -> pin.Model:
    """Build a Pinocchio model of any standard-DH serial arm of revolute joints.

    Joint i is a revolute-z joint placed at frame i-1; link i's frame is ``X_i = dh_transform(row_i, 0)``
    relative to joint i, so link i's inertia (given in frame i) is attached through ``X_i``. The payload is
    a point mass at ``payload_com_m`` in the last frame. A frame named ``flange`` sits at the last frame's
    origin. Gravity is ``-gravity_m_s2`` along base z. ``model.armature`` carries ``G^2 Jm`` if
    ``armature`` is true (``crba``/``aba``/``rnea`` honour it).
    """
    import pinocchio as pin

    model = pin.Model()
    model.name = robot.name
    parent = 0
    placement = pin.SE3.Identity()
    last_x = pin.SE3.Identity()
    for i, (name, row, link) in enumerate(zip(robot.joint_names, robot.dh, robot.links)):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, name)
        x_i = _se3(dh_transform(row, 0.0))
        inertia = pin.Inertia(link.mass_kg, np.asarray(link.com_m, dtype=float), np.asarray(link.inertia_kgm2, dtype=float))
        if i == robot.nq - 1 and robot.payload_mass_kg > 0.0:
            inertia = inertia + pin.Inertia(robot.payload_mass_kg, np.asarray(robot.payload_com_m, dtype=float), np.zeros((3, 3)))
        model.appendBodyToJoint(jid, x_i.act(inertia), pin.SE3.Identity())
        jframe = model.addJointFrame(jid, -1)
        model.addBodyFrame(f"link{i + 1}", jid, x_i, jframe)
        parent, placement, last_x = jid, x_i, x_i
    model.addFrame(pin.Frame(FLANGE_FRAME_NAME, parent, model.getFrameId(f"link{robot.nq}"), last_x, pin.FrameType.OP_FRAME))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -robot.gravity_m_s2, 0.0, 0.0, 0.0]))
    model.armature = np.asarray(robot.armature_kgm2 if armature else np.zeros(robot.nq), dtype=float).copy()
    for j in range(robot.nq):
        model.lowerPositionLimit[j] = robot.q_min_rad[j]
        model.upperPositionLimit[j] = robot.q_max_rad[j]
        model.velocityLimit[j] = robot.qd_max_rad_s[j]
        model.effortLimit[j] = robot.tau_max_nm[j]
    return model


def check_positions(robot: RobotDescription, q_rad: Sequence[float], what: str) -> np.ndarray:
    """Return ``q_rad`` as an array if it has one finite value per joint within the position limits."""
    q = np.asarray(q_rad, dtype=float)
    if q.shape != (robot.nq,):
        raise RobotModelError(f"{what} has {q.size} values, expected {robot.nq}")
    for i, (v, lo, hi) in enumerate(zip(q, robot.q_min_rad, robot.q_max_rad)):
        if not (lo <= v <= hi):
            raise RobotModelError(f"{what}[{i}]={v:g} rad is outside the joint limits [{lo:g}, {hi:g}] of {robot.joint_names[i]}")
    return q
