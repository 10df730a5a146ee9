"""Pictures of the arm drawn from its URDF with matplotlib: the Table II poses and the paper's motion.

``python -m gpc_bringup.robot_pictures --out docs/robot`` writes

- ``puma560_poses.png``: the arm at the initial and desired angles of Table II (from ``paper.yaml``);
- ``puma560_motion.gif``: the closed-loop motion of an offline run of ``paper.yaml`` (N-R mode), with
  the flange's path and the path of the reference, both from the same forward kinematics.

The geometry is the URDF's own ``<visual>`` cylinders and boxes placed by
:class:`puma_sim.kinematic_tree.KinematicTree`, so the picture shows what Foxglove or RViz would show.
"""
from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from puma_sim.kinematic_tree import KinematicTree, quaternion_from_rpy, quaternion_to_matrix
from puma_sim.urdf import read_urdf


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` primitive: its link, pose in the link frame, shape and colour."""

    link: str
    origin: np.ndarray
    shape: str
    size: tuple[float, ...]
    rgba: tuple[float, ...]


def _pose(el: ET.Element | None) -> np.ndarray:
    t = np.eye(4)
    if el is not None:
        xyz = [float(v) for v in (el.get("xyz") or "0 0 0").split()]
        rpy = [float(v) for v in (el.get("rpy") or "0 0 0").split()]
        t[:3, :3] = quaternion_to_matrix(list(quaternion_from_rpy(*rpy)))
        t[:3, 3] = xyz
    return t


def _numbers(el: ET.Element, attr: str) -> tuple[float, ...]:
    text = el.get(attr)
    if text is None:
        raise ValueError(f"URDF <{el.tag}> has no {attr}=...")
    return tuple(float(v) for v in text.split())


def urdf_visuals(urdf: str) -> list[Visual]:
    """The cylinders and boxes of every link's ``<visual>`` elements (meshes and spheres are skipped).

    Raises
    ------
    ValueError
        A cylinder without ``radius`` or ``length``, or a box without ``size``.
    """
    root = ET.fromstring(urdf)
    colours: dict[str | None, tuple[float, ...]] = {}
    for m in root.findall("material"):
        c = m.find("color")
        if c is not None:
            colours[m.get("name")] = tuple(float(v) for v in c.get("rgba", "0.7 0.7 0.7 1").split())
    out = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            geom = vis.find("geometry")
            if geom is None:
                continue
            mat = vis.find("material")
            rgba = colours.get(mat.get("name") if mat is not None else None, (0.7, 0.7, 0.7, 1.0))
            cyl, box = geom.find("cylinder"), geom.find("box")
            if cyl is not None:
                shape, size = "cylinder", (*_numbers(cyl, "radius"), *_numbers(cyl, "length"))
            elif box is not None:
                shape, size = "box", _numbers(box, "size")
            else:
                continue
            out.append(Visual(link.get("name", ""), _pose(vis.find("origin")), shape, size, rgba))
    return out


def _cylinder_mesh(radius: float, length: float, n: int = 18) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2.0 * math.pi, n)
    z = np.array([-0.5 * length, 0.5 * length])
    aa, zz = np.meshgrid(a, z)
    return radius * np.cos(aa), radius * np.sin(aa), zz


def _box_faces(size: Sequence[float]) -> np.ndarray:
    hx, hy, hz = (0.5 * s for s in size)
    c = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    idx = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return np.array([[c[i] for i in face] for face in idx])


def draw_arm(ax: Any, tree: KinematicTree, visuals: Sequence[Visual], q: Sequence[float] | np.ndarray, *, alpha: float = 1.0,
             tint: tuple[float, float, float] | None = None) -> None:
    """Draw the arm at positions ``q`` on a 3D axes (``tint`` replaces the URDF colours, e.g. for a ghost)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    poses = tree.link_poses(list(q))
    for v in visuals:
        t = poses[v.link] @ v.origin
        colour = (*(tint or v.rgba[:3]), alpha)
        if v.shape == "cylinder":
            x, y, z = _cylinder_mesh(v.size[0], v.size[1])
            pts = t[:3, :3] @ np.stack([x.ravel(), y.ravel(), z.ravel()]) + t[:3, 3:4]
            ax.plot_surface(*(p.reshape(x.shape) for p in pts), color=colour, linewidth=0, shade=True)
            for end in (0, 1):  # caps
                ring = pts[:, end * x.shape[1]:(end + 1) * x.shape[1]].T
                ax.add_collection3d(Poly3DCollection([ring], facecolor=colour, edgecolor="none"))
        else:
            faces = _box_faces(v.size) @ t[:3, :3].T + t[:3, 3]
            ax.add_collection3d(Poly3DCollection(list(faces), facecolor=colour, edgecolor=(0, 0, 0, 0.15 * alpha), linewidth=0.3))


def _setup_axes(ax: Any, title: str) -> None:
    ax.set_xlim(-0.2, 0.7)
    ax.set_ylim(-0.3, 0.6)
    ax.set_zlim(-0.45, 0.45)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xticks([-0.2, 0.1, 0.4, 0.7])
    ax.set_yticks([-0.3, 0.0, 0.3, 0.6])
    ax.set_zticks([-0.4, -0.2, 0.0, 0.2, 0.4])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=22, azim=-60)
    ax.set_title(title, fontsize=9)


def flange_path(tree: KinematicTree, q_rows: np.ndarray) -> np.ndarray:
    """Flange positions (m, base_link frame) along the rows of ``q_rows``."""
    return np.array([tree.link_poses(q)["flange"][:3, 3] for q in q_rows])


def poses_figure(tree: KinematicTree, visuals: Sequence[Visual], q_start: np.ndarray, q_goal: np.ndarray, out: Path) -> None:
    """Two views of the arm: Table II initial angles (ghost) and desired angles (solid)."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(9.0, 4.8))
    for k, (q, label) in enumerate(((q_start, "initial"), (q_goal, "desired"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        _setup_axes(ax, f"Table II {label} angles (rad)\n[{', '.join(f'{v:.4f}' for v in q)}]")
        draw_arm(ax, tree, visuals, q)
    fig.subplots_adjust(left=0.0, right=0.95, bottom=0.04, top=0.9, wspace=0.05)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def motion_gif(tree: KinematicTree, visuals: Sequence[Visual], t_s: np.ndarray, q: np.ndarray, q_ref: np.ndarray,
               out: Path, *, frames: int = 40, fps: int = 8) -> None:
    """Animate the run: the arm, its flange path so far, and the reference's flange path."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    path, path_ref = flange_path(tree, q[::10]), flange_path(tree, q_ref[::10])
    picks = np.unique(np.linspace(0, len(t_s) - 1, frames).round().astype(int))
    fig = plt.figure(figsize=(5.2, 5.0))
    ax = fig.add_subplot(projection="3d")

    def frame(i: int) -> None:
        ax.cla()
        k = picks[i]
        _setup_axes(ax, f"N-R GPC, paper's move: t = {t_s[k]:4.1f} s")
        draw_arm(ax, tree, visuals, q[0], alpha=0.18, tint=(0.5, 0.5, 0.5))
        draw_arm(ax, tree, visuals, q[k])
        ax.plot(*path_ref.T, color="k", lw=0.8, ls="--", label="reference")
        ax.plot(*path[: k // 10 + 1].T, color="tab:red", lw=1.6, label="flange")
        ax.legend(loc="upper right", fontsize=8)

    anim = FuncAnimation(fig, frame, frames=len(picks))
    anim.save(out, writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Write the poses picture and the motion GIF."""
    import matplotlib

    matplotlib.use("Agg")
    from gpc_bringup.offline import run_offline
    from gpc_msgs_py.executables import share_file

    parser = argparse.ArgumentParser(prog="robot_pictures", description="Draw the arm from its URDF.")
    parser.add_argument("--out", default="docs/robot", help="output directory (default docs/robot)")
    parser.add_argument("--config", default="", help="experiment file (default share/gpc_bringup/config/paper.yaml)")
    parser.add_argument("--frames", type=int, default=40, help="GIF frames (default 40)")
    args = parser.parse_args(argv)
    config = args.config or share_file("gpc_bringup", "config/paper.yaml")
    urdf = read_urdf(None)
    tree, visuals = KinematicTree.from_urdf(urdf), urdf_visuals(urdf)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = run_offline(config, "nr")
    poses_figure(tree, visuals, run.q_initial_rad, run.q_desired_rad, out / "puma560_poses.png")
    motion_gif(tree, visuals, run.t_s, run.q_rad, run.q_ref_rad, out / "puma560_motion.gif", frames=args.frames)
    for name in ("puma560_poses.png", "puma560_motion.gif"):
        print(f"{out / name}: {(out / name).stat().st_size / 1024:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
