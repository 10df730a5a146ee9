"""Read rosbag2 MCAP bags (ours or ``ros2 bag record``'s): topics, messages, JointState arrays.

Every file is checked before use: magic bytes at both ends, the footer, the summary CRC, record
sizes bounded by the file size, chunk CRCs while reading. Anything wrong raises
:class:`~gpc_msgs_py.bag.errors.BagFormatError` naming the file; nothing loops on bad input.

Deserialisation (``raw=False``) uses ``rclpy.serialization.deserialize_message`` with the message
class imported from ``<pkg>.msg``; it is imported lazily, so raw reading needs no ROS at all.
``sensor_msgs/JointState`` can instead be decoded without rclpy (``joint_state_views``), which
:meth:`BagReader.joint_states` does.
"""
from __future__ import annotations

import heapq
import importlib
import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Iterable, Iterator, Literal, overload

import numpy as np
import yaml
from mcap.reader import SeekingReader
from mcap.records import Statistics
from mcap.summary import Summary

from gpc_msgs_py.bag.errors import BagError, BagFormatError, BagTopicError
from gpc_msgs_py.bag.qos import parse_qos_profiles
from gpc_msgs_py.bag.schema import normalize_msgtype
from gpc_msgs_py.bag.writer import RECOVERED_KEY
from gpc_msgs_py.cdr import JointStateDecoder
from gpc_msgs_py.contract import JOINT_STATE_TYPE
from gpc_msgs_py.messages import stamp_to_ns

MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, crc
_TAIL = _FOOTER.size + len(MAGIC)


@dataclass
class TopicInfo:
    """A topic of the bag: name, ``pkg/msg/Type``, message count, the publishers' QoS dicts."""

    name: str
    msgtype: str
    count: int
    offered_qos_profiles: list[dict]


