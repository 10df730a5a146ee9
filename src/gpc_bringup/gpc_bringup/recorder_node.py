"""``mcap_recorder``: record topics into a rosbag2 (Jazzy) MCAP bag, like ``ros2 bag record -s mcap``.

Thin node over :class:`gpc_msgs_py.bag.BagWriter`:

- discovers topics every ``discovery_period`` s (all non-hidden topics, or the ``topics`` list) and
  subscribes once a topic has a publisher, in raw mode: CDR bytes are written, never deserialised;
- adapts its QoS to the publishers' as rosbag2 does (reliable only if all publishers are reliable,
  transient_local only if all are, so a latched message published before the recorder started is
  still captured), keep_last depth :data:`SUBSCRIPTION_DEPTH`, and records the publishers' offered
  QoS in the bag;
- ``log_time`` is the receive time read from the node's ROS clock when the callback runs, as
  rosbag2 Jazzy's recorder does (``node->now()``): wall time normally, simulation time under
  ``use_sim_time`` (``ros2 bag record --use-sim-time``); messages before the first ``/clock`` get 0.
  ``publish_time`` is the publisher's source timestamp when ``source_timestamps`` is true (as
  rosbag2 records ``send_timestamp``); that needs a two-argument (message-info) callback, which
  rclpy 7.1.6's EventsExecutor cannot call, so the node then spins on the SingleThreadedExecutor.
  That costs about four times the CPU per message, and in the 9-process experiment on 2 cores the
  recorder then fell behind and lost 56 % of ``/effort_commands``; so the default is ``false``:
  the EventsExecutor, nothing lost (60,006 of 60,006), and ``publish_time = log_time``;
- progress: every :data:`~gpc_msgs_py.contract.RECORDER_PROGRESS_EVERY` ``/joint_states`` messages taken
  (and on the first one taken :data:`~gpc_msgs_py.contract.RECORDER_PROGRESS_PERIOD_S` after the last report),
  the stamp of the last one on :data:`~gpc_msgs_py.contract.RECORDER_PROGRESS_TOPIC`
  (builtin_interfaces/Time, read from the CDR header without deserialising); a lockstep simulator
  holds its loop while it is more than ``recorder_lag_limit`` states ahead (:mod:`puma_sim.recorder_pacing`),
  so that a starved recorder paces the run instead of losing states;
- ready signal: the number of subscribed topics in ``/diagnostics`` at 1 Hz (``topics_subscribed``,
  ``missing_expected``) and a log line ``recording N topics`` whenever the set changes;
- chunks go to disk as they fill and at least every :data:`FLUSH_PERIOD_S`; ``/diagnostics`` reports
  ``messages_written`` (taken into the bag) and ``messages_flushed`` (the first that many are on disk,
  as of the last periodic flush, so ``bag_reindex`` recovers at least them); SIGINT/SIGTERM close
  the bag (``run_node`` calls :meth:`McapRecorderNode.close`); after SIGKILL, ``bag_reindex`` recovers
  everything flushed;
- a write the operating system refuses (a full disk, ENOSPC) stops the writing, not the node: it logs
  one error ("disk full: …", with the ``bag_reindex`` command that recovers what reached the disk),
  reports ``write_error`` at level ERROR in ``/diagnostics``, keeps taking (and dropping) messages so
  that no publisher backs up, and exits with ``EXIT_RUN_FAILED`` when stopped.

Parameters: :data:`gpc_bringup.recorder_parameters.PARAMETERS`.
"""
from __future__ import annotations

import importlib
import sys
import time
from typing import Any, Callable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from gpc_bringup.recorder_parameters import COMPRESSIONS, PARAMETERS
from gpc_msgs_py.bag import BagError, BagWriteError, BagWriter
from gpc_msgs_py.bag.qos import qos_to_dict
from gpc_msgs_py.cdr import header_stamp_ns
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EXIT_RUN_FAILED, JOINT_STATES_TOPIC, RECORDER_PROGRESS_EVERY, RECORDER_PROGRESS_PERIOD_S,
    RECORDER_PROGRESS_TOPIC,
)
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.node_runtime import ConfigError, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import STATUS_QOS

