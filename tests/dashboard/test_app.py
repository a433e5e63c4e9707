"""The web app in this process (Starlette's test client, a hub fed by hand): the page and its
bundled assets, /healthz, and the WebSocket protocol including what a page gets wrong."""

from __future__ import annotations

import json
import re
import time
import warnings
from collections.abc import Iterator

import pytest

with warnings.catch_warnings():  # it would rather have httpx2, which is not installed here
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from starlette.testclient import TestClient, WebSocketTestSession

from pidrone.interfaces import Keys
from pidrone.services.dashboard.hub import Hub
from pidrone.services.dashboard.server import STATIC_DIR, create_app
from tests.dashboard.support import range_msg, series_rows, state_msg, truth_msg
from tests.support.waiting import wait_until

A, B = Keys("alpha"), Keys("bravo")


@pytest.fixture
def hub() -> Hub:
    return Hub(preferred_drone="alpha")


@pytest.fixture
def client(hub: Hub) -> Iterator[TestClient]:
    with TestClient(create_app(hub)) as test_client:  # runs the lifespan: the frame pump
        yield test_client


def receive(
    ws: WebSocketTestSession, wanted: str, max_frames: int = 100
) -> tuple[dict, list[dict]]:
    """Frames until one of type ``wanted`` (status frames come every second, so a missing
    frame ends in a failure after ``max_frames`` s at most, never a hang)."""
    seen: list[dict] = []
    for _ in range(max_frames):
        frame = ws.receive_json()
        seen.append(frame)
        if frame["type"] == wanted:
            return frame, seen
    pytest.fail(f"no {wanted!r} frame in {[f['type'] for f in seen]}")


def test_the_page_and_its_assets_are_served_with_no_external_reference(
    client: TestClient,
) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "Height Readings" in page.text and "UKF Analysis" in page.text
    references = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert "static/vendor/uPlot.iife.min.js" in references and "static/app.js" in references
    for reference in references:
        assert not reference.startswith(("http:", "https:", "//")), reference
        if reference.startswith("static/"):
            asset = client.get("/" + reference)
            assert asset.status_code == 200 and len(asset.content) > 100, reference
    script = client.get("/static/app.js").text
    assert "http://" not in script and "https://" not in script


def test_the_vendored_library_is_the_version_its_readme_names_with_its_licence() -> None:
    vendor = STATIC_DIR / "vendor"
    header = (vendor / "uPlot.iife.min.js").read_text()[:200]
    version = re.search(r"\(v(\d+\.\d+\.\d+)\)", header)
    assert version, header
    assert f"uPlot {version.group(1)}" in (vendor / "README.md").read_text()
    assert "MIT License" in (vendor / "LICENSE").read_text()
    assert not (vendor / ".keep").exists()


def test_healthz_reports_keys_drones_estimators_and_clients(client: TestClient, hub: Hub) -> None:
    now = time.time()
    hub.ingest(A.range, range_msg(now, 0.4))
    hub.ingest(A.state("ukf2d"), state_msg(now, "ukf2d", 0.4, 1e-5))
    hub.ingest(B.truth, truth_msg(now, 0.5))
    hub.reject(A.imu)
    with client.websocket_connect("/ws") as ws:
        receive(ws, "hello")
        health = client.get("/healthz").json()
    assert health["status"] == "ok"
    assert health["drones"] == ["alpha", "bravo"]
    assert health["estimators"] == {"alpha": ["ukf2d"], "bravo": []}
    assert set(health["keys"]) == {A.range, A.state("ukf2d"), B.truth}
    assert set(health["keys"][A.range]) == {
        *("hz", "age_s", "count", "lost", "expected", "restarts"),
        *("publishers", "warning"),
    }
    assert health["keys"][A.range]["publishers"] == 1 and health["warnings"] == []
    assert health["bad_payloads"] == 1
    assert health["connected_clients"] == 1 and len(health["clients"]) == 1
    assert client.get("/healthz").json()["connected_clients"] == 0


def test_a_page_subscribes_gets_history_then_frames_and_can_switch(
    client: TestClient, hub: Hub
) -> None:
    now = time.time()
    for i in range(20):
        hub.ingest(A.truth, truth_msg(now + 0.01 * i, 0.4))
        hub.ingest(B.truth, truth_msg(now + 0.01 * i, 0.9))
    with client.websocket_connect("/ws") as ws:
        hello, _ = receive(ws, "hello")
        assert hello["protocol"] == 1 and hello["stale_after_s"] > 0
        history, _ = receive(ws, "history")  # nothing asked: the preferred drone
        assert history["drone"] == "alpha"
        ws.send_text(json.dumps({"subscribe": "bravo"}))
        history, _ = receive(ws, "history")
        assert history["drone"] == "bravo"
        assert series_rows([history], "truth")[0][1] == 0.9
        hub.ingest(B.range, range_msg(now + 1.0, 0.95))
        data, _ = receive(ws, "data")
        assert data["drone"] == "bravo"
        assert series_rows([data], "range") == [[pytest.approx(now + 1.0), 0.95]]
        status, _ = receive(ws, "status")
        assert set(status["drones"]) == {"alpha", "bravo"}
        assert status["client"]["drone"] == "bravo"


@pytest.mark.parametrize(
    "bad",
    ["hello", '{"subscribe": "../etc"}', '{"subscribe": 1}', "[]", b"\x00\x01binary"],
)
def test_a_bad_message_gets_an_error_and_the_page_is_still_served(
    client: TestClient, hub: Hub, bad: str | bytes, caplog: pytest.LogCaptureFixture
) -> None:
    with client.websocket_connect("/ws") as ws:
        receive(ws, "hello")
        if isinstance(bad, bytes):
            ws.send_bytes(bad)
        else:
            ws.send_text(bad)
        error, _ = receive(ws, "error")
        assert error["error"]
        ws.send_text(json.dumps({"subscribe": "bravo"}))
        history, _ = receive(ws, "history")
        assert history["drone"] == "bravo"
    lines = [r.getMessage() for r in caplog.records if "ignored a bad message" in r.getMessage()]
    assert len(lines) == 1, lines
    assert not [r for r in caplog.records if r.levelname == "ERROR"]


def test_a_page_that_goes_away_is_forgotten(client: TestClient, hub: Hub) -> None:
    with client.websocket_connect("/ws") as ws:
        receive(ws, "hello")
        assert client.get("/healthz").json()["connected_clients"] == 1
    assert wait_until(lambda: not hub.clients, 5.0)
    assert client.get("/healthz").json()["connected_clients"] == 0
    with client.websocket_connect("/ws") as again:
        receive(again, "hello")
