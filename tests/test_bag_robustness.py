"""Truncated, corrupted and half-written bags: clear BagError (never a hang, never wrong data), reindex recovers."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from gpc_msgs_py.bag import BagError, BagFormatError, BagReader, BagWriter, reindex
from gpc_msgs_py.bag.reindex import main as reindex_main
from gpc_msgs_py.bag.writer import RECOVERED_KEY
from gpc_msgs_py.contract import CLOCK_TOPIC
from test_bag_roundtrip import TOPICS, exact_cdr, sample_messages, write_bag


def read_all(path: Path) -> list:
    with BagReader(path) as reader:
        return [(t, bytes(m), lg, pb) for t, m, lg, pb in reader.messages(raw=True)]


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("good") / "good"
    write_bag(path, 20, compression="zstd", chunk_size=1500)
    return path, read_all(path)


def copy_bag(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("fraction", [0.0, 0.001, 0.1, 0.35, 0.5, 0.75, 0.95, 0.999])
def test_truncated_file_gives_bag_format_error(good_bag: tuple[Path, list], tmp_path: Path, fraction: float) -> None:
    bag = copy_bag(good_bag[0], tmp_path / "good")
    f = bag / "good_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(BagFormatError, match="good_0.mcap is"):
        read_all(bag)


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.2, 0.4, 0.6, 0.8, 0.9, 0.97, 0.99, 0.9999])
def test_corrupted_byte_gives_bag_error_or_the_same_data(good_bag: tuple[Path, list], tmp_path: Path, fraction: float) -> None:
    bag = copy_bag(good_bag[0], tmp_path / "good")
    f = bag / "good_0.mcap"
    data = bytearray(f.read_bytes())
    data[int((len(data) - 1) * fraction)] ^= 0xFF
    f.write_bytes(bytes(data))
    try:
        got = read_all(bag)
    except BagError:
        return
    assert got == good_bag[1]  # the byte was in a part nothing depends on (e.g. the library string)


@pytest.mark.parametrize("where", ["start magic", "end magic", "summary", "chunk data"])
def test_corruption_at_structural_points_is_detected(good_bag: tuple[Path, list], tmp_path: Path, where: str) -> None:
    from mcap.reader import make_reader

    bag = copy_bag(good_bag[0], tmp_path / "good")
    f = bag / "good_0.mcap"
    data = bytearray(f.read_bytes())
    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()
    ci = summary.chunk_indexes[1]
    offset = {"start magic": 1, "end magic": len(data) - 3,
              "summary": ci.chunk_start_offset + ci.chunk_length + ci.message_index_length + 200,
              "chunk data": ci.chunk_start_offset + ci.chunk_length - 5}[where]
    data[offset] ^= 0x5A
    f.write_bytes(bytes(data))
    with pytest.raises(BagFormatError, match="good_0.mcap"):
        read_all(bag)


@pytest.mark.parametrize("damage, match", [
    ("no_metadata", "has no metadata.yaml .* run: bag_reindex"),
    ("missing_file", "listed in .* is missing"),
    ("bad_yaml", "not valid rosbag2 metadata"),
    ("wrong_count", "says 999 messages on"),
    ("nothing", "does not exist"),
])
def test_bad_directories_give_clear_errors(good_bag: tuple[Path, list], tmp_path: Path, damage: str, match: str) -> None:
    bag = copy_bag(good_bag[0], tmp_path / "good")
    meta = bag / "metadata.yaml"
    if damage == "no_metadata":
        meta.unlink()
    elif damage == "missing_file":
        (bag / "good_0.mcap").unlink()
    elif damage == "bad_yaml":
        meta.write_text("rosbag2_bagfile_information: {version: 9}\n")
    elif damage == "wrong_count":
        info = yaml.safe_load(meta.read_text())
        info["rosbag2_bagfile_information"]["topics_with_message_count"][0]["message_count"] = 999
        meta.write_text(yaml.safe_dump(info))
    else:
        bag = tmp_path / "nothing"
    with pytest.raises(BagFormatError, match=match):
        BagReader(bag)


def write_unfinished(path: Path, rounds: int, flush_every: int) -> int:
    """Write like a recorder that gets killed: flush chunks, then copy the file before close.

    Returns how many messages had reached the file (flushed) when it was copied.
    """
    work = path.parent / f"{path.name}.live"
    bag = BagWriter(work, compression="lz4", chunk_size=1 << 20)
    for name, msgtype in TOPICS.items():
        bag.add_topic(name, msgtype)
    flushed = 0
    for k in range(rounds):
        for topic, msg in sample_messages(k).items():
            bag.write(topic, exact_cdr(msg), 10**9 + k * 10**6)
        if (k + 1) % flush_every == 0:
            bag.flush()
            flushed = bag.message_count
    path.mkdir()
    shutil.copy(work / f"{work.name}_0.mcap", path / f"{path.name}_0.mcap")  # the writer never closed
    bag.close()
    return flushed


def test_reindex_recovers_an_unfinished_bag_that_rosbags_then_reads(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "crashed"
    flushed = write_unfinished(bag, rounds=23, flush_every=5)
    assert flushed == 20 * len(TOPICS)
    with pytest.raises(BagFormatError, match="no metadata.yaml"):
        BagReader(bag)
    assert reindex_main([str(bag)]) == 0
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        msgs = [(c.topic, store.deserialize_cdr(raw, c.msgtype)) for c, _t, raw in reader.messages()]
    assert len(msgs) == flushed
    assert sum(1 for t, _m in msgs if t == CLOCK_TOPIC) == 20
    with BagReader(bag) as reader:
        assert {t.name: t.count for t in reader.topics.values()} == {t: 20 for t in TOPICS}


@pytest.mark.parametrize("cut", [0.3, 0.6, 0.9])
def test_reindex_tolerates_a_truncated_tail(tmp_path: Path, cut: float) -> None:
    bag = tmp_path / "cut"
    write_unfinished(bag, rounds=30, flush_every=3)
    f = bag / "cut_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * cut)])
    reindex(bag)
    with BagReader(bag) as reader:
        counts = [t.count for t in reader.topics.values()]
        n = len(list(reader.messages()))
    assert 0 < n < 150 and sum(counts) == n
    assert n % len(TOPICS) == 0  # whole flushed rounds only: a chunk is recovered entirely or not at all


def test_reindex_rebuilds_metadata_of_a_finished_split_bag(good_bag: tuple[Path, list], tmp_path: Path) -> None:
    bag = tmp_path / "s"
    write_bag(bag, 20, split_size_bytes=2048, chunk_size=1024)
    original = yaml.safe_load((bag / "metadata.yaml").read_text())
    before = {p.name: p.read_bytes() for p in bag.glob("*.mcap")}
    (bag / "metadata.yaml").unlink()
    reindex(bag)
    rebuilt = yaml.safe_load((bag / "metadata.yaml").read_text())
    note = rebuilt["rosbag2_bagfile_information"].pop("custom_data")
    assert note == {RECOVERED_KEY: "bag_reindex rebuilt metadata.yaml (the writer did not close the bag)"}
    original["rosbag2_bagfile_information"].pop("custom_data")
    assert rebuilt == original
    assert {p.name: p.read_bytes() for p in bag.glob("*.mcap")} == before
    with BagReader(bag) as reader:
        assert reader.recovered == note[RECOVERED_KEY]
    reindex(bag)  # a second reindex keeps the mark
    with BagReader(bag) as reader:
        assert reader.recovered == note[RECOVERED_KEY]


def test_reindex_refuses_what_is_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    with pytest.raises(BagFormatError, match="holds no .mcap file"):
        reindex(tmp_path / "x")
    (tmp_path / "x" / "x_0.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(BagFormatError, match="bad magic"):
        reindex(tmp_path / "x")
    assert reindex_main([str(tmp_path / "nope")]) == 1