@dataclass
class JointStateArrays:
    """All messages of a ``sensor_msgs/JointState`` topic as arrays.

    Attributes
    ----------
    t_ns : ndarray (N,)
        ``header.stamp`` of each message [ns].
    names : tuple of str
        Joint names (of the first message; columns of the arrays).
    position, velocity, effort : ndarray (N, n)
        Values; rows whose message left the field empty are NaN.
    log_time_ns : ndarray (N,)
        The bag's log (receive) time of each message [ns].
    """

    t_ns: np.ndarray
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    log_time_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class McapFile:
    """One validated MCAP file open for reading: ``summary`` (schemas, channels) and its ``statistics``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fh: IO[bytes] = open(path, "rb")
        except OSError as exc:
            raise BagFormatError(f"cannot open bag file {path}: {exc}") from None
        try:
            self.summary, self.statistics = self._validate()
        except BaseException:
            self._fh.close()
            raise

    def _fail(self, what: str) -> BagFormatError:
        return BagFormatError(f"bag file {self.path} is {what}")

    def _validate(self) -> tuple[Summary, Statistics]:
        fh = self._fh
        size = fh.seek(0, io.SEEK_END)
        if size < 2 * len(MAGIC) + _FOOTER.size:
            raise self._fail(f"truncated: {size} bytes is too short for an MCAP file")
        fh.seek(0)
        if fh.read(len(MAGIC)) != MAGIC:
            raise self._fail("not an MCAP file (bad magic at the start)")
        fh.seek(size - _TAIL)
        tail = fh.read(_TAIL)
        if tail[-len(MAGIC):] != MAGIC:
            raise self._fail("truncated or unfinished (no MCAP magic at the end; run bag_reindex on the bag directory)")
        opcode, length, summary_start, summary_offset_start, crc = _FOOTER.unpack(tail[: _FOOTER.size])
        if opcode != 0x02 or length != 20:
            raise self._fail("corrupt (bad footer record)")
        end = size - _TAIL
        if summary_start == 0 or not len(MAGIC) < summary_start <= end or summary_offset_start > end:
            raise self._fail(f"corrupt or unfinished (summary_start={summary_start}, file size {size})")
        if crc:
            fh.seek(summary_start)
            body = fh.read(end - summary_start)
            actual = zlib.crc32(tail[:-len(MAGIC) - 4], zlib.crc32(body))
            if actual != crc:
                raise self._fail(f"corrupt (summary CRC {actual:#010x} != {crc:#010x})")
        try:
            fh.seek(0)
            self._reader = SeekingReader(fh, validate_crcs=True, record_size_limit=size)
            summary = self._reader.get_summary()
        except BagError:
            raise
        except Exception as exc:  # mcap raises many types on garbage
            raise self._fail(f"corrupt (summary unreadable: {type(exc).__name__}: {exc})") from None
        if summary is None or summary.statistics is None:
            raise self._fail("missing its summary or statistics")
        statistics = summary.statistics
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset < len(MAGIC) or ci.chunk_start_offset + ci.chunk_length > summary_start:
                raise self._fail(f"corrupt (chunk at {ci.chunk_start_offset}+{ci.chunk_length} beyond the data section)")
        for ch in summary.channels.values():
            if ch.schema_id not in summary.schemas:
                raise self._fail(f"corrupt (channel {ch.topic!r} refers to missing schema {ch.schema_id})")
        return summary, statistics

    def channel_counts(self) -> dict[str, int]:
        """Message count per topic from the statistics record."""
        out: dict[str, int] = {}
        stats = self.statistics
        for cid, ch in self.summary.channels.items():
            out[ch.topic] = out.get(ch.topic, 0) + int(stats.channel_message_counts.get(cid, 0))
        return out

    def iter_raw(self, topics: set[str] | None) -> Iterator[tuple[int, str, bytes, int]]:
        """``(log_time_ns, topic, cdr, publish_time_ns)`` in log-time order."""
        try:
            for _schema, channel, msg in self._reader.iter_messages(topics=topics, log_time_order=True):
                yield msg.log_time, channel.topic, msg.data, msg.publish_time
        except BagError:
            raise
        except Exception as exc:
            raise self._fail(f"corrupt (while reading messages: {type(exc).__name__}: {exc})") from None

    def close(self) -> None:
        self._fh.close()


def _message_class(msgtype: str) -> type:
    pkg, ns, name = normalize_msgtype(msgtype).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError) as exc:
        raise BagTopicError(f"message type {msgtype!r} is not importable as {pkg}.{ns}.{name}: {exc}") from None


class BagReader:
    """Open a rosbag2 bag directory (``metadata.yaml`` + its ``.mcap`` files) or a single ``.mcap``.

    Examples
    --------
    >>> with BagReader("run1") as bag:                                  # doctest: +SKIP
    ...     js = bag.joint_states("/joint_states")
    ...     for topic, msg, log_ns, pub_ns in bag.messages(["/clock"]):
    ...         ...
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._files: list[McapFile] = []
        self.custom_data: dict[str, str] = {}
        """``custom_data`` of ``metadata.yaml`` (empty for a single file)."""
        try:
            if self.path.is_dir():
                self.topics = self._open_directory()
            elif self.path.is_file():
                self._files.append(McapFile(self.path))
                self.topics = self._topics_from_files()
            else:
                raise BagFormatError(f"bag {self.path} does not exist")
        except BaseException:
            self.close()
            raise

    def _open_directory(self) -> dict[str, TopicInfo]:
        meta_path = self.path / "metadata.yaml"
        if not meta_path.is_file():
            raise BagFormatError(
                f"bag directory {self.path} has no metadata.yaml (writer killed before close? run: bag_reindex {self.path})")
        try:
            info = yaml.safe_load(meta_path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            version = int(info["version"])
            if info["storage_identifier"] != "mcap":
                raise BagFormatError(f"{meta_path}: storage {info['storage_identifier']!r} is not 'mcap'")
            if info.get("compression_mode", "") not in ("", "none", "None", None):
                raise BagFormatError(f"{meta_path}: compression_mode {info['compression_mode']!r} is not supported")
            rel = [str(p) for p in info["relative_file_paths"]]
            custom = info.get("custom_data") or {}
            if not isinstance(custom, dict):
                raise BagFormatError(f"{meta_path}: custom_data must be a mapping, got {custom!r}")
            self.custom_data = {str(k): str(v) for k, v in custom.items()}
            topics: dict[str, TopicInfo] = {}
            for entry in info["topics_with_message_count"]:
                tm = entry["topic_metadata"]
                if tm.get("serialization_format", "cdr") != "cdr":
                    raise BagFormatError(f"{meta_path}: topic {tm['name']!r} is not CDR")
                topics[tm["name"]] = TopicInfo(
                    tm["name"], normalize_msgtype(tm["type"]), int(entry["message_count"]),
                    parse_qos_profiles(tm.get("offered_qos_profiles")))
        except BagError as exc:
            raise BagFormatError(f"{meta_path}: {exc}") from None
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
            raise BagFormatError(f"{meta_path} is not valid rosbag2 metadata: {type(exc).__name__}: {exc}") from None
        if version > 9:
            raise BagFormatError(f"{meta_path}: version {version} is newer than 9")
        for name in rel:
            p = self.path / Path(name).name
            if not p.is_file():
                raise BagFormatError(f"bag file {p} listed in {meta_path} is missing")
            self._files.append(McapFile(p))
        counts: dict[str, int] = {}
        for f in self._files:
            for topic, n in f.channel_counts().items():
                counts[topic] = counts.get(topic, 0) + n
        for t in topics.values():
            if counts.get(t.name, 0) != t.count:
                raise BagFormatError(
                    f"bag {self.path}: metadata.yaml says {t.count} messages on {t.name!r}, the files hold {counts.get(t.name, 0)}")
        return topics

    @property
    def recovered(self) -> str:
        """How ``bag_reindex`` recovered this bag (its note in ``metadata.yaml``), ``""`` if it did not."""
        return self.custom_data.get(RECOVERED_KEY, "")

    def _topics_from_files(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for f in self._files:
            counts = f.channel_counts()
            for ch in f.summary.channels.values():
                if ch.message_encoding != "cdr":
                    raise BagFormatError(f"bag file {f.path}: channel {ch.topic!r} is {ch.message_encoding!r}, not cdr")
                if ch.topic not in topics:
                    try:
                        qos = parse_qos_profiles(ch.metadata.get("offered_qos_profiles"))
                    except BagError as exc:
                        raise BagFormatError(f"bag file {f.path}: topic {ch.topic!r}: {exc}") from None
                    msgtype = normalize_msgtype(f.summary.schemas[ch.schema_id].name)
                    topics[ch.topic] = TopicInfo(ch.topic, msgtype, 0, qos)
            for topic, n in counts.items():
                topics[topic].count += n
        return topics

    # -- public API -------------------------------------------------------------------------------
    @overload
    def messages(self, topics: Iterable[str] | None = None, *, raw: Literal[False] = False,
                 joint_state_views: bool = False) -> Iterator[tuple[str, Any, int, int]]: ...

    @overload
    def messages(self, topics: Iterable[str] | None = None, *, raw: Literal[True],
                 joint_state_views: bool = False) -> Iterator[tuple[str, bytes, int, int]]: ...

    def messages(
        self, topics: Iterable[str] | None = None, *, raw: bool = False, joint_state_views: bool = False,
    ) -> Iterator[tuple[str, Any, int, int]]:
        """Yield ``(topic, message or CDR bytes, log_time_ns, publish_time_ns)`` in log-time order.

        The message is an instance of the topic's generated ROS class (typed ``Any``: the generated
        classes ship no type information); with ``raw=True`` it is the CDR ``bytes``. With
        ``joint_state_views=True`` a ``sensor_msgs/JointState`` comes as a
        :class:`~gpc_msgs_py.cdr.JointStateView` (the same fields, numpy arrays), decoded without rclpy.

        Split files are merged by log time (ties keep file order).
        """
        wanted: set[str] | None = None
        if topics is not None:
            wanted = set([topics] if isinstance(topics, str) else topics)
            unknown = sorted(wanted - set(self.topics))
            if unknown:
                raise BagTopicError(f"bag {self.path} has no topics {unknown}; it has {sorted(self.topics)}")
        streams = [f.iter_raw(wanted) for f in self._files]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda m: m[0])
        if raw:
            for log_ns, topic, data, pub_ns in merged:
                yield topic, data, log_ns, pub_ns
            return
        from rclpy.serialization import deserialize_message

        chosen = [name for name in self.topics if wanted is None or name in wanted]
        views = {name: JointStateDecoder().decode for name in chosen
                 if joint_state_views and self.topics[name].msgtype == JOINT_STATE_TYPE}
        classes = {name: _message_class(self.topics[name].msgtype) for name in chosen if name not in views}
        for log_ns, topic, data, pub_ns in merged:
            try:
                view = views.get(topic)
                msg = deserialize_message(data, classes[topic]) if view is None else view(data)
            except Exception as exc:
                raise BagFormatError(f"bag {self.path}: message on {topic!r} at log time {log_ns} does not deserialise: {exc}") from None
            yield topic, msg, log_ns, pub_ns

    def joint_states(self, topic: str, *, skip_mismatched: bool = False) -> JointStateArrays:
        """All ``sensor_msgs/JointState`` messages of ``topic`` as arrays (see :class:`JointStateArrays`).

        The joint names of the first message define the columns. A later message with other names, or
        with a non-empty field whose length differs, raises :class:`BagTopicError`; with
        ``skip_mismatched=True`` it is skipped instead. Empty fields give NaN rows.
        """
        info = self.topics.get(topic)
        if info is None:
            raise BagTopicError(f"bag {self.path} has no topic {topic!r}; it has {sorted(self.topics)}")
        if info.msgtype != JOINT_STATE_TYPE:
            raise BagTopicError(f"topic {topic!r} is {info.msgtype!r}, not {JOINT_STATE_TYPE!r}")
        names: tuple[str, ...] | None = None
        t_ns: list[int] = []
        log_ns: list[int] = []
        rows: dict[str, list[Any]] = {"position": [], "velocity": [], "effort": []}
        for k, (_t, msg, log, _pub) in enumerate(self.messages([topic], joint_state_views=True)):
            msg_names = tuple(msg.name)
            if names is None:
                names = msg_names
            n = len(names)
            bad = msg_names != names or any(len(getattr(msg, f)) not in (0, n) for f in rows)
            if bad:
                if skip_mismatched:
                    continue
                raise BagTopicError(
                    f"message #{k} on {topic!r} has names {list(msg_names)} / lengths "
                    f"{[len(getattr(msg, f)) for f in rows]}, expected {list(names)} (pass skip_mismatched=True to skip)")
            t_ns.append(stamp_to_ns(msg.header.stamp))
            log_ns.append(log)
            for f, rowlist in rows.items():
                values = getattr(msg, f)
                rowlist.append(np.asarray(values, dtype=float) if len(values) else np.full(n, np.nan))
        names = names or ()
        n = len(names)

        def stack(rowlist: list[Any]) -> np.ndarray:
            return np.vstack(rowlist) if rowlist else np.zeros((0, n))

        return JointStateArrays(
            t_ns=np.asarray(t_ns, dtype=np.int64), names=names,
            position=stack(rows["position"]), velocity=stack(rows["velocity"]), effort=stack(rows["effort"]),
            log_time_ns=np.asarray(log_ns, dtype=np.int64),
        )

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
