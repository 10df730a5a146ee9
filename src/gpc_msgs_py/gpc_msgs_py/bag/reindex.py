"""Rebuild ``metadata.yaml`` of a bag whose writer died before close, like ``ros2 bag reindex``.

A killed writer leaves ``<dir>_<k>.mcap`` files without summary or footer and no ``metadata.yaml``.
For each file that does not pass the reader's checks, every record that reached disk is read in
order until the first truncated or corrupt one (chunk CRCs checked); the messages recovered are
written to a finished MCAP file (same compression, schemas and channels as found) that replaces
the damaged one, so that readers needing a summary (``rosbags``, ``ros2 bag play``) open it. Then
``metadata.yaml`` is written from all files. Finished files are left untouched. A bag that needed
recovery is marked in ``metadata.yaml``'s ``custom_data`` (key
:data:`gpc_msgs_py.bag.writer.RECOVERED_KEY`), so that a report on it can say the run was recovered.

A failure to write (a full disk) removes the temporary file and leaves the damaged file and any
``metadata.yaml`` as they were: free space and run it again.

CLI: ``bag_reindex BAGDIR`` (exit 0, prints the summary; exit 1 with a one-line message on error,
e.g. "no space left on device writing …").
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

import yaml

from gpc_msgs_py.bag.errors import BagError, BagFormatError, BagWriteError
from gpc_msgs_py.bag.qos import parse_qos_profiles
from gpc_msgs_py.bag.reader import McapFile
from gpc_msgs_py.bag.schema import normalize_msgtype
from gpc_msgs_py.bag.writer import (
    METADATA_FILE, RECOVERED_KEY, FileRecord, McapFileWriter, TopicRecord, build_metadata, write_metadata_yaml,
)

_INDEX_RE = re.compile(r"_(\d+)\.mcap$")


@dataclass
class _Recovered:
    file: FileRecord
    topics: list[TopicRecord] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    dropped_tail: bool = False


def _bag_files(bag_dir: Path) -> list[Path]:
    files = [p for p in bag_dir.iterdir() if p.is_file() and p.suffix == ".mcap"]

    def key(p: Path) -> tuple[int, str]:
        m = _INDEX_RE.search(p.name)
        return (int(m.group(1)) if m else 1 << 62, p.name)

    return sorted(files, key=key)


def _topic_of(channel: Channel, schema: Schema | None, where: Path) -> TopicRecord:
    if schema is None:
        raise BagFormatError(f"{where}: channel {channel.topic!r} has no schema")
    try:
        qos = parse_qos_profiles(channel.metadata.get("offered_qos_profiles"))
    except BagError as exc:
        raise BagFormatError(f"{where}: topic {channel.topic!r}: {exc}") from None
    return TopicRecord(channel.topic, normalize_msgtype(schema.name), qos, channel.metadata.get("topic_type_hash", ""))


def _from_finished(f: McapFile) -> _Recovered:
    s = f.summary
    stats = f.statistics
    rec = _Recovered(FileRecord(f.path.name))
    if stats.message_count:
        rec.file.start_ns, rec.file.end_ns = stats.message_start_time, stats.message_end_time
    rec.file.count = stats.message_count
    for cid, ch in s.channels.items():
        rec.topics.append(_topic_of(ch, s.schemas.get(ch.schema_id), f.path))
        rec.counts[ch.topic] = rec.counts.get(ch.topic, 0) + int(stats.channel_message_counts.get(cid, 0))
    return rec


def _recover(path: Path) -> _Recovered:
    """Copy every readable message of an unfinished file into a finished one that replaces it.

    Reading stops at the first truncated or corrupt record (the tail is dropped). A write error
    (:class:`BagWriteError`, e.g. a full disk) removes the temporary copy and leaves ``path`` as it was.
    """
    tmp = path.with_name(f".{path.name}.reindex")
    tmp.unlink(missing_ok=True)
    rec = _Recovered(FileRecord(path.name))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    by_topic: dict[str, TopicRecord] = {}
    out: McapFileWriter | None = None
    size = path.stat().st_size

    def writer(compression: str | None) -> McapFileWriter:
        nonlocal out
        if out is None:
            out = McapFileWriter(tmp, compression, 1 << 20)
        return out

    def handle(record: object) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
            if record.topic not in by_topic:
                topic = _topic_of(record, schemas.get(record.schema_id), path)
                by_topic[record.topic] = topic
                rec.topics.append(topic)
                schema = schemas[record.schema_id]
                writer(None).add_topic(topic, (schema.encoding, schema.data))
        elif isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None:
                raise BagFormatError(f"{path}: message on unknown channel {record.channel_id}")
            w = writer(None)
            w.mcap.add_message(w.channels[ch.topic], record.log_time, record.data, record.publish_time, record.sequence)
            rec.file.add(record.log_time)
            rec.counts[ch.topic] = rec.counts.get(ch.topic, 0) + 1

    try:
        with open(path, "rb") as fh:
            reader = StreamReader(fh, skip_magic=False, emit_chunks=True, record_size_limit=max(size, 1))
            records = reader.records
            try:
                while True:
                    try:
                        record = next(records)
                    except StopIteration:
                        break
                    if isinstance(record, Chunk):
                        inner = list(breakup_chunk(record, validate_crc=True))
                        writer(record.compression or None)
                        for r in inner:
                            handle(r)
                    elif isinstance(record, (Schema, Channel, Message)):
                        handle(record)
            except (BagWriteError, OSError):
                raise
            except Exception:  # truncated or corrupt tail (mcap raises many types): keep everything before it
                rec.dropped_tail = True
        writer(None).close(build_metadata(rec.topics, [rec.file]))
        os.replace(tmp, path)
    except BaseException as exc:
        if out is not None:
            out.abandon()
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise BagFormatError(f"cannot read {path}: {(exc.strerror or type(exc).__name__).lower()}") from None
        raise
    return rec


def _previous_custom_data(bag_dir: Path) -> dict[str, str] | None:
    """``custom_data`` of a readable ``metadata.yaml`` (``{}`` when it has none), ``None`` when there is none."""
    try:
        info = yaml.safe_load((bag_dir / METADATA_FILE).read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        custom = info.get("custom_data") or {}
        return {str(k): str(v) for k, v in dict(custom).items()}
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError):
        return None


def reindex(path: str | Path) -> Path:
    """Recover the ``.mcap`` files of bag directory ``path`` and (re)write its ``metadata.yaml``.

    Returns the path of the new ``metadata.yaml``. Raises :class:`BagFormatError` when the directory
    holds no ``.mcap`` file or a file has no readable header.
    """
    bag_dir = Path(path)
    if not bag_dir.is_dir():
        raise BagFormatError(f"bag directory {bag_dir} does not exist")
    paths = _bag_files(bag_dir)
    if not paths:
        raise BagFormatError(f"bag directory {bag_dir} holds no .mcap file")
    custom = _previous_custom_data(bag_dir)
    needed = custom is None
    fixed: list[str] = []
    recovered: list[_Recovered] = []
    for p in paths:
        try:
            f = McapFile(p)
        except BagFormatError:
            with open(p, "rb") as fh:
                if fh.read(8) != b"\x89MCAP0\r\n":
                    raise BagFormatError(f"{p} is not an MCAP file (bad magic); cannot reindex it") from None
            rec = _recover(p)
            recovered.append(rec)
            fixed.append(p.name + (" (its unfinished tail was dropped)" if rec.dropped_tail else ""))
            needed = True
        else:
            try:
                recovered.append(_from_finished(f))
            finally:
                f.close()
    topics: dict[str, TopicRecord] = {}
    for r in recovered:
        for t in r.topics:
            known = topics.setdefault(t.name, TopicRecord(t.name, t.msgtype, t.offered_qos_profiles, t.type_description_hash))
            if known.msgtype != t.msgtype:
                raise BagFormatError(f"topic {t.name!r} is {known.msgtype!r} in one file and {t.msgtype!r} in another")
        for name, n in r.counts.items():
            topics[name].count += n
    custom = dict(custom or {})
    if needed:
        note = "bag_reindex rebuilt metadata.yaml (the writer did not close the bag)"
        custom[RECOVERED_KEY] = note + (f"; recovered {', '.join(fixed)}" if fixed else "")
    return write_metadata_yaml(bag_dir, build_metadata(list(topics.values()), [r.file for r in recovered], custom))


def main(argv: Sequence[str] | None = None) -> int:
    """``bag_reindex BAGDIR``: recover a bag directory whose writer was killed."""
    parser = argparse.ArgumentParser(prog="bag_reindex", description=__doc__.splitlines()[0])
    parser.add_argument("bag_dir", help="rosbag2 MCAP bag directory")
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        meta = reindex(args.bag_dir)
        from gpc_msgs_py.bag.reader import BagReader

        with BagReader(args.bag_dir) as bag:
            total = sum(t.count for t in bag.topics.values())
            print(f"reindexed {args.bag_dir}: {total} messages on {len(bag.topics)} topics -> {meta}")
            for t in bag.topics.values():
                print(f"  {t.name} ({t.msgtype}): {t.count}")
    except BagError as exc:
        print(f"bag_reindex: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"bag_reindex: {args.bag_dir}: {(exc.strerror or type(exc).__name__).lower()}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