SUBSCRIPTION_DEPTH = 5000
FLUSH_PERIOD_S = 1.0
DIAGNOSTICS_PERIOD_S = 1.0


def adapted_qos(publisher_profiles: list[Any]) -> QoSProfile:
    """The subscription QoS rosbag2 requests for these offered profiles (``adapt_request_to_offers``)."""
    reliable = bool(publisher_profiles) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in publisher_profiles)
    latched = bool(publisher_profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/"))


def _message_class(msgtype: str) -> type:
    pkg, ns, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


class McapRecorderNode(Node):
    """Record topics into the rosbag2 MCAP bag directory ``output``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mcap_recorder", **kwargs)
        declare_parameters(self, PARAMETERS)
        check_overrides(self)

        output = str(self.get_parameter("output").value or "")
        if not output:
            raise ConfigError("output='' : the bag directory parameter 'output' is required")
        self._wanted = self._string_list("topics")
        bad = [t for t in self._wanted if not t.startswith("/")]
        if bad:
            raise ConfigError(f"topics={self._wanted}: names {bad} must be absolute ('/...')")
        self._string_list("expected_topics")
        compression = str(self.get_parameter("compression").value).lower()
        if compression not in COMPRESSIONS:
            raise ConfigError(f"compression={compression!r} must be one of {list(COMPRESSIONS)}")
        split_size = int(self.get_parameter("split_size").value)
        split_duration = float(self.get_parameter("split_duration").value)
        try:
            self._writer = BagWriter(
                output, compression=None if compression in ("", "none") else compression,
                split_size_bytes=split_size or None, split_duration_s=split_duration or None,
            )
        except BagError as exc:
            raise ConfigError(f"output={output!r}: {exc}") from None
        self._output = output
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._source_timestamps = bool(self.get_parameter("source_timestamps").value)
        self.preferred_executor = "single" if self._source_timestamps else "events"
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._written_at_flush = 0
        self.flushed = 0
        """Messages on disk as of the last successful periodic flush (the diagnostics' ``messages_flushed``)."""
        self._closed = False
        self.write_error: BagWriteError | None = None
        """The write error that stopped the recording (``None`` while it records)."""
        self.dropped = 0
        """Messages taken after :attr:`write_error` and not written."""

        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        self._progress_pub = self.create_publisher(Time, RECORDER_PROGRESS_TOPIC, STATUS_QOS)
        self._progress_msg = Time()
        self._progress_at_s = time.monotonic()
        self._states_taken = 0
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._apply_params)
        # Steady-clock timers: under use_sim_time the simulator waits for our subscriptions before
        # it publishes /clock, so ROS-clock timers would never fire.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(float(self.get_parameter("discovery_period").value), self._discover, clock=self._steady)
        self._flush_timer = self.create_timer(FLUSH_PERIOD_S, self._flush, clock=self._steady)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=self._steady)
        self.get_logger().info(
            f"bag {output}: {'topics ' + str(self._wanted) if self._wanted else 'all topics'}, "
            f"compression={compression or 'none'}, log time = {'ROS clock (sim time)' if self._use_sim_time else 'receive time'}")
        self._discover()

    # -- parameters -------------------------------------------------------------------------------
    def _string_list(self, name: str) -> list[str]:
        """A string-array parameter, ``[]`` when unset or empty; :class:`ConfigError` if not strings."""
        try:
            value = self.get_parameter(name).value
        except ParameterUninitializedException:
            return []
        if value is None or (isinstance(value, (list, tuple)) and not value):
            return []
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name}={value!r} must be a list of topic names")
        return list(value)

    def _validate_params(self, params: list[Parameter]) -> SetParametersResult:
        for prm in params:
            if prm.name == "discovery_period" and not float(prm.value) > 0.0:
                return SetParametersResult(successful=False, reason=f"discovery_period={prm.value} must be > 0")
            if prm.name == "expected_topics":
                value = prm.value or []
                if not isinstance(value, (list, tuple)) or not all(isinstance(t, str) and t.startswith("/") for t in value):
                    return SetParametersResult(successful=False,
                                               reason=f"expected_topics={prm.value!r}: a list of names starting with '/'")
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list[Parameter]) -> None:
        for prm in params:
            if prm.name == "discovery_period":
                self.destroy_timer(self._discovery_timer)
                self._discovery_timer = self.create_timer(float(prm.value), self._discover, clock=self._steady)

    # -- recording --------------------------------------------------------------------------------
    def _callback(self, topic: str) -> Callable[..., None]:
        record = self._record_callback(topic)
        if topic != JOINT_STATES_TOPIC:
            return record
        taken = self._state_taken
        if self._source_timestamps:
            def on_state_info(data: bytes, info: Any) -> None:
                record(data, info)
                taken(data)
            return on_state_info

        def on_state(data: bytes) -> None:
            record(data)
            taken(data)
        return on_state

    def _state_taken(self, data: bytes) -> None:
        """Count a ``/joint_states`` message taken; every RECORDER_PROGRESS_EVERY-th (or the first
        RECORDER_PROGRESS_PERIOD_S after the last report), publish its stamp."""
        self._states_taken += 1
        now_s = time.monotonic()
        if self._states_taken % RECORDER_PROGRESS_EVERY and now_s - self._progress_at_s < RECORDER_PROGRESS_PERIOD_S:
            return
        self._progress_at_s = now_s
        try:
            t_ns = header_stamp_ns(data)
        except MessageError:
            return  # not a JointState; the bag has it as it came
        msg = self._progress_msg
        msg.sec, msg.nanosec = divmod(t_ns, 1_000_000_000)
        self._progress_pub.publish(msg)

    def _record_callback(self, topic: str) -> Callable[..., None]:
        write = self._writer.write
        failed = self._on_write_error
        if self._source_timestamps:
            clock = self.get_clock()
            sim = self._use_sim_time

            def on_message_info(data: bytes, info: Any) -> None:
                t_ns = clock.now().nanoseconds if sim else time.time_ns()
                try:
                    write(topic, data, t_ns, int(info["source_timestamp"]))
                except BagWriteError as exc:
                    failed(exc)
            return on_message_info
        # One-argument callback: rclpy 7.1.6's EventsExecutor fails ("null argument to internal
        # routine") on two-argument (message-info) callbacks.
        if self._use_sim_time:
            clock = self.get_clock()

            def on_message(data: bytes) -> None:
                t_ns = clock.now().nanoseconds
                try:
                    write(topic, data, t_ns, t_ns)
                except BagWriteError as exc:
                    failed(exc)
        else:
            def on_message(data: bytes) -> None:
                t_ns = time.time_ns()
                try:
                    write(topic, data, t_ns, t_ns)
                except BagWriteError as exc:
                    failed(exc)
        return on_message

    def _on_write_error(self, exc: BagWriteError) -> None:
        """The first write error stops the recording (logged once); later messages are counted as dropped."""
        if self.write_error is not None:
            self.dropped += 1
            return
        self.write_error = exc
        what = "disk full" if exc.disk_full else "write failed"
        self.get_logger().error(
            f"{what}: {exc}; stopped writing after {self._writer.message_count} messages (later ones are dropped); "
            f"recover what reached the disk with: bag_reindex {self._output}")
        self._publish_diagnostics()

    def _discover(self) -> None:
        if self._closed or self.write_error is not None:
            return
        changed = False
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self._skipped:
                continue
            if self._wanted and name not in self._wanted:
                continue
            if not self._wanted and _hidden(name):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"not recording {name}: it has several types {types}")
                self._skipped.add(name)
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # the publishers' QoS decides ours; wait for one
            msgtype = types[0]
            try:
                msg_class = _message_class(msgtype)
                self._writer.add_topic(name, msgtype, [qos_to_dict(pub.qos_profile) for pub in publishers])
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f"not recording {name} ({msgtype}): {exc}")
                self._skipped.add(name)
                continue
            qos = adapted_qos([pub.qos_profile for pub in publishers])
            self._subs[name] = self.create_subscription(msg_class, name, self._callback(name), qos, raw=True)
            changed = True
        if changed:
            self.get_logger().info(f"recording {len(self._subs)} topics: {sorted(self._subs)}")
            self._publish_diagnostics()

    def _flush(self) -> None:
        if self._closed:
            return
        written = self._writer.message_count
        if written != self._written_at_flush and self.write_error is None:
            try:
                self._writer.flush()
            except BagWriteError as exc:
                self._on_write_error(exc)
            else:
                self.flushed = written
            self._written_at_flush = written

    def _publish_diagnostics(self) -> None:
        if self._closed:
            return
        expected = self._string_list("expected_topics")
        missing = [t for t in expected if t not in self._subs]
        message = f"recording {len(self._subs)} topics" + (f", waiting for {missing}" if missing else "")
        level = DiagnosticStatus.WARN if missing else DiagnosticStatus.OK
        if self.write_error is not None:
            level, message = DiagnosticStatus.ERROR, f"stopped writing: {self.write_error}"
        status = DiagnosticStatus(
            level=level, name=self.get_fully_qualified_name(), hardware_id="", message=message,
            values=[
                KeyValue(key="topics_subscribed", value=str(len(self._subs))),
                KeyValue(key="missing_expected", value=",".join(missing)),
                KeyValue(key="messages_written", value=str(self._writer.message_count)),
                KeyValue(key="messages_flushed", value=str(self.flushed)),
                KeyValue(key="output", value=self._output),
                KeyValue(key="write_error", value=str(self.write_error or "")),
                KeyValue(key="messages_dropped", value=str(self.dropped)),
            ],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    drain_timeout_s = 8.0  # within gpc_experiment's default 10 s grace before SIGKILL

    def drain_pending(self) -> bool:
        """True if messages were written since the last call: ``run_node`` keeps spinning on stop."""
        count = self._writer.message_count
        changed = count != getattr(self, "_drain_count", -1)
        self._drain_count = count
        return changed

    def close(self) -> None:
        """Stop recording and finish the bag (summary, metadata.yaml). Idempotent."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        for timer in (self._discovery_timer, self._flush_timer, self._diag_timer):
            self.destroy_timer(timer)
        try:
            self._writer.close()
        except BagWriteError as exc:
            self._on_write_error(exc)
        counts = {name: t.count for name, t in self._writer.topics.items()}
        if self.write_error is None:
            self.get_logger().info(f"closed bag {self._output}: {sum(counts.values())} messages {counts}")
        else:
            self.get_logger().error(
                f"bag {self._output} is unfinished: {sum(counts.values())} messages written before {self.write_error}, "
                f"{self.dropped} dropped after; recover it with: bag_reindex {self._output}")


def main(args: list[str] | None = None) -> None:
    """Console entry point: exit 0 on a clean close, ``EXIT_RUN_FAILED`` if a write failed."""
    made: list[McapRecorderNode] = []

    def McapRecorderNode_(**kwargs: Any) -> McapRecorderNode:  # run_node names messages after it
        node = McapRecorderNode(**kwargs)
        made.append(node)
        return node

    McapRecorderNode_.__name__ = McapRecorderNode.__name__
    code = run_node(McapRecorderNode_, args)
    if code == 0 and made and made[0].write_error is not None:
        code = EXIT_RUN_FAILED
    sys.exit(code)


if __name__ == "__main__":
    main()
