"""Write rosbag2 (Jazzy) MCAP bags from CDR bytes, without rosbag2.

Layout (what ``ros2 bag record -s mcap`` produces): a bag directory ``<dir>`` holding
``<dir>_0.mcap``, ``<dir>_1.mcap`` (when split), and ``metadata.yaml`` (version 9) written at close.

Each MCAP file has profile ``ros2``; one ``ros2msg`` schema per type (see :mod:`.schema`); one ``cdr``
channel per topic with metadata ``offered_qos_profiles`` (YAML) and ``topic_type_hash``; messages with
``log_time`` = receive time, ``publish_time`` = send time, ``sequence`` 0; chunked (optionally zstd or
lz4 compressed) with message indexes; a metadata record ``rosbag2`` / ``serialized_metadata``; the
summary section (schemas, channels, chunk indexes, statistics, summary offsets).

Chunks go to the operating system as soon as they are complete (the file is written through, not
buffered), so memory stays bounded by one chunk and a killed writer loses at most the chunk in
progress: :func:`gpc_msgs_py.bag.reindex.reindex` recovers the rest.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Mapping, Sequence, cast

from mcap.writer import CompressionType, IndexType, Writer

from gpc_msgs_py.bag.errors import BagError, BagExistsError, BagTopicError, BagWriteError, write_error
from gpc_msgs_py.bag.qos import check_qos_dict, dump_qos_profiles, dump_yaml, make_qos_dict
from gpc_msgs_py.bag.schema import SCHEMA_ENCODING, message_definition, normalize_msgtype, type_hash

PROFILE = "ros2"
LIBRARY = "gpc_msgs_py.bag"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
METADATA_FILE = "metadata.yaml"
MIN_SPLIT_SIZE_BYTES = 1024
RECOVERED_KEY = "gpc_msgs_py.recovered"
"""``custom_data`` key of ``metadata.yaml`` that ``bag_reindex`` sets: how the bag was recovered."""
NO_MESSAGES_START_NS = 9223372036854775807
"""rosbag2 leaves ``starting_time`` at ``time_point::max()`` in a bag without messages."""

_COMPRESSION = {None: CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}


@dataclass
class TopicRecord:
    """One topic's rosbag2 metadata and its message count so far."""

    name: str
    msgtype: str
    offered_qos_profiles: list[dict[str, Any]]
    type_description_hash: str
    count: int = 0


@dataclass
class FileRecord:
    """One ``.mcap`` file's entry of ``metadata.yaml``: name, first/last log time, count."""

    path: str
    start_ns: int = NO_MESSAGES_START_NS
    end_ns: int = 0
    count: int = 0

    def add(self, t_ns: int) -> None:
        if t_ns < self.start_ns:
            self.start_ns = t_ns
        if t_ns > self.end_ns:
            self.end_ns = t_ns
        self.count += 1


def _duration(start_ns: int, end_ns: int, count: int) -> int:
    return max(0, end_ns - start_ns) if count else 0


def build_metadata(topics: Sequence[TopicRecord], files: Sequence[FileRecord],
                   custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9), every key present, in rosbag2's order.

    ``custom_data`` is rosbag2's free string-to-string map (``None`` is written as ``null``).
    """
    counted = [f for f in files if f.count]
    start = min((f.start_ns for f in counted), default=NO_MESSAGES_START_NS)
    end = max((f.end_ns for f in counted), default=0)
    total = sum(f.count for f in files)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": _duration(start, end, total)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": [dict(q) for q in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns},
                "duration": {"nanoseconds": _duration(f.start_ns, f.end_ns, f.count)},
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }


def write_metadata_yaml(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, fsync, rename).

    Raises :class:`BagWriteError` (the temporary file removed) when the disk is full or the
    write fails; an earlier ``metadata.yaml`` is then left as it was.
    """
    path = bag_dir / METADATA_FILE
    tmp = bag_dir / f".{METADATA_FILE}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(dump_yaml({"rosbag2_bagfile_information": dict(info)}))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_error(path, exc) from None
    return path


class WriteThroughFile:
    """A binary file whose every ``write`` reaches the OS at once (no user-space buffer)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fh = open(path, "xb", buffering=0)
        except FileExistsError:
            raise BagExistsError(f"bag file {path} already exists; refusing to overwrite it") from None
        except OSError as exc:
            raise write_error(path, exc) from None
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write all of ``data``; raise :class:`BagWriteError` if the OS refuses (e.g. a full disk)."""
        view = memoryview(data)
        try:
            while view.nbytes:
                n = self._fh.write(view)
                self._pos += n
                view = view[n:]
        except OSError as exc:
            raise write_error(self.path, exc) from None
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        try:
            os.fsync(self._fh.fileno())
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def close(self) -> None:
        self._fh.close()


