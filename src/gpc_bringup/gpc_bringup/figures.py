"""Figures of the report (PNG, matplotlib Agg, headless), in the manner of the seed paper's Figs. 3–6.

Each function takes a list of :class:`RunData` (e.g. the N-R and the RLS run) overlaid on the same
axes, writes one PNG and returns its path.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gpc_bringup.rundata import RunData

MAX_PLOT_POINTS = 4000
DPI = 110


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / MAX_PLOT_POINTS)))


def _binned_max(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decimate by the max over each bin, so that no iteration spike disappears from the plot."""
    s = _stride(t.size)
    if s == 1:
        return t, y
    m = (t.size // s) * s
    tb, yb = t[:m:s], y[:m].reshape(-1, s).max(axis=1)
    if m < t.size:
        tb, yb = np.append(tb, t[m]), np.append(yb, y[m:].max())
    return tb, yb


def _grid(n: int) -> tuple[int, int]:
    cols = min(3, n)
    return int(np.ceil(n / cols)), cols


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _check(runs: Sequence[RunData]) -> tuple[str, ...]:
    if not runs:
        raise ValueError("figures need at least one run, got 0")
    joints = runs[0].joint_names
    for r in runs[1:]:
        if r.joint_names != joints:
            raise ValueError(f"run {r.label!r} has joints {list(r.joint_names)}, run {runs[0].label!r} has {list(joints)}")
    return joints


def _joint_grid(runs: Sequence[RunData]) -> tuple[tuple[str, ...], plt.Figure, np.ndarray]:
    """The checked joint names and a figure with one axis per joint (up to 3 columns)."""
    joints = _check(runs)
    rows, cols = _grid(len(joints))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    return joints, fig, axes


def _save_joint_grid(fig: plt.Figure, axes: np.ndarray, joints: Sequence[str], ylabel: str, path: str | Path) -> Path:
    """Title, labels and grid on every joint's axis, spare axes off, one legend, then save."""
    for ax, joint in zip(axes.flat, joints):
        ax.set_title(joint)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(joints):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    return _save(fig, Path(path))


def plot_angular_paths(runs: Sequence[RunData], path: str | Path) -> Path:
    """Angular path of every joint, each run against the reference (cf. the seed's Fig. 3)."""
    joints, fig, axes = _joint_grid(runs)
    r0 = runs[0]
    for j, ax in enumerate(axes.flat[: len(joints)]):
        s = _stride(r0.t_s.size)
        ax.plot(r0.t_s[::s], r0.q_ref_rad[::s, j], "k--", lw=1.0, label="reference")
        for r in runs:
            s = _stride(r.t_s.size)
            ax.plot(r.t_s[::s], r.q_rad[::s, j], lw=1.0, label=r.label)
    return _save_joint_grid(fig, axes, joints, "q (rad)", path)


def plot_velocity_and_error(runs: Sequence[RunData], joint: str, path: str | Path) -> Path:
    """Angular velocity against its reference and position error ``q_ref - q`` of one joint (cf. Figs. 4–6)."""
    joints = _check(runs)
    if joint not in joints:
        raise ValueError(f"joint {joint!r} is not one of {list(joints)}")
    j = joints.index(joint)
    fig, (ax_v, ax_e) = plt.subplots(2, 1, figsize=(7.0, 5.5), sharex=True)
    r0 = runs[0]
    s = _stride(r0.t_s.size)
    ax_v.plot(r0.t_s[::s], r0.qd_ref_rad_s[::s, j], "k--", lw=1.0, label="reference")
    for r in runs:
        s = _stride(r.t_s.size)
        ax_v.plot(r.t_s[::s], r.qd_rad_s[::s, j], lw=1.0, label=r.label)
        ax_e.plot(r.t_s[::s], (r.q_ref_rad - r.q_rad)[::s, j], lw=1.0, label=r.label)
    ax_v.set_ylabel("qd (rad/s)")
    ax_v.set_title(f"{joint}: angular velocity")
    ax_e.set_ylabel("q_ref - q (rad)")
    ax_e.set_xlabel("t (s)")
    ax_e.set_title(f"{joint}: angular position error")
    for ax in (ax_v, ax_e):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, Path(path))


