"""``pidrone record`` and ``play`` without a bus: what the recorder writes reads back with the
project's log reader, and what the player publishes is what the log and its flags say."""

from __future__ import annotations

import argparse
import itertools
import logging
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, ReplayNode, decode, encode, imu_t, range_t
from pidrone.interfaces.eventlog import Event, EventLogWriter, read_events
from pidrone.interfaces.seq_gaps import LOSS_LOG_PERIOD_S
from pidrone.services.recorder import Player, Recorder, parse_remap, play_plan

KEYS = Keys("unit")
OTHER = Keys("other")


def range_event(utime: int, value: float, keys: Keys = KEYS) -> Event:
    msg = range_t()
    msg.header.utime, msg.header.seq = utime, utime // 1000
    msg.range, msg.max_range = value, 3.0
    return utime, keys.range, encode(msg)


def imu_event(utime: int, accel_z: float, keys: Keys = KEYS) -> Event:
    msg = imu_t()
    msg.header.utime = utime
    msg.linear_acceleration = [0.0, 0.0, accel_z]
    return utime, keys.imu, encode(msg)


def write_log(path: Path, events: list[Event]) -> Path:
    with EventLogWriter(path) as writer:
        for event in events:
            writer.write(*event)
    return path


# -- recording ---------------------------------------------------------------------------------
def test_what_the_recorder_writes_reads_back_with_the_log_reader(tmp_path: Path) -> None:
    events = [
        range_event(10_000, 0.5),
        imu_event(15_000, 0.25),
        (17_000, KEYS.state("ukf2d"), b"not recorded: another key"),
        range_event(20_000, 0.7, OTHER),  # another drone: not recorded either
        range_event(30_000, 0.9),
    ]
    node = ReplayNode(events, drone="unit")
    path = tmp_path / "flight.lcmlog"
    before_us = time.time_ns() // 1000
    recorder = Recorder(node, ["pidrone/unit/sensor/*"], path)
    node.spin()
    recorder.run()  # the replay is over: run() returns at once and closes the log
    after_us = time.time_ns() // 1000

    back = read_events(path)
    assert [(key, payload) for _, key, payload in back] == [
        (KEYS.range, events[0][2]),
        (KEYS.imu, events[1][2]),
        (KEYS.range, events[4][2]),
    ]
    assert [decode(p, range_t, k).range for _, k, p in back if k == KEYS.range] == [0.5, 0.9]
    stamps = [utime for utime, _, _ in back]
    assert stamps == sorted(stamps), "arrival times, in arrival order"
    assert before_us <= stamps[0] and stamps[-1] <= after_us  # µs of the wall clock
    assert recorder.writer.count == 3


def test_a_recording_with_a_duration_stops_by_itself(tmp_path: Path) -> None:
    node = ReplayNode([range_event(0, 0.5)], drone="unit")  # never spun: ok() stays True
    recorder = Recorder(node, [KEYS.range], tmp_path / "short.lcmlog", duration=0.1)
    start = time.monotonic()
    recorder.run()
    assert time.monotonic() - start < 5.0
    assert read_events(tmp_path / "short.lcmlog") == []  # closed, and a valid empty log


def test_the_recorder_refuses_to_overwrite_unless_asked(tmp_path: Path) -> None:
    path = write_log(tmp_path / "old.lcmlog", [range_event(1, 0.1)])
    node = ReplayNode([range_event(5, 0.5)], drone="unit")
    with pytest.raises(FileExistsError, match="--force"):
        Recorder(node, [KEYS.range], path)
    assert len(read_events(path)) == 1  # untouched
    recorder = Recorder(node, [KEYS.range], path, overwrite=True)
    node.spin()
    recorder.close()
    assert [payload for _, _, payload in read_events(path)] == [range_event(5, 0.5)[2]]