class McapFileWriter:
    """One ``ros2``-profile MCAP file: schemas, channels, messages, rosbag2 record, summary."""

    def __init__(self, path: Path, compression: str | None, chunk_size: int) -> None:
        self.path = path
        self.stream = WriteThroughFile(path)
        self.compression = compression
        # Writer is typed for IO but calls only write, tell, flush and close; an io.RawIOBase would be
        # wrapped in a BufferedWriter, which would hold back the bytes this file writes through.
        self.mcap = Writer(
            cast(IO[bytes], self.stream), chunk_size=chunk_size, compression=_COMPRESSION[compression],
            index_types=IndexType.ALL, use_chunking=True, enable_crcs=True,
        )
        self.mcap.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def add_topic(self, topic: TopicRecord, schema: tuple[str, bytes] | None = None) -> int:
        """Register ``topic``; ``schema=(encoding, data)`` overrides the installed definition."""
        schema_id = self._schemas.get(topic.msgtype)
        if schema_id is None:
            encoding, data = schema or (SCHEMA_ENCODING, message_definition(topic.msgtype).encode("utf-8"))
            schema_id = self.mcap.register_schema(topic.msgtype, encoding, data)
            self._schemas[topic.msgtype] = schema_id
        cid = self.mcap.register_channel(
            topic.name, "cdr", schema_id,
            {"offered_qos_profiles": dump_qos_profiles(topic.offered_qos_profiles),
             "topic_type_hash": topic.type_description_hash},
        )
        self.channels[topic.name] = cid
        return cid

    def close(self, info: Mapping[str, Any]) -> None:
        """Write the rosbag2 metadata record and the summary, fsync and close (closed even on error)."""
        try:
            self.mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(dict(info))})
            self.mcap.finish()
            self.stream.fsync()
        finally:
            self.stream.close()

    def abandon(self) -> None:
        """Close the file as it is, unfinished (after a write error): ``bag_reindex`` recovers it."""
        self.stream.close()


