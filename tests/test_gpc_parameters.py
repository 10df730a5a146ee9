"""The ROS-free parameter mapping shared by gpc_node and the offline engine."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from gpc_bringup.offline import gpc_config_from_parameters, load_experiment
from gpc_controller.controller import GPCConfig, GPCConfigError
from gpc_controller.parameters import (
    CONFIG_FIELDS, LOOP_PARAMETERS, NODE_PARAMETERS, PARAMETERS, config_from_parameters, parameter_default,
)
from gpc_msgs_py.params import ParamTable

PAPER_YAML = Path(__file__).resolve().parents[1] / "src" / "gpc_bringup" / "config" / "paper.yaml"


def test_every_config_field_has_one_parameter_and_defaults_round_trip() -> None:
    assert isinstance(PARAMETERS, ParamTable) and PARAMETERS.label == "/gpc/*"
    assert sorted(CONFIG_FIELDS.values()) == sorted(f.name for f in dataclasses.fields(GPCConfig))
    assert set(PARAMETERS) == set(CONFIG_FIELDS) | set(LOOP_PARAMETERS) | set(NODE_PARAMETERS)
    assert parameter_default("model.t") == [0.0]  # typed: an empty ROS list has no type
    assert config_from_parameters(PARAMETERS.defaults()) == GPCConfig()


def test_structural_parameters_are_read_only_and_ranges_admit_the_defaults() -> None:
    assert {n for n, s in PARAMETERS.items() if s.read_only} == {"joint", "dt", "reset_jump", "model_file"}
    for name, spec in PARAMETERS.items():
        if name != "joint":  # no default joint: a node must be told which one it controls
            spec.check(spec.default)
    assert PARAMETERS["lambda"].dynamic_typing


def test_offline_wrapper_builds_the_node_config_from_paper_yaml() -> None:
    params = load_experiment(PAPER_YAML).controllers["joint2"]
    cfg = gpc_config_from_parameters(params, mode="rls")
    assert cfg == config_from_parameters({**params, "mode": "rls"})
    assert cfg.t == (-1.8, 0.81) and cfg.mode == "rls" and cfg.lam == float(params["lambda"][0]) and cfg.lam_relative
    assert cfg.terminal == "lq" and cfg.rls_scaled_prior


@pytest.mark.parametrize("values, match", [
    ({"N2": 2.5}, r"N2=2.5 must be an integer"),
    ({"u_max": "big"}, r"u_max='big' must be a number"),
    ({"adapt": 1}, r"adapt=1 must be a bool"),
    ({"model.t": ["x"]}, r"model.t=\['x'\] must be a list of numbers"),
    ({"model.t": [-2.0, 1.0]}, r"model.t: t=\[-2.0, 1.0\]: T must be stable"),
    ({"rls.forgetting": 1.5}, r"rls.forgetting: rls_forgetting=1.5"),
])
def test_bad_values_are_refused_naming_the_parameter(values: dict, match: str) -> None:
    with pytest.raises(GPCConfigError, match=match):
        config_from_parameters(values)


def test_all_zero_t_means_t_equals_one() -> None:
    assert config_from_parameters({"model.t": [0.0, 0.0]}).t == ()


def test_offline_engine_refuses_torque_limits_beyond_the_actuators_as_the_node_does() -> None:
    from gpc_bringup.offline import run_offline
    from gpc_controller.limits import EffortLimitError

    with pytest.raises(EffortLimitError, match=r"^u_max=500 of /gpc/joint3 exceeds joint3's actuator limit 89\.4 N m$"):
        run_offline(PAPER_YAML, "nr", duration_s=0.01, overrides={"/gpc/joint3": {"u_max": 500.0}})
