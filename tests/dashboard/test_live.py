"""The dashboard as a process on a real Zenoh session: what two drones publish reaches
/healthz and the pages; bad payloads, bad pages, slow pages, pages that vanish and 50 pages at
once leave everyone else served. One dashboard serves the whole module (``rig``); every test
uses drones of its own."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable

import pytest
from websockets.asyncio.client import connect as async_connect
from websockets.sync.client import ClientConnection

from pidrone.interfaces import Keys, encode
from tests.dashboard.support import (
    FLIGHT_KINDS,
    Dashboard,
    Feeder,
    dashboard_argv,
    flight,
    publish_flight,
    range_msg,
    receive_until,
    series_rows,
    stalled_client,
    start_dashboard,
)
from tests.support.ports import free_port
from tests.support.processes import Processes, bad_log_lines
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

KeysFor = Callable[[str], Keys]
RESET_ON_CLOSE = struct.pack("ii", 1, 0)  # SO_LINGER on, 0 s: close() sends a TCP reset


def keys_seen(health: dict, keys: Keys, count: int) -> bool:
    wanted = [f"{keys.prefix}/{kind}" for kind in FLIGHT_KINDS]
    return all(health["keys"].get(key, {}).get("count", 0) >= count for key in wanted)


def wait_routes(rig: Dashboard, *drones: Keys) -> None:
    """Until the dashboard's subscriptions match our publishers, puts reach nobody."""
    for keys in drones:
        for key, _ in flight(keys, 0.0, 0.0, 0):
            rig.bus.wait_subscribed(key)


def rows_until(ws: ClientConnection, history: dict, drone: str, series: str, count: int) -> list:
    """The history frame and the data frames after it until ``series`` has ``count`` rows: a
    row the hub had taken in but not yet moved into the history when the page asked comes in
    the next data frame, so the page sees each row once, from one or the other."""
    frames = [history]

    def enough(frame: dict) -> bool:
        if frame["type"] == "data" and frame["drone"] == drone:
            frames.append(frame)
        return len(series_rows(frames, series)) >= count

    if not enough(history):
        receive_until(ws, enough)
    return frames


def test_two_drones_reach_healthz_and_each_page_sees_the_drone_it_picks(
    rig: Dashboard, fresh_keys: KeysFor
) -> None:
    one, two = fresh_keys("one"), fresh_keys("two")
    wait_routes(rig, one, two)
    publish_flight(rig.bus, one, 40)
    last_two = publish_flight(rig.bus, two, 30)
    health = rig.wait_health(lambda h: keys_seen(h, one, 40) and keys_seen(h, two, 30))
    assert {one.drone, two.drone} <= set(health["drones"])
    assert health["estimators"][one.drone] == ["ukf2d"]
    assert health["keys"][one.range]["age_s"] < 30

    with rig.client() as ws:
        ws.send(json.dumps({"subscribe": one.drone}))
        got = receive_until(ws, lambda f: f["type"] == "history" and f["drone"] == one.drone)
        history = got.of("history")[-1]
        assert set(history["series"]) == {"range", "truth", "state/ukf2d", "analysis/ukf2d"}
        frames = rows_until(ws, history, one.drone, "truth", 40)
        truth = series_rows(frames, "truth")
        assert len(truth) == 40 and truth[-1][1] == pytest.approx(0.439)
        assert series_rows([history], "state/ukf2d")[0][2] == pytest.approx(0.002)  # √4e-6

        ws.send(json.dumps({"subscribe": two.drone}))
        got = receive_until(ws, lambda f: f["type"] == "history" and f["drone"] == two.drone)
        two_frames = rows_until(ws, got.of("history")[-1], two.drone, "range", 30)
        assert len(series_rows(two_frames, "range")) == 30
        publish_flight(rig.bus, one, 5, start=last_two + 1.0)  # not this page's drone
        publish_flight(rig.bus, two, 5, start=last_two + 1.0)
        got = receive_until(ws, lambda f: f["type"] == "data")
        data = got.of("data")[0]
        assert data["drone"] == two.drone
        assert all(row[0] > last_two for row in series_rows([data], "truth"))
        status = receive_until(ws, lambda f: f["type"] == "status").of("status")[-1]
        assert status["client"]["drone"] == two.drone
        assert status["drones"][two.drone]["coverage"]["ukf2d"]["count"] >= 35


