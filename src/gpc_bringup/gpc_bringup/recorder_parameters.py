"""The parameters of ``mcap_recorder`` (:mod:`gpc_bringup.recorder_node`), defined once, without rclpy.

The node declares exactly :data:`PARAMETERS`; ``gpc_experiment`` checks a configuration's
``mcap_recorder`` block against it; ``docs/parameters.md`` is generated from it.
"""
from __future__ import annotations

from typing import Final

from gpc_msgs_py.contract import RECORDER_NODE
from gpc_msgs_py.params import ParamSpec, ParamTable

COMPRESSIONS: Final[tuple[str, ...]] = ("", "none", "zstd", "lz4")

PARAMETERS: Final = ParamTable(RECORDER_NODE, [
    ParamSpec("output", "", "bag directory to create; required, must not exist", read_only=True),
    ParamSpec("topics", [], "topics to record, absolute names; empty or unset = every non-hidden topic "
              "(an empty YAML list has no ROS type, so leave it unset)", read_only=True, dynamic_typing=True),
    ParamSpec("compression", "", "MCAP chunk compression: '' or 'none' (none), 'zstd' or 'lz4'", read_only=True,
              choices=COMPRESSIONS),
    ParamSpec("split_size", 0, "start a new file after this many bytes; 0 = never", read_only=True,
              int_range=(0, 1 << 62)),
    ParamSpec("split_duration", 0.0, "start a new file after this many seconds of log time; 0 = never",
              read_only=True, float_range=(0.0, 1e9)),
    ParamSpec("discovery_period", 0.2, "how often to look for new topics, s", float_range=(0.01, 60.0)),
    ParamSpec("expected_topics", [], "topics reported as missing in /diagnostics until subscribed",
              dynamic_typing=True),
    ParamSpec("source_timestamps", False,
              "true: publish_time = the publisher's source timestamp, spun on the SingleThreadedExecutor "
              "(about 4x the CPU per message: it falls behind and loses messages on a loaded 2-core machine); "
              "false: publish_time = log_time on the EventsExecutor", read_only=True),
])