def plot_torques(runs: Sequence[RunData], path: str | Path) -> Path:
    """Applied torque of every joint with its limits ``±tau_max``."""
    joints, fig, axes = _joint_grid(runs)
    for j, ax in enumerate(axes.flat[: len(joints)]):
        for r in runs:
            s = _stride(r.t_s.size)
            ax.step(r.t_s[::s], r.tau_nm[::s, j], where="post", lw=1.0, label=r.label)
        lim = runs[0].tau_max_nm[j]
        ax.axhline(lim, color="r", ls=":", lw=1.0, label="limit")
        ax.axhline(-lim, color="r", ls=":", lw=1.0)
    return _save_joint_grid(fig, axes, joints, "tau (N m)", path)


def plot_cost_and_iterations(runs: Sequence[RunData], path: str | Path) -> Path:
    """Cost ``J`` (log scale) and N-R iterations per step (max per plotted bin), one column per run and line per joint."""
    joints = _check(runs)
    fig, axes = plt.subplots(2, len(runs), figsize=(6.0 * len(runs), 6.0), squeeze=False, sharex="col")
    for c, r in enumerate(runs):
        ax_j, ax_i = axes[0, c], axes[1, c]
        for joint in joints:
            block = r.status.get(joint)
            if block is None or block["t_s"].size == 0:
                continue
            s = _stride(block["t_s"].size)
            J = np.asarray(block["J"])[::s]
            ax_j.plot(block["t_s"][::s], np.where(J > 0, J, np.nan), lw=0.8, label=joint)
            ax_i.plot(*_binned_max(np.asarray(block["t_s"]), np.asarray(block["iterations"])), lw=0.8, label=joint)
        ax_j.set_title(f"{r.label}: cost J")
        ax_j.set_ylabel("J")
        if ax_j.has_data():
            ax_j.set_yscale("log")
        ax_i.set_title(f"{r.label}: N-R iterations")
        ax_i.set_ylabel("iterations")
        ax_i.set_xlabel("t (s)")
        for ax in (ax_j, ax_i):
            ax.grid(alpha=0.3)
        if ax_j.has_data():
            ax_j.legend(fontsize=7, ncol=2)
    return _save(fig, Path(path))


def plot_end_effector_path(runs: Sequence[RunData], fk: Callable[[np.ndarray], np.ndarray], path: str | Path) -> Path:
    """The flange's path in 3D (base frame, mm) for each run beside the reference's, by forward kinematics."""
    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    ref = runs[0]
    step = _stride(len(ref.t_s))
    p_ref = np.array([fk(q) for q in ref.q_ref_rad[::step]]) * 1e3
    ax.plot(p_ref[:, 0], p_ref[:, 1], p_ref[:, 2], "k--", lw=1.5, label="reference")
    for r in runs:
        k = _stride(len(r.t_s))
        p = np.array([fk(q) for q in r.q_rad[::k]]) * 1e3
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.0, label=r.label)
    for name, q in (("start", ref.q_initial_rad), ("goal", ref.q_desired_rad)):
        x, y, z = np.asarray(fk(q)) * 1e3
        ax.scatter([x], [y], [z], s=25)
        ax.text(x, y, z, f" {name}", fontsize=8)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title("End-effector (flange) path, base frame")
    ax.legend(fontsize=8)
    return _save(fig, Path(path))


def make_figures(runs: Sequence[RunData], out_dir: str | Path,
                 fk: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, Path]:
    """Write every figure into ``out_dir``; return ``{name: path}`` in report order.

    With ``fk`` (joint angles -> flange position, m) the end-effector path is drawn in 3D too.
    """
    joints = _check(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Path] = {"angular_paths": plot_angular_paths(runs, out / "angular_paths.png")}
    for joint in joints:
        figs[f"velocity_error_{joint}"] = plot_velocity_and_error(runs, joint, out / f"velocity_error_{joint}.png")
    figs["torques"] = plot_torques(runs, out / "torques.png")
    figs["cost_iterations"] = plot_cost_and_iterations(runs, out / "cost_iterations.png")
    if fk is not None:
        figs["end_effector_path"] = plot_end_effector_path(runs, fk, out / "end_effector_path.png")
    return figs
