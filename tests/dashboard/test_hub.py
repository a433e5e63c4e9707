"""The hub without a network: what goes into frames, what a slow page loses, what the page
may send. Time is a fake clock, so every rate and silence is exact."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pidrone.interfaces import Keys
from pidrone.interfaces.keys import sanitize_chunk
from pidrone.services.dashboard.clients import (
    CLIENT_QUEUE_FRAMES,
    ClientMessageError,
    parse_client_message,
)
from pidrone.services.dashboard.hub import Hub
from pidrone.services.dashboard.series import HISTORY_S, MAX_SERIES_HZ, SERIES_BURST
from tests.dashboard.support import (
    FakeClock,
    analysis_msg,
    frames,
    imu_msg,
    range_msg,
    series_rows,
    state_msg,
    truth_msg,
)

A, B = Keys("alpha"), Keys("bravo")


def feed_instant(hub: Hub, clock: FakeClock, keys: Keys, t: float, z: float) -> None:
    """One instant of a drone, 10 ms after the last on the clock (about the real rates)."""
    clock.now += 0.01
    hub.ingest(keys.truth, truth_msg(t, z))
    hub.ingest(keys.range, range_msg(t, z + 0.01))
    hub.ingest(keys.imu, imu_msg(t, 0.1))
    hub.ingest(keys.state("ukf2d"), state_msg(t, "ukf2d", z + 0.002, 9e-6))
    hub.ingest(keys.state("ema"), state_msg(t, "ema", z + 0.005, 0.0))
    hub.ingest(keys.analysis("ukf2d"), analysis_msg(t, "ukf2d", 0.002, 0.003))


def test_each_page_gets_the_rows_of_its_own_drone_as_columns(hub: Hub, clock: FakeClock) -> None:
    watching_a, watching_b = hub.connect(), hub.connect()
    hub.watch(watching_a, "alpha")
    hub.watch(watching_b, "bravo")
    for i in range(5):
        feed_instant(hub, clock, A, 10.0 + 0.01 * i, 0.4)
        feed_instant(hub, clock, B, 20.0 + 0.01 * i, 0.8)
    hub.pump()

    got_a, got_b = frames(watching_a), frames(watching_b)
    assert [f["type"] for f in got_a] == ["hello", "history", "data"]
    data_a, data_b = got_a[-1], got_b[-1]
    assert data_a["drone"] == "alpha" and data_b["drone"] == "bravo"
    assert set(data_a["series"]) == {
        "truth",
        "range",
        "state/ukf2d",
        "state/ema",
        "analysis/ukf2d",
    }
    t, z, sigma = data_a["series"]["state/ukf2d"]
    assert t == pytest.approx([10.0, 10.01, 10.02, 10.03, 10.04])
    assert z == pytest.approx([0.402] * 5) and sigma == pytest.approx([0.003] * 5)
    assert data_a["series"]["state/ema"][2] == [0.0] * 5  # the EMA has no σ
    assert data_a["series"]["range"][1] == pytest.approx([0.41] * 5)
    assert data_b["series"]["truth"][1] == pytest.approx([0.8] * 5)
    assert all(t >= 20.0 for t in data_b["series"]["truth"][0])


def test_a_page_that_chooses_nothing_is_shown_the_preferred_drone_once_it_is_heard(
    hub: Hub,
    clock: FakeClock,
) -> None:
    page = hub.connect()
    feed_instant(hub, clock, A, 10.0, 0.4)
    hub.pump()
    assert page.drone == "alpha"  # the only drone heard so far
    feed_instant(hub, clock, B, 20.0, 0.8)
    hub.pump()
    assert page.drone == "alpha", "a page is not moved once it shows a drone"
    late = hub.connect()
    hub.pump()
    assert late.drone == "bravo"


def test_history_then_frames_carry_every_row_exactly_once(hub: Hub, clock: FakeClock) -> None:
    for i in range(50):
        feed_instant(hub, clock, A, 10.0 + 0.01 * i, 0.4)
    hub.pump()
    page = hub.connect()
    for i in range(50, 60):
        feed_instant(hub, clock, A, 10.0 + 0.01 * i, 0.4)  # pending when the page subscribes
    hub.watch(page, "alpha")
    hub.pump()
    got = frames(page)
    assert [f["type"] for f in got] == ["hello", "history", "data"]
    times = [row[0] for row in series_rows(got, "truth")]
    assert times == pytest.approx([10.0 + 0.01 * i for i in range(60)])


def test_history_keeps_the_last_minute_and_starts_over_when_the_clock_goes_back(
    hub: Hub, clock: FakeClock
) -> None:
    for i in range(100):
        clock.now += 1.0
        hub.ingest(A.truth, truth_msg(1.0 * i, 0.5))
    hub.pump()
    kept = hub.histories["alpha"].series["truth"]
    assert kept[0][0] == 99.0 - HISTORY_S and kept[-1][0] == 99.0
    hub.ingest(A.truth, truth_msg(3.0, 0.5))  # a log played again from its start
    hub.ingest(A.range, range_msg(3.0, 0.5))
    hub.pump()
    assert [r[0] for r in hub.histories["alpha"].series["truth"]] == [3.0]
    assert [r[0] for r in hub.histories["alpha"].series["range"]] == [3.0]


def test_non_finite_values_never_reach_a_page(hub: Hub) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    hub.ingest(A.state("ukf2d"), state_msg(1.0, "ukf2d", math.nan, 1e-4))
    hub.ingest(A.analysis("ukf2d"), analysis_msg(1.0, "ukf2d", math.inf, 0.01))
    hub.ingest(A.range, range_msg(1.0, math.nan))
    hub.ingest(A.truth, truth_msg(1.0, 0.4))
    hub.pump()
    data = frames(page)[-1]
    assert set(data["series"]) == {"truth"}
    assert hub.non_finite == 2  # the NaN range is outside [min, max]: no reading at all
    assert hub.health()["non_finite"] == 2


def test_out_of_range_readings_and_imu_are_counted_but_not_drawn(hub: Hub) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    hub.ingest(A.range, range_msg(1.0, 7.5))  # beyond max_range: no return
    hub.ingest(A.imu, imu_msg(1.0, 0.3))
    hub.pump()
    assert [f["type"] for f in frames(page)] == ["hello", "history"]
    keys = hub.health()["keys"]
    assert keys[A.range]["count"] == 1 and keys[A.imu]["count"] == 1


def test_a_slow_page_loses_its_oldest_frames_and_nobody_else_does(hub: Hub) -> None:
    slow, fast = hub.connect(), hub.connect()
    hub.watch(slow, "alpha")
    hub.watch(fast, "alpha")
    fast_frames: list[dict] = []
    rounds = CLIENT_QUEUE_FRAMES + 10
    for i in range(rounds):
        hub.ingest(A.truth, truth_msg(10.0 + i, 0.4))
        hub.pump()
        fast_frames += frames(fast)  # this page keeps up; the slow one reads nothing
    assert slow.queued == CLIENT_QUEUE_FRAMES
    assert slow.frames_dropped == rounds + 2 - CLIENT_QUEUE_FRAMES  # + hello and history
    assert fast.frames_dropped == 0
    assert len([f for f in fast_frames if f["type"] == "data"]) == rounds
    kept = [row[0] for row in series_rows(frames(slow), "truth")]
    assert kept == [10.0 + i for i in range(rounds - CLIENT_QUEUE_FRAMES, rounds)]


def test_a_1khz_stream_is_thinned_for_the_pages_but_counted_in_full(
    hub: Hub, clock: FakeClock
) -> None:
    page = hub.connect()
    hub.watch(page, "alpha")
    for i in range(2000):  # 2 s of a 1 kHz UKF, and a 57 Hz range sensor
        clock.now += 0.001
        hub.ingest(A.state("ukf2d"), state_msg(clock.now, "ukf2d", 0.4, 1e-5))
        if i % 17 == 0:
            hub.ingest(A.range, range_msg(clock.now, 0.4))
    hub.pump()
    got = frames(page)
    rows = series_rows(got, "state/ukf2d")
    assert 2 * MAX_SERIES_HZ <= len(rows) <= 2 * MAX_SERIES_HZ + SERIES_BURST + 1
    assert len(series_rows(got, "range")) == len(range(0, 2000, 17)), "59 Hz: not thinned"
    health = hub.health()
    assert health["keys"][A.state("ukf2d")]["count"] == 2000
    assert health["rows_thinned"] == 2000 - len(rows)
    assert health["keys"][A.state("ukf2d")]["hz"] == pytest.approx(1000, rel=0.01)


def test_rates_silences_estimators_and_coverage(hub: Hub, clock: FakeClock) -> None:
    for i in range(200):  # 2 s at 100 Hz
        clock.now += 0.01
        hub.ingest(A.range, range_msg(clock.now, 0.4))
        error = 0.001 if i % 4 else 0.01  # 3 in 4 inside ±1σ = 0.003
        hub.ingest(A.analysis("ukf2d"), analysis_msg(clock.now, "ukf2d", error, 0.003))
        hub.ingest(A.analysis("ema"), analysis_msg(clock.now, "ema", error, 0.0))
    hub.ingest(B.state("ukf2d_student"), state_msg(clock.now, "ukf2d_student", 0.3, 1e-5))
    clock.now += 3.0
    health = hub.health()
    assert health["drones"] == ["alpha", "bravo"]
    assert health["estimators"] == {"alpha": ["ema", "ukf2d"], "bravo": ["ukf2d_student"]}
    assert health["keys"][A.range]["count"] == 200
    assert health["keys"][A.range]["age_s"] == pytest.approx(3.0)
    assert health["keys"][A.range]["hz"] == pytest.approx(199 / 4.99, rel=0.01)  # 2 s of 5
    assert health["messages_received"] == 601
    status = hub.status()
    coverage = status["drones"]["alpha"]["coverage"]
    assert coverage == {"ukf2d": {"inside": 150, "count": 200}}, "no σ, no coverage: EMA"
    assert set(status["drones"]["alpha"]["keys"]) == {
        A.range,
        A.analysis("ukf2d"),
        A.analysis("ema"),
    }
    clock.now += 10.0
    assert hub.health()["keys"][A.range]["hz"] == 0.0


def test_bad_payloads_are_counted(hub: Hub) -> None:
    hub.reject(A.range)
    hub.reject(A.range)
    assert hub.health()["bad_payloads"] == 2


# -- what a page may send ------------------------------------------------------------------------
def test_the_one_message_of_the_protocol() -> None:
    assert parse_client_message('{"subscribe": "vm"}') == "vm"
    assert parse_client_message('{"subscribe":"it_drone-2.b"}') == "it_drone-2.b"


@pytest.mark.parametrize(
    "text",
    [
        None,  # binary
        "",
        "subscribe vm",
        "[]",
        "null",
        '"vm"',
        "{}",
        '{"subscribe": 3}',
        '{"subscribe": ""}',
        '{"subscribe": null}',
        '{"subscribe": ["vm"]}',
        '{"subscribe": "a/b"}',
        '{"subscribe": "*"}',
        '{"subscribe": "**"}',
        '{"subscribe": "a b"}',
        '{"subscribe": "vm", "window": 5}',
        '{"Subscribe": "vm"}',
        '{"subscribe": "' + "x" * 65 + '"}',
        "[" * 600 + "]" * 600,
        "x" * 5000,
        '{"subscribe": "vm"',
    ],
)
def test_anything_else_is_refused_with_a_reason(text: str | None) -> None:
    with pytest.raises(ClientMessageError) as refused:
        parse_client_message(text)
    assert str(refused.value)


@given(st.text(max_size=300))
def test_any_text_is_a_safe_drone_name_or_refused(text: str) -> None:
    for candidate in (text, json.dumps({"subscribe": text})):
        try:
            drone = parse_client_message(candidate)
        except ClientMessageError:
            continue
        assert sanitize_chunk(drone) == drone and "/" not in drone and "*" not in drone


def test_a_bad_message_is_answered_and_logged_once_per_page(
    hub: Hub, caplog: pytest.LogCaptureFixture
) -> None:
    page, other = hub.connect(), hub.connect()
    frames(page)
    for text in ("nope", "{}", "[1]"):
        try:
            parse_client_message(text)
        except ClientMessageError as exc:
            hub.bad_message(page, exc)
    answers = frames(page)
    assert [f["type"] for f in answers] == ["error"] * 3
    assert "not JSON" in answers[0]["error"]
    lines = [r for r in caplog.records if "ignored a bad message" in r.getMessage()]
    assert len(lines) == 1 and f"client {page.id}" in lines[0].getMessage()
    assert page.bad_messages == 3 and other.bad_messages == 0
    hub.watch(page, "alpha")
    assert frames(page)[-1]["type"] == "history", "the page is still served"


def test_the_rates_panel_counts_each_keys_losses_by_seq(hub: Hub, clock: FakeClock) -> None:
    """Seqs 0..99 on the range with 3 taken out: 3 lost of 100 on that key, 0 on the others; a
    publisher that starts over at 0 is a restart, not a loss; a late message takes its loss
    back. The page reads these from the status frame's keys."""
    taken_out = {10, 11, 50}
    for seq in range(100):
        clock.now += 0.01
        if seq not in taken_out:
            hub.ingest(A.range, range_msg(clock.now, 0.4, seq=seq))
        hub.ingest(A.truth, truth_msg(clock.now, 0.4, seq=seq))
        hub.ingest(B.imu, imu_msg(clock.now, 0.0, seq=seq))
    keys = hub.health()["keys"]
    assert (keys[A.range]["lost"], keys[A.range]["expected"]) == (3, 100)
    assert keys[A.range]["count"] == 97
    assert keys[A.truth]["lost"] == keys[B.imu]["lost"] == 0

    hub.ingest(A.range, range_msg(clock.now, 0.4, seq=50))  # late: no longer lost
    for seq in range(5):  # the simulator restarted: its seqs begin again
        hub.ingest(A.truth, truth_msg(clock.now, 0.4, seq=seq))
    status = hub.status()["drones"]
    alpha = status["alpha"]["keys"]
    assert (alpha[A.range]["lost"], alpha[A.range]["restarts"]) == (2, 0)
    assert (alpha[A.truth]["lost"], alpha[A.truth]["restarts"]) == (0, 1)
    assert status["bravo"]["keys"][B.imu]["lost"] == 0


