"""``pidrone play LOG --start S --duration D`` (``rosbag play -s S -u D``) publishes only the
events from S seconds into the log, for D seconds; a part with no event is refused in one line
that says how long the log is."""

from __future__ import annotations

from pathlib import Path

import pytest

from pidrone.interfaces import codec, range_t
from pidrone.interfaces.eventlog import EventLogWriter
from pidrone.services.tools.play import window
from tests.support.processes import Processes, bad_log_lines

pytestmark = pytest.mark.zenoh

START_US = 5_000_000


def write_log(path: Path, drone: str) -> None:
    """A range reading every 0.5 s for 10 s; reading k is k/10 m, so a value names its time."""
    with EventLogWriter(path) as log:
        for k in range(20):
            msg = range_t()
            msg.header.utime, msg.header.seq = START_US + k * 500_000, k
            msg.range, msg.min_range, msg.max_range = k / 10, 0.0, 3.0
            log.write(msg.header.utime, f"pidrone/{drone}/sensor/range", codec.encode(msg))


def test_play_publishes_only_the_part_asked_for(
    procs: Processes, drone: str, tmp_path: Path
) -> None:
    log_path = tmp_path / "flight.lcmlog"
    write_log(log_path, drone)
    echo = procs.cli("echo", "sensor/range", "--field", "range", "-n", "6", name="echo")
    echo.wait_running()
    player = procs.cli(
        "play", str(log_path), "--start", "2", "--duration", "3", "--speed", "0", name="play"
    )
    player.finish(timeout=30.0)
    echo.finish(timeout=15.0)
    # readings at 2.0, 2.5, ... 4.5 s into the log: [2, 5) s
    assert [float(line) for line in echo.stdout().splitlines()] == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert "playing 6 events from 2 s into the log, for 3 s" in player.stderr()
    assert "played 6 of 6 events" in player.stderr()


def test_a_part_beyond_the_log_is_refused(procs: Processes, drone: str, tmp_path: Path) -> None:
    log_path = tmp_path / "flight.lcmlog"
    write_log(log_path, drone)
    player = procs.cli("play", str(log_path), "--start", "30", name="play")
    assert player.wait_exit(20.0) == 2, player.describe()
    (error,) = bad_log_lines(player.stderr())
    assert "--start 30 leaves no event: the log's events span 9.500 s" in error
    bad = procs.cli("play", str(log_path), "--duration", "-1", name="bad")
    assert bad.wait_exit(20.0) == 2
    assert "--duration must be a number of seconds > 0" in bad.stderr()


def test_the_window_is_half_open_and_counts_from_the_first_event() -> None:
    events = [(1_000_000 + k * 100_000, "k", b"") for k in range(10)]  # 0.0 .. 0.9 s
    assert [e[0] for e in window(events, 0.2, 0.3)] == [1_200_000, 1_300_000, 1_400_000]
    assert len(window(events, 0.0, None)) == 10
    assert len(window(events, 0.85, None)) == 1
