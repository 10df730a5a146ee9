"""ROS domain reservation: exclusive while held, and a just-released domain is not handed out again."""
from __future__ import annotations

from pathlib import Path

from gpc_bringup.supervisor import reserve_domain


def test_held_domains_are_exclusive(tmp_path: Path) -> None:
    with reserve_domain(tmp_path) as a, reserve_domain(tmp_path) as b:
        assert a != b


def test_released_domain_cools_down(tmp_path: Path) -> None:
    # Back-to-back runs in one process must not share a domain: a SIGKILLed node's ghost endpoints
    # stay discovered for its lease and would cross-talk with the next run.
    seen = []
    for _ in range(5):
        with reserve_domain(tmp_path) as d:
            seen.append(d)
    assert len(set(seen)) == 5
    with reserve_domain(tmp_path, cooldown_s=0.0) as d:
        assert d == seen[0]  # without a cool-down the same order starts again


def test_domain_of_a_holder_that_died_is_used_last(tmp_path: Path) -> None:
    # A holder killed with SIGKILL releases its flock without marking the file: its ghosts may still
    # be discovered, and when it died is unknown, so its domain goes to the end of the order.
    with reserve_domain(tmp_path, cooldown_s=0.0) as first:
        assert (tmp_path / f"{first}.lock").read_text().startswith("held by pid")
    assert (tmp_path / f"{first}.lock").read_text() == "released\n"
    (tmp_path / f"{first}.lock").write_text("held by pid 999999\n")
    with reserve_domain(tmp_path, cooldown_s=0.0) as d:
        assert d != first
