"""The transforms robot_state_publisher broadcasts, computed from URDF text and joint positions.

No rclpy, no Pinocchio: the URDF's joints are read with ``xml.etree`` and each joint's transform,
parent link to child link, is ``origin * rotation(axis, q)`` (URDF joint semantics: the axis is in the
joint frame and passes through the child link's origin, so the translation is the origin's alone and
the rotation is the quaternion product ``q_origin * q_axis(q)``). Fixed joints have ``q_axis = 1``.
Quaternions are ``(x, y, z, w)`` as in geometry_msgs.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from puma_sim.errors import KinematicTreeError

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "fixed")


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``(x, y, z, w)`` of ``Rz(yaw) Ry(pitch) Rx(roll)``, URDF's ``rpy``."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of two ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quaternion_to_matrix(q: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of a unit ``(x, y, z, w)`` quaternion."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class TreeJoint:
    """One URDF joint: its type, links, origin (translation, quaternion) and unit axis."""

    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    quaternion: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class Transform:
    """Parent-to-child transform of one joint at given positions (geometry_msgs/TransformStamped's content)."""

    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix."""
        t = np.eye(4)
        t[:3, :3] = quaternion_to_matrix(self.rotation)
        t[:3, 3] = self.translation
        return t


def _floats(text: str | None, n: int, default: Sequence[float], where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise KinematicTreeError(f"{where}={text!r} must be {n} numbers") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise KinematicTreeError(f"{where}={text!r} must be {n} finite numbers")
    return np.array(values)


class KinematicTree:
    """The joints of a URDF, in tree order (parents before children), and their transforms."""

    def __init__(self, joints: Sequence[TreeJoint], root: str) -> None:
        self.joints = tuple(joints)
        self.root = root
        self.movable = tuple(j.name for j in self.joints if j.type != "fixed")
        self._index = {name: i for i, name in enumerate(self.movable)}
        # Plain floats: numpy scalar arithmetic costs about ten times more per operation.
        self._plain = tuple(
            (tuple(map(float, j.xyz)), tuple(map(float, j.quaternion)), tuple(map(float, j.axis)),
             -1 if j.type == "fixed" else self._index[j.name])
            for j in self.joints)

    @classmethod
    def from_urdf(cls, urdf: str) -> "KinematicTree":
        """Parse URDF text; raise :class:`KinematicTreeError` if it is not a single tree of supported joints."""
        try:
            root_el = ET.fromstring(urdf)
        except ET.ParseError as exc:
            raise KinematicTreeError(f"robot description is not XML: {exc}") from None
        if root_el.tag != "robot":
            raise KinematicTreeError(f"robot description's root element is <{root_el.tag}>, expected <robot>")
        links = [e.get("name") for e in root_el.findall("link")]
        joints: list[TreeJoint] = []
        for el in root_el.findall("joint"):
            name, jtype = el.get("name") or "", el.get("type") or ""
            if jtype not in SUPPORTED_JOINT_TYPES:
                raise KinematicTreeError(f"joint {name!r} is of type {jtype!r}; supported: {', '.join(SUPPORTED_JOINT_TYPES)}")
            parent, child = el.find("parent"), el.find("child")
            if parent is None or child is None:
                raise KinematicTreeError(f"joint {name!r} needs <parent> and <child>")
            origin = el.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), 3, (0, 0, 0), f"joint {name!r} origin xyz")
            rpy = _floats(None if origin is None else origin.get("rpy"), 3, (0, 0, 0), f"joint {name!r} origin rpy")
            axis_el = el.find("axis")
            axis = _floats(None if axis_el is None else axis_el.get("xyz"), 3, (1, 0, 0), f"joint {name!r} axis")
            norm = float(np.linalg.norm(axis))
            if jtype != "fixed" and norm == 0.0:
                raise KinematicTreeError(f"joint {name!r} has a zero axis")
            joints.append(TreeJoint(name, jtype, parent.get("link") or "", child.get("link") or "", xyz,
                                    quaternion_from_rpy(*rpy), axis / (norm or 1.0)))
        children = [j.child for j in joints]
        roots = [link for link in links if link not in children]
        if len(roots) != 1 or len(set(children)) != len(children):
            raise KinematicTreeError(f"robot description is not a single tree (root links: {roots})")
        by_parent: dict[str, list[TreeJoint]] = {}
        for j in joints:
            by_parent.setdefault(j.parent, []).append(j)
        ordered: list[TreeJoint] = []
        stack = [roots[0]]
        while stack:
            link = stack.pop()
            for j in reversed(by_parent.get(link, [])):
                ordered.append(j)
                stack.append(j.child)
        if len(ordered) != len(joints):
            raise KinematicTreeError("robot description has joints that are not connected to the root link")
        return cls(ordered, roots[0])

    def positions_from_names(self, names: Sequence[str], positions: Sequence[float]) -> np.ndarray | None:
        """Positions of :attr:`movable` taken from a JointState's ``name``/``position``; ``None`` if one is missing."""
        q = np.empty(len(self.movable))
        found = 0
        for name, value in zip(names, positions):
            i = self._index.get(name)
            if i is not None:
                q[i] = value
                found += 1
        return q if found == len(self.movable) and np.all(np.isfinite(q)) else None

    def transforms(self, q: Sequence[float] | Mapping[str, float]) -> list[Transform]:
        """Parent-to-child transform of every joint (tree order) at positions ``q`` (ordered as :attr:`movable`)."""
        return [Transform(j.parent, j.child, j.xyz, np.array(v[3:])) for j, v in zip(self.joints, self.transform_values(q))]

    def transform_values(self, q: Sequence[float] | Mapping[str, float]) -> list[list[float]]:
        """:meth:`transforms` as ``[x, y, z, qx, qy, qz, qw]`` floats per joint (what ``/tf`` carries).

        A revolute or continuous joint at angle ``q`` turns its origin's quaternion by the axis-angle
        quaternion ``(axis sin(q/2), cos(q/2))`` (Hamilton product, as :func:`quaternion_multiply`).
        """
        values = [q[name] for name in self.movable] if isinstance(q, Mapping) else list(q)
        if len(values) != len(self.movable):
            raise KinematicTreeError(f"got {len(values)} joint positions, expected {len(self.movable)} ({', '.join(self.movable)})")
        out = []
        for (x, y, z), (ax, ay, az, aw), (ux, uy, uz), index in self._plain:
            if index < 0:
                out.append([x, y, z, ax, ay, az, aw])
                continue
            half = 0.5 * float(values[index])
            s = math.sin(half)
            bx, by, bz, bw = ux * s, uy * s, uz * s, math.cos(half)
            out.append([x, y, z,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw,
                        aw * bw - ax * bx - ay * by - az * bz])
        return out

    def link_poses(self, q: Sequence[float] | Mapping[str, float]) -> dict[str, np.ndarray]:
        """4x4 pose of every link in the root link's frame (the composition of :meth:`transforms`)."""
        poses = {self.root: np.eye(4)}
        for t in self.transforms(q):
            poses[t.child] = poses[t.parent] @ t.matrix()
        return poses
