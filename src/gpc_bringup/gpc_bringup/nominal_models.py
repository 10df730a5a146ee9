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
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from gpc_bringup.params_file import ParamFileError, node_parameters
from gpc_msgs_py.contract import CONTROLLER_NAMESPACE, SIM_NODE
from gpc_msgs_py.executables import share_file

GENERATED_KEYS = ("model.a", "model.b", "u_init", "u_min", "u_max")


def default_config() -> Path:
    """The installed ``gpc_bringup/config/paper.yaml``."""
    return share_file("gpc_bringup", "config/paper.yaml")


def compute_nominal_models(config_path: Path) -> dict[str, dict[str, Any]]:
    """Return ``{joint: {"model.a", "model.b", "u_init", "u_min", "u_max"}}`` from the physics.

    Raises
    ------
    ValueError
        A required ``puma_sim`` key is missing (:class:`ParamFileError`) or the simulator's
        parameters describe no usable arm (:class:`puma_sim.setup_from_parameters.SimParameterError`).
    """
    from gpc_controller.nominal import nominal_joint_model
    from puma_sim.dynamics import ArmDynamics
    from puma_sim.setup_from_parameters import MODEL_PARAMETER_DEFAULTS, robot_from_parameters

    doc = yaml.safe_load(Path(config_path).read_text())
    sim = node_parameters(doc, SIM_NODE)
    for key in ("dt", "initial_positions", "payload_mass"):
        if key not in sim:
            raise ParamFileError(f"puma_sim.ros__parameters.{key} is missing from {config_path}")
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


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    return repr(float(value))


def render(config_text: str, models: dict[str, dict[str, Any]]) -> str:
    """Rewrite the ``# generated`` lines of each ``/gpc/<joint>`` block with ``models``."""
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
        if missing:
            raise ParamFileError(f"block {prefix}{joint} lacks '# generated' lines for {sorted(missing)}")
    return "".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gpc_nominal_models", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=None, help="parameter file (default: installed paper.yaml)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="rewrite the generated lines in place")
    group.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    args = parser.parse_args(argv)
    path = args.config or default_config()
    try:
        text = Path(path).read_text()
        new = render(text, compute_nominal_models(Path(path)))
    except (OSError, ValueError) as exc:
        print(f"gpc_nominal_models: {exc}", file=sys.stderr)
        return 2
    if args.write:
        Path(path).write_text(new)
        print(f"wrote {path}")
        return 0
    if args.check:
        if new != text:
            print(f"{path} is out of date: run gpc_nominal_models --config {path} --write", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    sys.stdout.write(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
