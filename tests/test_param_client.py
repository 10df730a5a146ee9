"""``gpc_param`` against a real rclpy node in another process (and value parsing on its own)."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rcl_interfaces.msg import ParameterType

from gpc_bringup.param_client import (
    EXIT_REJECTED,
    EXIT_USAGE,
    ParamClient,
    call_with_resend,
    coerce_to,
    format_value,
    normalize_node_name,
    parse_value,
    to_python,
    value_not_option,
)
from gpc_msgs_py.executables import resolve_executable
from rostest_utils import ros_env, wait_until

T = ParameterType

TARGET_NODE = textwrap.dedent(
    """
    import sys
    import rclpy
    from rcl_interfaces.msg import SetParametersResult
    from gpc_msgs_py.node_runtime import descriptor, run_node
    from rclpy.node import Node

    class Target(Node):
        def __init__(self):
            super().__init__("param_target")
            self.declare_parameter("mode", "nr", descriptor("controller mode"))
            self.declare_parameter("gain", 1.0, descriptor("gain", float_range=(0.0, 100.0)))
            self.declare_parameter("horizon", 5, descriptor("horizon"))
            self.declare_parameter("enabled", True, descriptor("flag"))
            self.declare_parameter("weights", [1.0, 1.0], descriptor("weights"))
            self.declare_parameter("names", ["a", "b"], descriptor("names"))
            self.declare_parameter("na", 2, descriptor("structural", read_only=True))
            self.add_on_set_parameters_callback(self._check)

        def _check(self, params):
            for p in params:
                if p.name == "mode" and p.value not in ("nr", "rls"):
                    return SetParametersResult(successful=False, reason=f"mode={p.value!r} must be nr or rls")
                if p.name == "weights" and len(p.value) != 2:
                    return SetParametersResult(successful=False, reason=f"weights has {len(p.value)} values, needs 2")
            return SetParametersResult(successful=True)

    sys.exit(run_node(Target))
    """
)


@pytest.fixture(scope="module")
def gpc_param_exe() -> Path:
    return resolve_executable("gpc_bringup", "gpc_param")


@pytest.fixture
def target(start_node, tmp_path: Path):
    script = tmp_path / "param_target.py"
    script.write_text(TARGET_NODE)
    return start_node([sys.executable, str(script)], name="param_target")


@pytest.fixture
def client(target, rclpy_context):
    import rclpy

    node = rclpy.create_node("param_test_client", context=rclpy_context)
    c = ParamClient(node, "param_target", timeout_s=15.0)
    wait_until(lambda: c.services_ready() or not target.alive(), 20.0, "param_target services")
    assert target.alive(), target.output
    yield c
    node.destroy_node()


def run_cli(exe: Path, domain: int, tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], env=ros_env(domain, tmp_path / "cli_log"), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize(
    ("text", "type_", "value"),
    [
        ("rls", T.PARAMETER_STRING, "rls"),
        ("true", T.PARAMETER_BOOL, True),
        ("False", T.PARAMETER_BOOL, False),
        ("3", T.PARAMETER_INTEGER, 3),
        ("-0.5", T.PARAMETER_DOUBLE, -0.5),
        ("1e-3", T.PARAMETER_DOUBLE, 1e-3),
        ("-1e-8", T.PARAMETER_DOUBLE, -1e-8),
        ("1E5", T.PARAMETER_DOUBLE, 1e5),
        ("1.", T.PARAMETER_DOUBLE, 1.0),
        ("[1e-8]", T.PARAMETER_DOUBLE_ARRAY, [1e-8]),
        ("[-1e-8, 2]", T.PARAMETER_DOUBLE_ARRAY, [-1e-8, 2.0]),
        (".inf", T.PARAMETER_DOUBLE, float("inf")),
        ("1e", T.PARAMETER_STRING, "1e"),
        ("1_000", T.PARAMETER_INTEGER, 1000),
        ("[1, 2]", T.PARAMETER_INTEGER_ARRAY, [1, 2]),
        ("[1, 2.5]", T.PARAMETER_DOUBLE_ARRAY, [1.0, 2.5]),
        ("[true, false]", T.PARAMETER_BOOL_ARRAY, [True, False]),
        ("[a, b]", T.PARAMETER_STRING_ARRAY, ["a", "b"]),
        ("[a, 1]", T.PARAMETER_STRING, "[a, 1]"),
        ("", T.PARAMETER_STRING, ""),
        ("{a: 1}", T.PARAMETER_STRING, "{a: 1}"),
        ("[unclosed", T.PARAMETER_STRING, "[unclosed"),
    ],
)
def test_parse_value_like_ros2_param(text: str, type_: int, value: object) -> None:
    pv = parse_value(text)
    assert pv.type == type_
    assert to_python(pv) == value


@pytest.mark.parametrize(("argv", "expected"), [
    (["set", "/n", "lambda", "-1e-8"], ["set", "/n", "lambda", "--", "-1e-8"]),
    (["--timeout", "3", "set", "/n", "u_min", "-89.4"], ["--timeout", "3", "set", "/n", "u_min", "--", "-89.4"]),
    (["set", "/n", "lambda", "--", "-1e-8"], ["set", "/n", "lambda", "--", "-1e-8"]),
    (["set", "/n", "lambda", "1e-8"], ["set", "/n", "lambda", "1e-8"]),
    (["get", "/n", "-x"], ["get", "/n", "-x"]),
    (["set", "/n", "lambda", "-h"], ["set", "/n", "lambda", "-h"]),
])
def test_a_negative_value_is_a_value_not_an_option(argv: list[str], expected: list[str]) -> None:
    assert value_not_option(argv) == expected


def test_coerce_int_to_double_only_for_double_params() -> None:
    assert coerce_to(parse_value("2"), T.PARAMETER_DOUBLE).type == T.PARAMETER_DOUBLE
    assert to_python(coerce_to(parse_value("[1, 2]"), T.PARAMETER_DOUBLE_ARRAY)) == [1.0, 2.0]
    assert coerce_to(parse_value("2"), T.PARAMETER_INTEGER).type == T.PARAMETER_INTEGER
    assert coerce_to(parse_value("2"), T.PARAMETER_STRING).type == T.PARAMETER_INTEGER


def test_format_value_matches_ros2_param_get() -> None:
    assert format_value(parse_value("rls")) == "String value is: rls"
    assert format_value(parse_value("[1, 2.5]")) == "Double values are: [1.0, 2.5]"
    assert format_value(parse_value("3")) == "Integer value is: 3"


@pytest.mark.parametrize("bad", ["", "/", "gpc joint", "a//b", "node/", "x-y"])
def test_normalize_node_name_rejects(bad: str) -> None:
    with pytest.raises(ValueError, match="node name"):
        normalize_node_name(bad)


def test_normalize_node_name_adds_slash() -> None:
    assert normalize_node_name("gpc_joint2") == "/gpc_joint2"
    assert normalize_node_name("/ns/gpc_joint2") == "/ns/gpc_joint2"


@pytest.mark.ros
def test_client_get_set_list_and_rejections(client: ParamClient) -> None:
    names = client.list()
    assert {"mode", "gain", "horizon", "enabled", "weights", "names", "na"} <= set(names)
    assert to_python(client.get(["mode"])[0]) == "nr"

    assert client.set("mode", parse_value("rls")).successful
    assert to_python(client.get(["mode"])[0]) == "rls"

    refused = client.set("mode", parse_value("bogus"))
    assert not refused.successful and "must be nr or rls" in refused.reason
    assert to_python(client.get(["mode"])[0]) == "rls"

    assert client.set("gain", parse_value("2")).successful  # integer text promoted to the double it holds
    assert client.get(["gain"])[0].type == T.PARAMETER_DOUBLE
    out_of_range = client.set("gain", parse_value("250.0"))
    assert not out_of_range.successful
    assert to_python(client.get(["gain"])[0]) == 2.0

    assert client.set("weights", parse_value("[1, 2.5]")).successful
    assert to_python(client.get(["weights"])[0]) == [1.0, 2.5]
    assert not client.set("weights", parse_value("[1.0]")).successful

    wrong_type = client.set("horizon", parse_value("abc"))
    assert not wrong_type.successful and wrong_type.reason
    assert not client.set("na", parse_value("3")).successful  # read-only
    assert client.get(["undeclared"])[0].type == T.PARAMETER_NOT_SET


@pytest.mark.ros
def test_cli_against_real_node(client: ParamClient, gpc_param_exe: Path, ros_domain: int, tmp_path: Path) -> None:
    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "set", "/param_target", "mode", "rls")
    assert r.returncode == 0, r.stderr
    assert "Set parameter successful" in r.stdout
    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "get", "param_target", "mode")
    assert (r.returncode, r.stdout.strip()) == (0, "String value is: rls"), r.stderr

    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "set", "/param_target", "mode", "bogus")
    assert r.returncode == EXIT_REJECTED
    assert "Setting parameter failed: mode='bogus' must be nr or rls" in r.stdout

    for text, shown in (("[1e-8, 2.5e-3]", "Double values are: [1e-08, 0.0025]"), ("-1e-8", None)):
        name = "weights" if text.startswith("[") else "gain"
        r = run_cli(gpc_param_exe, ros_domain, tmp_path, "set", "/param_target", name, text)
        if shown is None:  # a negative value reaches the node (out of its range), it is not taken for an option
            assert r.returncode == EXIT_REJECTED and "Setting parameter failed" in r.stdout, r.stdout + r.stderr
            continue
        assert r.returncode == 0, r.stdout + r.stderr
        r = run_cli(gpc_param_exe, ros_domain, tmp_path, "get", "/param_target", name)
        assert r.stdout.strip() == shown

    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "list", "/param_target")
    assert r.returncode == 0, r.stderr
    listed = [line.strip() for line in r.stdout.splitlines()]
    assert "mode" in listed and "weights" in listed

    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "get", "/param_target", "nope")
    assert (r.returncode, r.stdout.strip()) == (EXIT_REJECTED, "Parameter not set.")


@pytest.mark.ros
def test_cli_missing_node_times_out_with_exit_2(gpc_param_exe: Path, ros_domain: int, tmp_path: Path) -> None:
    r = run_cli(gpc_param_exe, ros_domain, tmp_path, "--timeout", "0.5", "get", "/no_such_node", "mode")
    assert r.returncode == EXIT_USAGE
    assert "/no_such_node does not answer" in r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((), "required"),
        (("get", "/n"), "required"),
        (("frobnicate", "/n"), "invalid choice"),
        (("--timeout", "-1", "list", "/n"), "--timeout=-1.0 must be a positive"),
        (("list", "bad name"), "node name"),
    ],
)
def test_cli_usage_errors_exit_2(gpc_param_exe: Path, tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    r = subprocess.run([str(gpc_param_exe), *args], capture_output=True, text=True, timeout=60,
                       env=ros_env(0, tmp_path / "log"))
    assert r.returncode == EXIT_USAGE
    assert message in r.stderr


class _FakeFuture:
    def __init__(self, answered: bool) -> None:
        self.answered = answered
        self.done_ = False

    def done(self) -> bool:
        return self.done_


class _FakeClient:
    """Answers only the requests listed in ``answer`` (by send index); records what was withdrawn."""

    def __init__(self, answer: set[int]) -> None:
        self.answer = answer
        self.sent: list[_FakeFuture] = []
        self.withdrawn: list[int] = []

    def call_async(self, _request: object) -> _FakeFuture:
        self.sent.append(_FakeFuture(len(self.sent) in self.answer))
        return self.sent[-1]

    def remove_pending_request(self, future: _FakeFuture) -> None:
        self.withdrawn.append(self.sent.index(future))


def _wait(waits: list[float]):
    def wait(future: _FakeFuture, seconds: float) -> None:
        waits.append(seconds)
        future.done_ = future.answered
    return wait


@pytest.mark.parametrize("answered, sent, withdrawn", [({0}, 1, []), ({1}, 2, [0]), ({2}, 3, [0, 1])])
def test_call_with_resend_withdraws_unanswered_requests_and_sends_again(answered, sent, withdrawn) -> None:
    client, waits = _FakeClient(answered), []
    future = call_with_resend(client, object(), _wait(waits), 6.0, attempts=3)
    assert future is client.sent[-1] and future.done()
    assert len(client.sent) == sent and client.withdrawn == withdrawn
    assert waits == [2.0] * sent  # the overall timeout shared by the attempts


def test_call_with_resend_gives_up_after_its_attempts() -> None:
    client, waits = _FakeClient(set()), []
    assert call_with_resend(client, object(), _wait(waits), 6.0, attempts=3) is None
    assert client.withdrawn == [0, 1, 2] and waits == [2.0, 2.0, 2.0]
