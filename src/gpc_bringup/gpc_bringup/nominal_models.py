"""Compute each joint's nominal CARIMA model and start-up input from physics; write them to a parameter file.

The GPC of every joint needs a model (the fixed model in N-R mode, the prior θ0 of RLS mode) and,
for a bumpless start, the input already applied before the first step. Neither is typed in by
hand: for joint i,

- the model is a zero-order-hold double integrator with inertia ``M_ii(q0)`` (the rigid-body mass
  matrix at the simulator's initial pose, with the 5 kg payload and the drive-train armature when
  the simulator models it), from :func:`gpc_controller.nominal.nominal_joint_model`. The arm is the
  one the simulator builds from the same ``puma_sim`` parameters
  (:func:`puma_sim.setup_from_parameters.robot_from_parameters`: ``robot_description``, a URDF of any
  serial arm of revolute joints, or ``model_file``'s DH table);
- ``u_init`` is the gravity torque ``g_i(q0)``: the arm starts held still;
- ``u_min``/``u_max`` are ``∓ robot.limits.effort_max_nm``.

``gpc_nominal_models [--config FILE] --write`` rewrites the lines marked ``# generated`` in the
``/gpc/<joint>`` blocks of the parameter file, keeping every comment; ``--check`` exits 1 when the
file differs from what the physics gives (the test suite runs it on ``config/paper.yaml``).
``--margins`` prints each joint's nominal closed-loop poles and gain, phase and delay margins instead
(:func:`joint_margins`; ``--margins-md FILE`` also writes them as a markdown table, ``docs/margins.md``).

With several ``--config`` files (``--config paper.yaml --config realtime_processes.yaml``) the
physics is computed from the layered parameters, as ``gpc_experiment`` layers them, and only the
LAST file is rewritten or checked. A scenario holds only what differs: it needs a ``# generated``
line for a key only where the value the earlier files give is not the physics (a new ``dt``
changes ``model.b``; a new payload changes ``model.b`` and ``u_init``).
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from gpc_bringup.params_file import ParamFileError, load_param_file, node_parameters
from gpc_msgs_py.contract import CONTROLLER_NAMESPACE, SIM_NODE
from gpc_msgs_py.executables import share_file

if TYPE_CHECKING:
    from gpc_controller.margins import NominalMargins

GENERATED_KEYS = ("model.a", "model.b", "u_init", "u_min", "u_max")


def default_config() -> Path:
    """The installed ``gpc_bringup/config/paper.yaml``."""
    return share_file("gpc_bringup", "config/paper.yaml")


def _paths(config: Path | Sequence[Path]) -> list[Path]:
    return [Path(config)] if isinstance(config, (str, Path)) else [Path(c) for c in config]


def layered_config(config: Path | Sequence[Path]) -> dict[str, Any]:
    """The parameter document of one file, or of several layered as ``gpc_experiment --config`` does."""
    paths = _paths(config)
    if len(paths) == 1:
        return load_param_file(paths[0])
    from gpc_bringup.experiment import load_config

    return load_config(paths)


def compute_nominal_models(config: Path | Sequence[Path]) -> dict[str, dict[str, Any]]:
    """Return ``{joint: {"model.a", "model.b", "u_init", "u_min", "u_max"}}`` from the physics.

    Parameters
    ----------
    config : path or sequence of paths
        The parameter file, or several layered in order (a later file's value wins).

    Raises
    ------
    ValueError
        A required ``puma_sim`` key is missing (:class:`ParamFileError`), a file is unusable
        (:class:`ParamFileError`, :class:`gpc_bringup.errors.ExperimentConfigError`) or the simulator's
        parameters describe no usable arm (:class:`puma_sim.setup_from_parameters.SimParameterError`).
    """
    from gpc_controller.nominal import nominal_joint_model
    from puma_sim.dynamics import ArmDynamics
    from puma_sim.setup_from_parameters import MODEL_PARAMETER_DEFAULTS, robot_from_parameters

    sim = node_parameters(layered_config(config), SIM_NODE)
    for key in ("dt", "initial_positions", "payload_mass"):
        if key not in sim:
            where = " + ".join(map(str, _paths(config)))
            raise ParamFileError(f"puma_sim.ros__parameters.{key} is missing from {where}")
    robot = robot_from_parameters(sim)
    dyn = ArmDynamics(robot, armature=bool(sim.get("armature", MODEL_PARAMETER_DEFAULTS["armature"])), friction=False)
    q0 = [float(v) for v in sim["initial_positions"]]
    inertia = np.diag(dyn.mass_matrix(q0))
    gravity = dyn.gravity_torque(q0)
    out: dict[str, dict[str, Any]] = {}
    for i, joint in enumerate(robot.joint_names):
        a, b = nominal_joint_model(float(inertia[i]), float(sim["dt"]))
        out[joint] = {
            "model.a": [float(x) for x in a],
            "model.b": [float(x) for x in b],
            "u_init": float(gravity[i]),
            "u_min": -float(robot.tau_max_nm[i]),
            "u_max": float(robot.tau_max_nm[i]),
        }
    return out


def joint_margins(controllers: Mapping[str, Mapping[str, Any]]) -> list[NominalMargins]:
    """Poles and margins of each controller's nominal loop (:func:`gpc_controller.margins.nominal_margins`).

    Parameters
    ----------
    controllers : mapping
        ``{name: ROS parameters}`` of each controller (``ExperimentParameters.controllers``, or
        ``{fqn: node_parameters(doc, fqn)}``); the name labels its row. Mode ``nr`` is used: the
        nominal loop is the same in both modes. ``dt`` is the controller's (its default if unset).

    Raises
    ------
    gpc_controller.errors.GPCConfigError
        A controller's parameters are invalid.
    """
    from gpc_bringup.offline import gpc_config_from_parameters
    from gpc_controller.margins import nominal_margins
    from gpc_controller.parameters import PARAMETERS

    out = []
    for name, params in controllers.items():
        dt = float(params.get("dt", PARAMETERS["dt"].default))
        out.append(nominal_margins(gpc_config_from_parameters(params, mode="nr"), dt, name))
    return out


def config_margins(config: Path | Sequence[Path]) -> list[NominalMargins]:
    """:func:`joint_margins` of the controllers of one parameter file, or of several layered."""
    from gpc_bringup.offline import load_experiment

    return joint_margins(load_experiment(_paths(config)).controllers)


MARGIN_HEADER = ("joint", "max pole modulus", "GM up (dB)", "GM low (dB)", "PM (deg)", "delay margin (ms)",
                 "crossover (rad/s)")


def margin_rows(margins: Sequence[NominalMargins]) -> list[list[str]]:
    """The cells of :data:`MARGIN_HEADER` for each joint ("–" for a figure an unstable loop lacks)."""
    def f(v: float, spec: str) -> str:
        return format(v, spec) if np.isfinite(v) else ("–" if np.isnan(v) else ("inf" if v > 0 else "-inf"))

    return [[m.joint, f(m.spectral_radius, ".4f"), f(m.gain_margin_upper_db, ".2f"), f(m.gain_margin_lower_db, ".2f"),
             f(m.phase_margin_deg, ".1f"), f(m.delay_margin_s * 1e3, ".3f"), f(m.crossover_rad_s, ".1f")]
            for m in margins]


def margins_markdown(margins: Sequence[NominalMargins]) -> str:
    """:func:`margin_rows` as a markdown table (no trailing newline)."""
    rows = [list(MARGIN_HEADER), ["---"] * len(MARGIN_HEADER), *margin_rows(margins)]
    return "\n".join("| " + " | ".join(r) + " |" for r in rows)


def margins_text(margins: Sequence[NominalMargins]) -> str:
    """:func:`margin_rows` as an aligned plain-text table, then one line of settings per distinct setting."""
    rows = [list(MARGIN_HEADER), *margin_rows(margins)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(MARGIN_HEADER))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    for settings in dict.fromkeys(m.settings for m in margins):
        lines.append(f"settings: {settings}")
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    return repr(float(value))


def inherited_values(config: Sequence[Path], models: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{joint: {key: value}}`` that the files before the last give each ``/gpc/<joint>`` for the generated keys."""
    paths = _paths(config)
    if len(paths) < 2:
        return {joint: {} for joint in models}
    doc = layered_config(paths[:-1])
    prefix = CONTROLLER_NAMESPACE + "/"
    out: dict[str, dict[str, Any]] = {}
    for joint in models:
        params = node_parameters(doc, "/" + prefix + joint)
        out[joint] = {k: params[k] for k in GENERATED_KEYS if k in params}
    return out


def render(config_text: str, models: dict[str, dict[str, Any]],
           inherited: dict[str, dict[str, Any]] | None = None) -> str:
    """Rewrite the ``# generated`` lines of each ``/gpc/<joint>`` block with ``models``.

    Parameters
    ----------
    config_text : str
        The text of the file to rewrite (the last of the layered files).
    models : dict
        :func:`compute_nominal_models`.
    inherited : dict, optional
        :func:`inherited_values`: what earlier files give. A key the file has no generated line
        for is accepted when its inherited value already equals the physics. ``None`` (one file):
        every block needs its generated lines.

    Raises
    ------
    ParamFileError
        A generated value is neither in the file nor correctly inherited.
    """
    lines = config_text.splitlines(keepends=True)
    block: str | None = None
    seen: dict[str, set[str]] = {j: set() for j in models}
    pattern = re.compile(r"^(\s+)([\w.]+):\s*(.*?)(\s*#\s*generated.*)$")
    prefix = CONTROLLER_NAMESPACE + "/"
    for n, line in enumerate(lines):
        if line and not line[0].isspace() and line.rstrip().endswith(":"):
            name = line.strip()[:-1]
            joint = name.removeprefix(prefix)
            block = joint if joint != name and joint in models else None
            continue
        m = pattern.match(line.rstrip("\n"))
        if block and m and m.group(2) in GENERATED_KEYS:
            indent, key, _old, comment = m.groups()
            value = f"{key}: {_fmt(models[block][key])}"
            lines[n] = f"{indent}{value.ljust(31)}{comment.strip() and '  ' + comment.strip()}\n"
            seen[block].add(key)
    for joint, keys in seen.items():
        missing = {"model.b", "u_init", "u_min", "u_max"} - keys
        if inherited is not None:
            missing = {k for k in missing
                       if k not in inherited[joint] or _fmt(inherited[joint][k]) != _fmt(models[joint][k])}
        if missing:
            if inherited is None:
                raise ParamFileError(f"block {prefix}{joint} lacks '# generated' lines for {sorted(missing)}")
            detail = ", ".join(f"{k} (earlier files: {inherited[joint].get(k)!r}, physics: {_fmt(models[joint][k])})"
                               for k in sorted(missing))
            raise ParamFileError(f"block {prefix}{joint} lacks '# generated' lines for {detail}")
    return "".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gpc_nominal_models", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, action="append", default=None,
                        help="parameter file (default: installed paper.yaml); repeat to layer a scenario over it, "
                             "the last file is the one rewritten or checked")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="rewrite the generated lines in place")
    group.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    parser.add_argument("--margins", action="store_true",
                        help="print each joint's nominal closed-loop poles and margins (docs/margins.md) instead")
    parser.add_argument("--margins-md", type=Path, default=None, metavar="FILE",
                        help="with --margins: also write the table as markdown to FILE")
    args = parser.parse_args(argv)
    config = args.config or [default_config()]
    path = config[-1]
    if args.margins or args.margins_md is not None:
        if args.write or args.check:
            parser.error("--margins does not combine with --write or --check")
        return _print_margins(config, args.margins_md)
    try:
        text = Path(path).read_text()
        models = compute_nominal_models(config)
        new = render(text, models, inherited_values(config, models) if len(config) > 1 else None)
    except (OSError, ValueError) as exc:
        print(f"gpc_nominal_models: {exc}", file=sys.stderr)
        return 2
    if args.write:
        Path(path).write_text(new)
        print(f"wrote {path}")
        return 0
    if args.check:
        if new != text:
            flags = " ".join(f"--config {c}" for c in config)
            print(f"{path} is out of date: run gpc_nominal_models {flags} --write", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    sys.stdout.write(new)
    return 0


def _print_margins(config: Sequence[Path], md_path: Path | None) -> int:
    try:
        margins = config_margins(config)
        if md_path is not None:
            md_path.write_text(margins_markdown(margins) + "\n")
    except (OSError, ValueError) as exc:
        print(f"gpc_nominal_models: {exc}", file=sys.stderr)
        return 2
    print(margins_text(margins))
    return 0


if __name__ == "__main__":
    sys.exit(main())