def test_two_publishers_on_one_key_are_a_warning_in_the_panel_and_healthz(
    hub: Hub, clock: FakeClock, caplog: pytest.LogCaptureFixture
) -> None:
    """The simulator (60 Hz) and ``ir_driver`` (30 Hz) both on alpha's range: two header.seq
    sequences at once. The key says 2 publishers and carries the tools' warning, in the status
    frame and in /healthz, and the log says it once; the truth key, one publisher, says
    nothing. Once the second has been silent for the rate window, the warning goes."""
    for k in range(60):
        clock.now += 1 / 60
        hub.ingest(A.range, range_msg(clock.now, 0.4, seq=500 + k))
        hub.ingest(A.truth, truth_msg(clock.now, 0.4, seq=500 + k))
        if k % 2 == 0:
            hub.ingest(A.range, range_msg(clock.now, 0.41, seq=k // 2))
    health = hub.health()
    shared, alone = health["keys"][A.range], health["keys"][A.truth]
    assert shared["publishers"] == 2
    assert "2 publishers at once" in shared["warning"] and A.range in shared["warning"]
    assert health["warnings"] == [shared["warning"]]
    assert alone["publishers"] == 1 and alone["warning"] is None
    panel = hub.status()["drones"]["alpha"]["keys"]
    assert panel[A.range]["warning"] == shared["warning"] and panel[A.truth]["warning"] is None

    hub.publish_status()
    hub.publish_status()
    logged = [r.getMessage() for r in caplog.records if "publishers at once" in r.getMessage()]
    assert logged == [shared["warning"]], "logged once while it lasts"

    for k in range(60, 60 + 6 * 60):  # 6 s of the simulator alone
        clock.now += 1 / 60
        hub.ingest(A.range, range_msg(clock.now, 0.4, seq=500 + k))
    health = hub.health()
    assert health["keys"][A.range]["warning"] is None and health["warnings"] == []


def test_one_publisher_that_starts_over_is_no_warning(hub: Hub, clock: FakeClock) -> None:
    """A restarted simulator's seqs begin again at 0 after the old ones ended: one publisher."""
    for seq in [*range(50), *range(50)]:
        clock.now += 0.02
        hub.ingest(A.range, range_msg(clock.now, 0.4, seq=seq))
    health = hub.health()
    assert health["keys"][A.range]["restarts"] == 1
    assert health["keys"][A.range]["warning"] is None and health["warnings"] == []
