"""A full disk under the bag writer and under ``bag_reindex``: a clear error, nothing half-replaced.

On a real tmpfs of a few hundred kB (:mod:`small_fs`; skipped without root): the writer stops at
the first ENOSPC with "no space left on device", refuses further writes, leaves the unfinished
file for ``bag_reindex``; ``bag_reindex`` on the still-full disk exits 1 saying so, removes its
temporary copy and leaves the damaged file byte for byte; once there is room it recovers every
chunk that reached the disk and marks the bag as recovered.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from gpc_msgs_py.bag import BagReader, BagWriteError, BagWriter, reindex
from gpc_msgs_py.bag.reindex import main as reindex_main
from small_fs import fill, resize, small_filesystem
from test_bag_roundtrip import TOPICS, exact_cdr, sample_messages

FS_BYTES = 256 * 1024
CHUNK_BYTES = 8 * 1024


def write_until_full(bag_dir: Path) -> tuple[BagWriter, int]:
    """Write rounds of messages until the disk is full; return the writer and the messages accepted."""
    bag = BagWriter(bag_dir, chunk_size=CHUNK_BYTES)
    for name, msgtype in TOPICS.items():
        bag.add_topic(name, msgtype)
    with pytest.raises(BagWriteError, match="no space left on device writing") as info:
        for k in range(1_000_000):
            for topic, msg in sample_messages(k).items():
                bag.write(topic, exact_cdr(msg), 10**9 + k * 10**6)
    assert info.value.disk_full
    return bag, bag.message_count


def test_writer_stops_at_a_full_disk_and_reindex_recovers_once_there_is_room(tmp_path: Path,
                                                                              capsys: pytest.CaptureFixture[str]) -> None:
    with small_filesystem(tmp_path / "fs", FS_BYTES) as fs:
        bag_dir = fs / "bag"
        bag, accepted = write_until_full(bag_dir)
        assert bag.failed is not None and accepted > 0
        with pytest.raises(BagWriteError, match="stopped writing after: no space left on device"):
            bag.write(next(iter(TOPICS)), exact_cdr(sample_messages(0)[next(iter(TOPICS))]), 10**9)
        with pytest.raises(BagWriteError, match="stopped writing"):
            bag.flush()
        bag.close()  # closes the file only: nothing more can be written
        assert not (bag_dir / "metadata.yaml").exists()
        damaged = bag_dir / "bag_0.mcap"
        before = damaged.read_bytes()

        fill(fs)  # whatever room the writer's failed chunk left
        with pytest.raises(BagWriteError, match="no space left on device writing .*bag_0.mcap.reindex"):
            reindex(bag_dir)
        assert reindex_main([str(bag_dir)]) == 1
        err = capsys.readouterr().err
        assert "no space left on device" in err and "already exists" not in err and "Traceback" not in err
        assert sorted(p.name for p in bag_dir.iterdir()) == ["bag_0.mcap"], "a temporary file was left behind"
        assert damaged.read_bytes() == before

        resize(fs, 4 * FS_BYTES)
        assert reindex_main([str(bag_dir)]) == 0
        with BagReader(bag_dir) as reader:
            recovered = sum(t.count for t in reader.topics.values())
            assert reader.recovered.startswith("bag_reindex rebuilt metadata.yaml")
            assert "bag_0.mcap (its unfinished tail was dropped)" in reader.recovered
        # Every chunk that reached the disk: the last one may have gone out whole before its index
        # records failed (then it holds the message whose write raised), or it is dropped.
        per_chunk = CHUNK_BYTES * accepted // FS_BYTES + 1
        assert accepted - 2 * per_chunk <= recovered <= accepted + 1, (recovered, accepted, per_chunk)
