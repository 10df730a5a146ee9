"""docs/foxglove_layout.json refers only to topics, fields and frames the stack has."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from gpc_msgs_py.contract import (
    BASE_FRAME, JOINT_NAMES, JOINT_STATES_TOPIC, REFERENCE_STATES_TOPIC, ROBOT_DESCRIPTION_TOPIC, status_topic,
)
from gpc_msgs_py.status import STATUS_FIELDS

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
PATH_RE = re.compile(r"^(/[\w/]+)\.(position|velocity|effort)\[(\d+)\]$")


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


def _panel_ids(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and {"first", "second", "direction"} <= set(node)
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def test_every_panel_is_placed_once(layout: dict) -> None:
    assert sorted(_panel_ids(layout["layout"])) == sorted(layout["configById"])


def test_3d_panel_shows_the_urdf_from_the_topic(layout: dict) -> None:
    (panel,) = [c for k, c in layout["configById"].items() if k.startswith("3D!")]
    assert panel["followTf"] == BASE_FRAME
    (urdf,) = [layer for layer in panel["layers"].values() if layer["layerId"] == "foxglove.Urdf"]
    assert (urdf["sourceType"], urdf["topic"]) == ("topic", ROBOT_DESCRIPTION_TOPIC)


def test_plot_paths_exist(layout: dict) -> None:
    paths = [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!") for p in c["paths"]]
    assert len(paths) >= 12
    statuses = {status_topic(j) for j in JOINT_NAMES}
    for value in paths:
        m = PATH_RE.match(value)
        assert m, value
        topic, _field, index = m.group(1), m.group(2), int(m.group(3))
        if topic in (JOINT_STATES_TOPIC, REFERENCE_STATES_TOPIC):
            assert index < len(JOINT_NAMES), value
        else:
            assert topic in statuses and index < len(STATUS_FIELDS), value
    assert f"{status_topic('joint2')}.position[{STATUS_FIELDS.index('error')}]" in paths
