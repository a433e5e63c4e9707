"""``pidrone log export`` to MCAP, read back with the ``mcap`` library's own reader: the log's
keys as channels with the counts ``pidrone log info`` reports, every message's values and header
time, each valid against its channel's schema; ``--keys`` as ``play`` takes them; what cannot be
written is counted, and bad input is one line and exit code 2."""

from __future__ import annotations

import io
import json
import shlex
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from pidrone.interfaces import codec, encode, lcm_json
from pidrone.interfaces.eventlog import Event, EventLogWriter, read_events
from pidrone.interfaces.keys import message_type_for
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes
from pidrone.services.tools import cli
from pidrone.services.tools.log_export import Progress
from tests.support.doc_commands import doc_lines

GUIDE = Path(__file__).resolve().parents[2] / "course_docs" / "flight_logs.md"


@pytest.fixture(scope="module")
def demo_log(demo_like_events: list[Event], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The events stamped 1.5 to 1.9 ms after their header time, as a recorder stamps the
    arrival of each: the export must take the header's time, not the log's."""
    path = tmp_path_factory.mktemp("export") / "demo.lcmlog"
    with EventLogWriter(path) as log:
        for i, (utime, key, payload) in enumerate(demo_like_events):
            log.write(utime + 1500 + 100 * (i % 5), key, payload)
    return path


def info_counts(log: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, dict[str, Any]]:
    assert cli.main(["log", "info", str(log), "--json"]) == 0
    return {k["key"]: k for k in json.loads(capsys.readouterr().out)["keys"]}


def read_mcap(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]]]:
    """The summary and every (schema, channel, message) of an MCAP file, in file order."""
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
    return summary, messages


def assert_same(msg: Any, value: Any, where: str) -> None:
    """An LCM message against its JSON object, field by field from the message's own slots (the
    JSON holds them and maybe the documented extras); arrays compared flattened row-major."""
    assert set(msg.__slots__) <= set(value), where
    for name in msg.__slots__:
        field, got = getattr(msg, name), value[name]
        if hasattr(field, "__slots__"):
            assert_same(field, got, f"{where}.{name}")
        elif isinstance(field, list | tuple):
            assert np.ravel(np.asarray(field, dtype=float)).tolist() == got, f"{where}.{name}"
        else:
            assert field == got and type(field) is type(got), f"{where}.{name}"


def test_a_demo_log_round_trips_through_mcap(
    demo_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    info = info_counts(demo_log, capsys)
    out = tmp_path / "demo.mcap"
    assert cli.main(["log", "export", str(demo_log), "--mcap", str(out)]) == 0
    said = capsys.readouterr().out
    assert said.startswith(f"wrote {out}: {len(info)} channels, ")
    assert f"({out.stat().st_size} bytes)" in said and "skipped" not in said

    summary, messages = read_mcap(out)
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == set(info) and len(info) == 13  # two drones, every kind of key
    counts = summary.statistics.channel_message_counts
    for key, entry in info.items():
        channel = topics[key]
        schema = summary.schemas[channel.schema_id]
        assert counts[channel.id] == entry["messages"], key
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        assert schema.name == f"pidrone.{entry['type']}"
        assert json.loads(schema.data) == lcm_json.json_schema(getattr(lcmtypes, entry["type"]))

    # each message: the LCM message it came from, in the order of the log's events on its key
    by_key: dict[str, list[bytes]] = {}
    for _, key, payload in read_events(demo_log):
        by_key.setdefault(key, []).append(payload)
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    seen: dict[str, int] = {}
    for schema, channel, message in messages:
        key = channel.topic
        index = seen[key] = seen.get(key, -1) + 1
        payload = by_key[key][index]
        lcm = codec.decode(payload, message_type_for(key) or codec.identify(payload), key)
        value = json.loads(message.data)
        assert_same(lcm, value, f"{key}[{index}]")
        assert message.log_time == message.publish_time == lcm.header.utime * 1000
        assert message.sequence == lcm.header.seq
        valid = validators.get(schema.id)
        if valid is None:
            valid = validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        valid.validate(value)
    assert seen == {key: len(payloads) - 1 for key, payloads in by_key.items()}


def test_keys_choose_the_channels(
    demo_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    info = info_counts(demo_log, capsys)
    out = tmp_path / "part.mcap"
    argv = ["log", "export", str(demo_log), "--mcap", str(out)]
    assert cli.main([*argv, "--keys", "state/*", "pidrone/wire/sensor/range"]) == 0
    summary, _ = read_mcap(out)
    topics = {c.topic: c.id for c in summary.channels.values()}
    assert set(topics) == {
        "pidrone/unit/state/ukf2d",
        "pidrone/unit/state/ema",
        "pidrone/wire/state/ukf2d",
        "pidrone/wire/state/ema",
        "pidrone/wire/sensor/range",
    }
    counts = summary.statistics.channel_message_counts
    assert {k: counts[i] for k, i in topics.items()} == {k: info[k]["messages"] for k in topics}


def test_what_cannot_be_written_is_counted_not_fatal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = "pidrone/unit/sensor/range"
    good = lcmtypes.range_t()
    good.header.utime, good.range, good.max_range = 2_000_000, 0.4, 1.5
    nan = lcmtypes.range_t()
    nan.header.utime, nan.header.seq, nan.range = 2_100_000, 1, float("nan")
    no_header = lcmtypes.header_t()  # a type with no header: timed by its event
    no_header.utime = 5
    events = [
        (2_000_000, rng, encode(good)),
        (2_050_000, rng, encode(good)[:-3]),  # truncated
        (2_060_000, rng, encode(lcmtypes.ground_truth_t())),  # another type on the key
        (2_080_000, "pidrone/unit/custom/thing", b"\x00" * 12),  # of no pidrone type at all
        (2_100_000, rng, encode(nan)),
        (2_200_000, "pidrone/unit/custom/stamp", encode(no_header)),
    ]
    log = tmp_path / "bad.lcmlog"
    with EventLogWriter(log) as writer:
        for event in events:
            writer.write(*event)
    out = tmp_path / "bad.mcap"
    assert cli.main(["log", "export", str(log), "--mcap", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}: 2 channels, 3 messages" in said
    assert "2 undecodable, not written; 1 with NaN or inf written as null" in said
    assert "1 timed by the log: no header time" in said
    assert "skipped: 3 messages" in said

    _, messages = read_mcap(out)
    values = {(c.topic, m.log_time): json.loads(m.data) for _, c, m in messages}
    assert values[(rng, 2_100_000_000)]["range"] is None
    assert values[("pidrone/unit/custom/stamp", 2_200_000_000)] == lcm_json.to_json_dict(no_header)
    assert values[(rng, 2_000_000_000)]["range"] == 0.4


def one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pidrone log export: "), captured.err
    assert captured.out == ""
    return lines[0]


def test_bad_input_is_one_line_and_exit_2(
    demo_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.mcap"
    export = ["log", "export"]
    said = one_line_exit_2([*export, str(tmp_path / "none.lcmlog"), "--mcap", str(out)], capsys)
    assert "no such log file" in said
    text = tmp_path / "notes.txt"
    text.write_text("not an LCM log\n" * 50)
    assert "is it an LCM log?" in one_line_exit_2([*export, str(text), "--mcap", str(out)], capsys)
    for pattern, reason in [("nothing/here", "takes no key of the log"), ("a//b", "not a key")]:
        said = one_line_exit_2(
            [*export, str(demo_log), "--mcap", str(out), "--keys", pattern], capsys
        )
        assert reason in said, said
    assert not out.exists() and not list(tmp_path.glob(".out.mcap.*"))  # nothing left behind

    out.write_bytes(b"an earlier export")
    said = one_line_exit_2([*export, str(demo_log), "--mcap", str(out)], capsys)
    assert "exists (pass --force to overwrite)" in said
    assert out.read_bytes() == b"an earlier export"
    assert cli.main([*export, str(demo_log), "--mcap", str(out), "--force"]) == 0
    assert read_mcap(out)[0].statistics.message_count > 0


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_shows_only_on_a_long_export() -> None:
    now = [0.0]
    screen = Terminal()
    progress = Progress(1000, screen, clock=lambda: now[0])
    progress.update(100, 10)
    assert screen.getvalue() == ""  # under a second: nothing
    now[0] = 2.0
    progress.update(250, 25)
    assert screen.getvalue().endswith("log export: 25% of the log, 25 messages, about 6 s left")
    progress.erase()
    assert screen.getvalue().endswith("\r\x1b[K")
    piped = io.StringIO()
    quiet = Progress(1000, piped, clock=lambda: now[0])
    now[0] = 10.0
    quiet.update(500, 50)
    assert piped.getvalue() == ""


def test_the_flight_log_guides_export_lines_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The guide's Foxglove section, as a reader at the checkout's root types it (in a scratch
    folder here, the sample log found where the guide says)."""
    lines = [line for line in doc_lines(GUIDE) if line.section.startswith("In Foxglove")]
    assert [shlex.split(line.text)[:3] for line in lines] == [
        ["pidrone", "log", "import"],
        ["pidrone", "log", "export"],
        ["pidrone", "log", "export"],
    ]
    monkeypatch.chdir(tmp_path)
    root = GUIDE.parents[1]
    for line in lines:
        argv = [
            str(root / w) if w.startswith("course_docs/") else w for w in shlex.split(line.text)
        ]
        assert cli.main(argv[1:]) == 0, line
    said = capsys.readouterr().out
    shown = "wrote hover.mcap: 3 channels, 1160 messages"
    assert shown in said and shown in GUIDE.read_text()  # as the guide shows it
    summary, _ = read_mcap(tmp_path / "hover-range.mcap")
    assert {c.topic for c in summary.channels.values()} == {
        "pidrone/hover/sensor/range",
        "pidrone/hover/truth/state",
    }