class BagWriter:
    """Write a rosbag2 (Jazzy) MCAP bag directory from CDR messages.

    Parameters
    ----------
    path : str or Path
        The bag directory to create; it must not exist (bags are never overwritten).
    compression : {None, "zstd", "lz4"}
        MCAP chunk compression (rosbag2's storage-level compression; ``metadata.yaml`` then keeps
        ``compression_format: ""`` as rosbag2 does).
    chunk_size : int
        Uncompressed chunk size in bytes at which a chunk is finished and written.
    split_size_bytes, split_duration_s : optional
        Start a new file ``<dir>_<k+1>.mcap`` before a message when the current file has reached
        this size, or when the message is more than this log-time span after the file's first one.

    Examples
    --------
    >>> with BagWriter("run1", compression="zstd") as bag:          # doctest: +SKIP
    ...     bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    ...     bag.write("/joint_states", cdr, log_time_ns=t_ns)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str | None = None,
        chunk_size: int = 1 << 20,
        split_size_bytes: int | None = None,
        split_duration_s: float | None = None,
    ) -> None:
        if compression == "":
            compression = None
        if compression not in _COMPRESSION:
            raise BagError(f"compression={compression!r} must be None, 'zstd' or 'lz4'")
        if int(chunk_size) < 1:
            raise BagError(f"chunk_size={chunk_size} must be >= 1 byte")
        if split_size_bytes is not None and int(split_size_bytes) < MIN_SPLIT_SIZE_BYTES:
            raise BagError(f"split_size_bytes={split_size_bytes} must be >= {MIN_SPLIT_SIZE_BYTES}")
        if split_duration_s is not None and not float(split_duration_s) > 0.0:
            raise BagError(f"split_duration_s={split_duration_s} must be > 0")
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"bag directory {self.path} already exists; refusing to overwrite it")
        self._compression = compression
        self._chunk_size = int(chunk_size)
        self._split_size = int(split_size_bytes) if split_size_bytes is not None else None
        self._split_ns = int(round(float(split_duration_s) * 1e9)) if split_duration_s is not None else None
        try:
            self.path.mkdir(parents=True)
        except FileExistsError:
            raise BagExistsError(f"bag directory {self.path} already exists; refusing to overwrite it") from None
        self._topics: dict[str, TopicRecord] = {}
        self._files: list[FileRecord] = []
        self._closed = False
        self._failed: BagWriteError | None = None
        self._open_next_file()

    # -- public API -------------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicRecord]:
        """Registered topics by name, with their message counts so far."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return sum(f.count for f in self._files)

    @property
    def failed(self) -> BagWriteError | None:
        """The write error that stopped this writer (``None`` while it works).

        After a :class:`BagWriteError` (e.g. a full disk) the writer accepts nothing more: every
        call raises it again, and :meth:`close` only closes the file, which stays unfinished and
        without ``metadata.yaml`` until ``bag_reindex`` recovers what reached the disk.
        """
        return self._failed

    @property
    def files(self) -> list[Path]:
        """The ``.mcap`` files written so far, in order."""
        return [self.path / f.path for f in self._files]

    def add_topic(self, name: str, msgtype: str, offered_qos_profiles: list[dict] | None = None) -> None:
        """Register topic ``name`` of ``msgtype`` (``pkg/msg/Type``) with the publishers' QoS dicts.

        ``offered_qos_profiles=None`` records rosbag2's default profile (keep_last 10, reliable,
        volatile). Registering the same name again with the same type is a no-op.
        """
        self._check_open()
        if not isinstance(name, str) or not name.startswith("/"):
            raise BagTopicError(f"topic name {name!r} must be an absolute name starting with '/'")
        msgtype = normalize_msgtype(msgtype)
        known = self._topics.get(name)
        if known is not None:
            if known.msgtype != msgtype:
                raise BagTopicError(f"topic {name!r} is already registered as {known.msgtype!r}, not {msgtype!r}")
            return
        qos = [make_qos_dict()] if offered_qos_profiles is None else [check_qos_dict(q) for q in offered_qos_profiles]
        message_definition(msgtype)  # fail here, not half-way through a file
        topic = TopicRecord(name, msgtype, qos, type_hash(msgtype))
        self._file.add_topic(topic)
        self._topics[name] = topic

    def write(self, topic: str, cdr: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR message (encapsulation header included) to ``topic``."""
        try:
            record = self._topics[topic]
        except KeyError:
            self._check_open()
            raise BagTopicError(f"topic {topic!r} is not registered (add_topic first); known: {sorted(self._topics)}") from None
        if self._closed or self._failed is not None:
            self._check_open()
        if log_time_ns < 0:
            raise BagError(f"log_time_ns={log_time_ns} must be >= 0")
        stats = self._stats
        try:
            if stats.count and (
                (self._split_size is not None and self._file.stream.tell() >= self._split_size)
                or (self._split_ns is not None and log_time_ns - stats.start_ns > self._split_ns)
            ):
                self._split()
                stats = self._stats
            self._file.mcap.add_message(
                self._file.channels[topic], log_time_ns, cdr,
                log_time_ns if publish_time_ns is None else publish_time_ns, 0,
            )
        except BagWriteError as exc:
            self._failed = exc
            raise
        stats.add(log_time_ns)
        record.count += 1

    def flush(self) -> None:
        """Finish the chunk in progress now, so that it survives a crash (smaller chunks compress less)."""
        self._check_open()
        try:
            self._file.mcap.flush()
        except BagWriteError as exc:
            self._failed = exc
            raise

    def close(self) -> None:
        """Finish the last file (rosbag2 record, summary) and write ``metadata.yaml``. Idempotent.

        After a write error (:attr:`failed`) it only closes the file. Raises :class:`BagWriteError`
        when finishing fails (the file is closed; the bag then needs ``bag_reindex``).
        """
        if self._closed:
            return
        self._closed = True
        if self._failed is not None:
            self._file.abandon()
            return
        info = self.metadata()
        try:
            self._file.close(info)
            write_metadata_yaml(self.path, info)
        except BagWriteError as exc:
            self._failed = exc
            raise

    def metadata(self) -> dict[str, Any]:
        """The ``metadata.yaml`` mapping for what has been written so far."""
        return build_metadata(list(self._topics.values()), self._files)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._failed is not None:
            raise BagWriteError(f"bag {self.path} stopped writing after: {self._failed}", self._failed.errno)
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def _open_next_file(self) -> None:
        name = f"{self.path.name}_{len(self._files)}.mcap"
        self._file = McapFileWriter(self.path / name, self._compression, self._chunk_size)
        self._stats = FileRecord(name)
        self._files.append(self._stats)
        for topic in self._topics.values():
            self._file.add_topic(topic)

    def _split(self) -> None:
        self._file.close(self.metadata())
        self._open_next_file()