def sequence(count: int, missing: set[int], make: Callable[[int, float], Event]) -> list[Event]:
    """Readings of seq 0..count-1 every 10 ms, but for the ``missing`` seqs."""
    events = []
    for seq in range(count):
        utime, key, _ = make(10_000 * (seq + 1), 0.5)
        msg = range_t() if key.endswith("range") else imu_t()
        msg.header.utime, msg.header.seq = utime, seq
        if seq not in missing:
            events.append((utime, key, encode(msg)))
    return events


def record(tmp_path: Path, events: list[Event], clock: Callable[[], float]) -> Recorder:
    node = ReplayNode(events, drone="unit")
    recorder = Recorder(node, ["pidrone/unit/**"], tmp_path / "lossy.lcmlog", clock=clock)
    node.spin()
    recorder.close()
    return recorder


def test_the_recorder_says_what_was_lost_as_it_happens_and_at_the_end(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    events = sorted(sequence(20, set(), range_event) + sequence(20, {5, 12, 13}, imu_event))
    recorder = record(tmp_path, events, clock=lambda: 0.0)  # the clock stands still
    assert len(read_events(tmp_path / "lossy.lcmlog")) == 37  # everything that came is kept
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert lines == [
        f"lost 1 of 7 on {KEYS.imu}",  # when seq 6 came after 4; 12 and 13 within the period
        f"lost 3 of 20 on {KEYS.imu}",  # the summary
    ]
    assert recorder.summary() == [f"lost 3 of 20 on {KEYS.imu}"]
    assert (recorder.gaps[KEYS.imu].lost, recorder.gaps[KEYS.range].lost) == (3, 0)
    assert "none lost" not in caplog.text


def test_the_recorders_loss_lines_are_one_per_key_a_period(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    ticks = itertools.count(0.0, LOSS_LOG_PERIOD_S)  # each look at the clock: a period later
    events = sequence(30, {5, 12, 13, 20}, imu_event) + sequence(30, {3}, range_event)
    record(tmp_path, sorted(events), clock=lambda: next(ticks))
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert lines == [
        f"lost 1 of 5 on {KEYS.range}",
        f"lost 1 of 7 on {KEYS.imu}",
        f"lost 3 of 15 on {KEYS.imu}",
        f"lost 4 of 22 on {KEYS.imu}",
        f"lost 4 of 30 on {KEYS.imu}",  # the summary, keys in order
        f"lost 1 of 30 on {KEYS.range}",
    ]


def test_a_recording_without_losses_says_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    recorder = record(tmp_path, sequence(10, set(), range_event), clock=lambda: 0.0)
    assert recorder.summary() == []
    assert "none lost on the way (by header.seq)" in caplog.text
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_publisher_that_starts_over_is_no_loss_in_the_recording(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    first = sequence(10, set(), range_event)
    again = [(u + 200_000, k, p) for u, k, p in sequence(10, set(), range_event)]
    recorder = record(tmp_path, first + again, clock=lambda: 0.0)
    assert recorder.gaps[KEYS.range].lost == 0 and recorder.gaps[KEYS.range].restarts == 1
    assert recorder.summary() == [f"lost 0 of 20 on {KEYS.range} (1 publisher restart)"]


# -- playing -----------------------------------------------------------------------------------
def test_a_recording_plays_back_as_it_was_recorded(tmp_path: Path) -> None:
    events = [range_event(10_000, 0.5), imu_event(12_000, 0.1), range_event(30_000, 0.8)]
    path = tmp_path / "flight.lcmlog"
    source = ReplayNode(events, drone="unit")
    recorder = Recorder(source, ["pidrone/**"], path)
    source.spin()
    recorder.close()

    sink = ReplayNode([], drone="unit")
    player = Player(sink, path, speed=0.0)  # as fast as possible
    player.run()
    assert [(o.key, o.payload) for o in sink.outputs] == [(k, p) for _, k, p in events]
    assert player.published == 3


def test_the_player_refuses_bad_input(tmp_path: Path) -> None:
    node = ReplayNode([], drone="unit")
    with pytest.raises(ValueError, match="speed"):
        Player(node, write_log(tmp_path / "a.lcmlog", []), speed=-1.0)
    with pytest.raises(FileNotFoundError, match=r"missing\.lcmlog"):
        Player(node, tmp_path / "missing.lcmlog")


def test_the_pause_between_passes_is_the_mean_gap(tmp_path: Path) -> None:
    node = ReplayNode([], drone="unit")
    events = [range_event(u, 0.5) for u in (0, 100_000, 400_000)]
    path = write_log(tmp_path / "gaps.lcmlog", events)
    assert Player(node, path, speed=2.0, loop=True)._pause_between_passes() == pytest.approx(0.1)
    assert Player(node, path, speed=0.0, loop=True)._pause_between_passes() == 0.0
    same = write_log(tmp_path / "same.lcmlog", [range_event(5, 0.1), range_event(5, 0.2)])
    assert Player(node, same, speed=1.0)._pause_between_passes() == 1.0


# -- which events, on which keys ---------------------------------------------------------------
EVENTS = [
    range_event(1, 0.1),
    imu_event(2, 0.0),
    range_event(3, 0.3, OTHER),
    (4, "LCM_SELF_TEST", b"a foreign log's channel"),
]


def keys_of(events: list[Event]) -> list[str]:
    return [key for _, key, _ in events]


def test_play_plan_keeps_everything_by_default() -> None:
    assert play_plan(EVENTS) == EVENTS


def test_a_relative_pattern_takes_that_key_of_every_drone() -> None:
    assert keys_of(play_plan(EVENTS, keys=["sensor/range"])) == [KEYS.range, OTHER.range]
    assert keys_of(play_plan(EVENTS, keys=["pidrone/unit/**"])) == [KEYS.range, KEYS.imu]


def test_remaps_rename_chunk_by_chunk() -> None:
    plan = play_plan(EVENTS, keys=["pidrone/unit/**"], remaps=[("sensor/range", "sensor/lidar")])
    assert keys_of(plan) == ["pidrone/unit/sensor/lidar", KEYS.imu]
    whole = play_plan(EVENTS, keys=["pidrone/other/**"], remaps=[("pidrone/other", "pidrone/pi7")])
    assert keys_of(whole) == [Keys("pi7").range]
    assert [p for _, _, p in whole] == [EVENTS[2][2]]  # renamed, not re-encoded


def test_a_drone_name_moves_one_drones_keys() -> None:
    plan = play_plan(EVENTS, keys=["pidrone/unit/**"], drone="pi7")
    assert keys_of(plan) == [Keys("pi7").range, Keys("pi7").imu]


def test_a_drone_name_refuses_to_merge_drones() -> None:
    with pytest.raises(ValueError, match="would merge them"):
        play_plan(EVENTS, drone="pi7")


def test_patterns_that_take_nothing_are_an_error() -> None:
    with pytest.raises(ValueError, match="--keys"):
        play_plan(EVENTS, keys=["pidrone/nobody/**"])
    assert play_plan([], keys=["pidrone/nobody/**"]) == []  # an empty log is not the flags' fault


@pytest.mark.parametrize(
    ("text", "remap"),
    [
        ("pidrone/flight=pidrone/pi7", ("pidrone/flight", "pidrone/pi7")),
        (" state/ukf2d = state/reference ", ("state/ukf2d", "state/reference")),
    ],
)
def test_parse_remap_takes_from_equals_to(text: str, remap: tuple[str, str]) -> None:
    assert parse_remap(text) == remap


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("pidrone/flight", "FROM=TO"),
        ("=pidrone/pi7", "FROM=TO"),
        ("pidrone/*=pidrone/pi7", "no wildcards"),
        ("sensor/$*=sensor/x", "no wildcards"),
    ],
)
def test_parse_remap_refuses_malformed_remaps(text: str, why: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=why):
        parse_remap(text)
