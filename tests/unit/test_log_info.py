"""``pidrone log info``'s losses: counted per key from ``header.seq``; a restart, a duplicate and
a payload that does not decode are no loss."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pidrone.interfaces import decode, encode, imu_t
from pidrone.interfaces.eventlog import Event, EventLogWriter
from pidrone.services.tools import cli

IMU = "pidrone/unit/sensor/imu"


def write_log(path: Path, events: list[Event]) -> Path:
    with EventLogWriter(path) as writer:
        for event in events:
            writer.write(*event)
    return path


def info_json(log: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert cli.main(["log", "info", str(log), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_three_imu_messages_taken_out_are_three_lost_on_that_key_only(
    up_down_events: list[Event], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    imu_at = [i for i, (_, key, _) in enumerate(up_down_events) if key == IMU]
    removed = {imu_at[10], imu_at[200], imu_at[201]}  # one alone, two in a row
    events = [e for i, e in enumerate(up_down_events) if i not in removed]
    info = info_json(write_log(tmp_path / "holes.lcmlog", events), capsys)
    lost = {k["key"]: k["lost"] for k in info["keys"]}
    assert lost == {IMU: 3, "pidrone/unit/sensor/range": 0, "pidrone/unit/truth/state": 0}
    assert info["lost"] == 3
    assert all(k["restarts"] == 0 and k["undecoded"] == 0 for k in info["keys"])

    whole = info_json(write_log(tmp_path / "whole.lcmlog", up_down_events), capsys)
    assert whole["lost"] == 0 and {k["lost"] for k in whole["keys"]} == {0}

    assert cli.main(["log", "info", str(tmp_path / "holes.lcmlog")]) == 0
    text = capsys.readouterr().out
    assert "lost:      3 (by header.seq)" in text
    row = next(line for line in text.splitlines() if IMU in line)
    assert row.split("Hz")[1].split() == ["3", "lost", "imu_t"], row


def test_a_restart_a_duplicate_and_a_bad_payload_are_no_loss(
    up_down_events: list[Event], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    imus = [e for e in up_down_events if e[1] == IMU][:20]
    assert [decode(p, imu_t).header.seq for _, _, p in imus] == list(range(20))
    end = imus[-1][0]
    again = [(end + 1000 + u - imus[0][0], k, p) for u, k, p in imus]  # started over at seq 0
    broken = (end + 500, IMU, imus[3][2][:-2])  # truncated: its seq cannot be read
    foreign = (end + 600, IMU, encode(imu_t())[:8] + b"junk")
    events = [*imus, imus[-1], broken, foreign, *again]
    info = info_json(write_log(tmp_path / "restart.lcmlog", events), capsys)
    (key,) = info["keys"]
    assert (key["messages"], key["lost"], key["restarts"], key["undecoded"]) == (43, 0, 1, 2)
    assert cli.main(["log", "info", str(tmp_path / "restart.lcmlog")]) == 0
    assert "0 lost  imu_t  (1 restarts, 2 undecoded)" in capsys.readouterr().out