def test_a_bad_payload_is_counted_and_logged_once_and_the_stream_goes_on(
    rig: Dashboard, fresh_keys: KeysFor
) -> None:
    keys = fresh_keys("bad")
    wait_routes(rig, keys)
    before = rig.health()["bad_payloads"]
    for junk in (b"", b"\x00" * 3, b"not an LCM message at all", b"\xff" * 64):
        rig.bus.put(keys.range, junk)
    publish_flight(rig.bus, keys, 10)
    health = rig.wait_health(lambda h: keys_seen(h, keys, 10) and h["bad_payloads"] >= before + 4)
    assert health["bad_payloads"] == before + 4
    assert rig.proc.stderr().count(f"rejected payload on '{keys.range}'") == 1
    assert not bad_log_lines(rig.proc.stderr())


def test_two_publishers_on_a_sensor_key_are_a_warning_and_one_is_not(
    rig: Dashboard, fresh_keys: KeysFor
) -> None:
    """Two range streams on one drone's key at once (the simulator's seqs and a driver's, as
    ``pidrone up`` beside ``ir_driver`` makes them), and one on another drone's: /healthz and
    the log warn of the first key alone."""
    shared, alone = fresh_keys("shared"), fresh_keys("alone")
    wait_routes(rig, shared, alone)
    t0 = time.time()
    for k in range(40):
        t = t0 + 0.01 * k
        rig.bus.put(shared.range, encode(range_msg(t, 0.4, seq=1000 + k)))
        rig.bus.put(alone.range, encode(range_msg(t, 0.4, seq=1000 + k)))
        if k % 2 == 0:
            rig.bus.put(shared.range, encode(range_msg(t, 0.42, seq=k // 2)))
        time.sleep(0.01)
    health = rig.wait_health(
        lambda h: (
            h["keys"].get(alone.range, {}).get("count", 0) >= 40
            and h["keys"].get(shared.range, {}).get("count", 0) >= 60
        )
    )
    warning = health["keys"][shared.range]["warning"]
    assert warning is not None and "2 publishers at once" in warning, health["keys"]
    assert health["keys"][shared.range]["publishers"] == 2
    assert health["keys"][alone.range]["warning"] is None
    assert [w for w in health["warnings"] if shared.drone in w or alone.drone in w] == [warning]
    assert wait_until(lambda: warning in rig.proc.stderr(), 5.0), "the log names it"


def test_a_page_sending_garbage_is_answered_and_others_keep_their_stream(
    rig: Dashboard, fresh_keys: KeysFor
) -> None:
    keys = fresh_keys("garbage")
    wait_routes(rig, keys)
    with Feeder(rig.bus, keys), rig.client() as good, rig.client() as bad:
        good.send(json.dumps({"subscribe": keys.drone}))
        receive_until(good, lambda f: f["type"] == "data")
        for text in ("{", '{"subscribe": "a/*"}', '{"subscribe": 5}', "[]", "x" * 4000):
            bad.send(text)
        bad.send(b"\x00\x01")
        errors = receive_until(bad, lambda f: f["type"] == "error" and "binary" in f["error"])
        assert len(errors.of("error")) == 6
        later = receive_until(good, lambda f: f["type"] == "data")
        assert later.of("data")[-1]["drone"] == keys.drone
        bad.send(json.dumps({"subscribe": keys.drone}))
        receive_until(bad, lambda f: f["type"] == "data")  # still served after all that
        client_id = receive_until(bad, lambda f: f["type"] == "status").of("status")[-1]["client"]
    log = rig.proc.stderr()
    assert log.count(f"dashboard client {client_id['id']} ") == 1
    assert client_id["bad_messages"] == 6
    assert not bad_log_lines(log)


def test_a_page_that_stops_reading_loses_frames_alone(rig: Dashboard, fresh_keys: KeysFor) -> None:
    keys = fresh_keys("slow")
    wait_routes(rig, keys)
    with Feeder(rig.bus, keys, per_tick=10), rig.client() as reader:
        reader.send(json.dumps({"subscribe": keys.drone}))
        receive_until(reader, lambda f: f["type"] == "data")
        stalled = stalled_client(rig.port, keys.drone)
        try:

            def stalled_drops() -> bool:
                for client in rig.health()["clients"]:
                    if client["drone"] == keys.drone and client["frames_dropped"] > 5:
                        return True
                return False

            # Meanwhile the reading page keeps receiving fresh frames.
            deadline = time.monotonic() + 30.0
            while not stalled_drops():
                assert time.monotonic() < deadline, rig.health()["clients"]
                receive_until(reader, lambda f: f["type"] == "data")
            fresh = receive_until(reader, lambda f: f["type"] == "data").of("data")[-1]
            assert time.time() - fresh["sent"] < 2.0
        finally:
            stalled.close()
        me = receive_until(reader, lambda f: f["type"] == "status").of("status")[-1]["client"]
        assert me["frames_dropped"] == 0
    assert not bad_log_lines(rig.proc.stderr())


def test_a_page_that_vanishes_mid_stream_is_dropped_and_the_rest_go_on(
    rig: Dashboard, fresh_keys: KeysFor
) -> None:
    keys = fresh_keys("vanish")
    wait_routes(rig, keys)
    with Feeder(rig.bus, keys), rig.client() as stays:
        stays.send(json.dumps({"subscribe": keys.drone}))
        receive_until(stays, lambda f: f["type"] == "data")
        for _ in range(3):
            gone = stalled_client(rig.port, keys.drone)
            gone.setsockopt(
                socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
            )
            time.sleep(0.2)  # let frames flow to it, then reset the connection
            gone.close()
        rig.wait_health(lambda h: not [c for c in h["clients"] if c["drone"] == keys.drone][1:])
        receive_until(stays, lambda f: f["type"] == "data")
    assert not bad_log_lines(rig.proc.stderr())


def test_fifty_pages_opening_at_once_are_all_served(rig: Dashboard, fresh_keys: KeysFor) -> None:
    keys = fresh_keys("fifty")
    wait_routes(rig, keys)

    async def one_page() -> int:
        async with async_connect(rig.ws_url, open_timeout=20) as ws:
            await ws.send(json.dumps({"subscribe": keys.drone}))
            rows = 0
            while rows == 0:
                frame = json.loads(await asyncio.wait_for(ws.recv(), 20))
                if frame["type"] == "data":
                    rows = len(frame["series"].get("truth", [[]])[0])
            return rows

    async def fifty() -> list[int]:
        return await asyncio.gather(*(one_page() for _ in range(50)))

    with Feeder(rig.bus, keys):
        rows = asyncio.run(fifty())
    assert len(rows) == 50 and all(r > 0 for r in rows)
    rig.wait_health(lambda h: h["connected_clients"] == 0)
    assert not bad_log_lines(rig.proc.stderr())


def test_a_port_in_use_is_a_clear_error_and_ctrl_c_stops_cleanly(procs: Processes) -> None:
    proc, port = start_dashboard(procs)
    second = procs.start(dashboard_argv(port), "second")
    assert second.wait_exit(20.0) == 2
    err = second.stderr()
    assert f"cannot serve the dashboard on 127.0.0.1:{port}" in err and "--port" in err
    assert "Traceback" not in err

    dashboard = Dashboard(proc, port)
    try:
        with dashboard.client() as ws:
            receive_until(ws, lambda f: f["type"] == "hello")
            proc.popen.send_signal(signal.SIGINT)
            assert proc.wait_exit(8.0) == 0
    finally:
        dashboard.close()
    assert "dashboard stopped" in proc.stderr()
    assert not bad_log_lines(proc.stderr())


def test_a_bad_port_or_zenoh_endpoint_is_a_clear_error(procs: Processes) -> None:
    bad_port = procs.start(dashboard_argv(70000), "bad-port")
    assert bad_port.wait_exit(20.0) == 2
    assert "--port must be in 0..65535" in bad_port.stderr()
    bad_zenoh = procs.start(dashboard_argv(free_port(), "--connect", "nonsense"), "bad-zenoh")
    assert bad_zenoh.wait_exit(20.0) == 2
    assert "cannot open a Zenoh session" in bad_zenoh.stderr()
    assert "Traceback" not in bad_zenoh.stderr()


# A Ctrl-C typed while the dashboard starts, after its own stop handler is in but before
# uvicorn has put in its own (a slow start on a loaded machine): the server is told to stop.
_EARLY_CTRL_C = """
import signal, sys, time
import uvicorn
from pidrone.services.dashboard.__main__ import main
serve = uvicorn.Server.serve
async def after_a_ctrl_c(self, *args, **kwargs):
    signal.raise_signal(signal.SIGINT)
    time.sleep(0.5)  # the stop handler's thread runs meanwhile
    return await serve(self, *args, **kwargs)
uvicorn.Server.serve = after_a_ctrl_c
sys.exit(main(["--port", "0", "--no-browser"]))
"""


def test_a_ctrl_c_while_it_starts_stops_it_once_it_is_up(env: dict[str, str]) -> None:
    done = subprocess.run(
        [sys.executable, "-c", _EARLY_CTRL_C],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "dashboard stopped" in done.stderr and "Traceback" not in done.stderr, done.stderr
