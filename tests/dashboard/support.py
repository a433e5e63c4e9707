"""Helpers of the dashboard suite: messages, a dashboard process, WebSocket clients.

The dashboard runs as ``python -m pidrone.services.dashboard`` (what ``pidrone dashboard`` and
``pidrone up --dashboard`` run) on a rendezvous and an HTTP port of its own.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import ClientConnection, connect

from pidrone.interfaces import (
    Keys,
    camera_pose_t,
    encode,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
    innovation_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.services.dashboard.clients import Client
from tests.support.bus import Bus
from tests.support.ports import free_port
from tests.support.processes import Proc, Processes
from tests.support.waiting import wait_until

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "out" / "test-artifacts" / "dashboard"
DASHBOARD = ["-m", "pidrone.services.dashboard"]
LOG_LINE = "dashboard on http://"


# -- messages ----------------------------------------------------------------------------------
def _stamp(msg: object, t: float, seq: int, frame: str) -> None:
    msg.header.utime = round(t * 1e6)  # type: ignore[attr-defined]
    msg.header.seq = seq  # type: ignore[attr-defined]
    msg.header.frame_id = frame  # type: ignore[attr-defined]


def range_msg(t: float, z: float, seq: int = 0) -> range_t:
    msg = range_t()
    _stamp(msg, t, seq, "range_sensor")
    msg.range, msg.min_range, msg.max_range = z, 0.0, 3.0
    return msg


def imu_msg(t: float, accel_z: float, seq: int = 0) -> imu_t:
    msg = imu_t()
    _stamp(msg, t, seq, "body_z_up")
    msg.orientation = [1.0, 0.0, 0.0, 0.0]
    msg.angular_velocity = [0.0, 0.0, 0.0]
    msg.linear_acceleration = [0.0, 0.0, accel_z]
    return msg


def truth_msg(t: float, z: float, seq: int = 0) -> ground_truth_t:
    msg = ground_truth_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.z, msg.z_dot, msg.z_ddot = z, 0.0, 0.0
    return msg


def state_msg(t: float, estimator: str, z: float, var: float, seq: int = 0) -> state_t:
    msg = state_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.estimator = estimator
    msg.n = 2
    msg.mean = [z, 0.0]
    msg.covariance = [[var, 0.0], [0.0, var]]
    return msg


def state_7d_msg(
    t: float,
    estimator: str,
    x: float,
    y: float,
    yaw: float,
    cov_xy: list[list[float]],
    seq: int = 0,
) -> state_t:
    """A 7-D state ([x, y, z, ẋ, ẏ, ż, ψ]) at height 0.4 m with ``cov_xy`` as its x, y block
    (the rest of the covariance diagonal, 1e-4)."""
    msg = state_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.estimator = estimator
    msg.n = 7
    msg.mean = [x, y, 0.4, 0.0, 0.0, 0.0, yaw]
    msg.covariance = [[1e-4 if i == j else 0.0 for j in range(7)] for i in range(7)]
    for i in range(2):
        msg.covariance[i][:2] = cov_xy[i]
    return msg


def truth_7d_msg(t: float, x: float, y: float, yaw: float, seq: int = 0) -> ground_truth_7d_t:
    msg = ground_truth_7d_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.x, msg.y, msg.z, msg.yaw = x, y, 0.4, yaw
    return msg


def camera_msg(
    t: float, x: float, y: float, yaw: float, valid: bool, seq: int = 0
) -> camera_pose_t:
    msg = camera_pose_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.x, msg.y, msg.yaw, msg.valid = (x, y, yaw, True) if valid else (0.0, 0.0, 0.0, False)
    return msg


def analysis_msg(t: float, estimator: str, error: float, stddev: float, seq: int = 0):
    msg = ukf_stats_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.estimator = estimator
    msg.error, msg.stddev = error, stddev
    return msg


def innovation_msg(t: float, estimator: str, y: float, s: float, seq: int = 0) -> innovation_t:
    """One range update of a 2-state filter: innovation ``y``, its variance ``s``."""
    msg = innovation_t()
    _stamp(msg, t, seq, "world_z_up")
    msg.estimator, msg.sensor = estimator, "range"
    msg.n, msg.prior_mean, msg.prior_covariance = 2, [0.4, 0.0], [[1e-4, 0.0], [0.0, 1e-4]]
    msg.m, msg.innovation, msg.innovation_covariance = 1, [y], [[s]]
    return msg


def flight(keys: Keys, t: float, z: float, seq: int) -> list[tuple[str, bytes]]:
    """One instant of a drone: range, IMU, truth, a ukf2d state and its analysis (the UKF's
    error is 1 mm, its σ 2 mm, so every error lies inside ±1σ)."""
    return [
        (keys.truth, encode(truth_msg(t, z, seq))),
        (keys.range, encode(range_msg(t, z + 0.01, seq))),
        (keys.imu, encode(imu_msg(t, 0.0, seq))),
        (keys.state("ukf2d"), encode(state_msg(t, "ukf2d", z + 0.001, 4e-6, seq))),
        (keys.analysis("ukf2d"), encode(analysis_msg(t, "ukf2d", 0.001, 0.002, seq))),
    ]


FLIGHT_KINDS = ("truth/state", "sensor/range", "sensor/imu", "state/ukf2d", "analysis/ukf2d")


def publish_flight(bus: Bus, keys: Keys, count: int, start: float | None = None) -> float:
    """``count`` instants 10 ms apart (header time) on ``keys``' drone; returns the last time.
    A short pause after each: Zenoh's default congestion control drops what a full queue
    cannot take, and the tests count every message."""
    t0 = time.time() if start is None else start
    for i in range(count):
        for key, payload in flight(keys, t0 + 0.01 * i, 0.4 + 0.001 * i, i):
            bus.put(key, payload)
        time.sleep(0.002)
    return t0 + 0.01 * (count - 1)


class Feeder:
    """Publishes a drone's flight in a thread until stopped: ``per_tick`` instants every
    10 ms (1: about the real rates; 10: a 1 kHz drone, thinned by the dashboard)."""

    def __init__(self, bus: Bus, keys: Keys, per_tick: int = 1) -> None:
        self.bus = bus
        self.keys = keys
        self.per_tick = per_tick
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.instants = 0

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            for _ in range(self.per_tick):
                for key, payload in flight(self.keys, time.time(), 0.4, self.instants):
                    self.bus.put(key, payload)
                self.instants += 1

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


# -- the hub without a network ---------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def frames(client: Client) -> list[dict]:
    """Every frame queued for ``client``, decoded (JSON with no NaN, as browsers need)."""

    async def take() -> list[str]:
        out = []
        while client.queued:
            out.append(await client.next_frame())
        return out

    texts = asyncio.run(take())
    return [json.loads(t, parse_constant=pytest.fail) for t in texts]


# -- the dashboard process -------------------------------------------------------------------
@dataclass
class Dashboard:
    """A running dashboard: its process, address and a plain Zenoh session beside it."""

    proc: Proc
    port: int
    bus: Bus | None = None  # None for a dashboard whose data comes from services
    http: httpx.Client = field(init=False)

    def __post_init__(self) -> None:
        self.http = httpx.Client(base_url=self.url, timeout=5.0)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def health(self) -> dict:
        response = self.http.get("/healthz")
        response.raise_for_status()
        return response.json()

    def wait_health(self, predicate: Callable[[dict], bool], timeout: float = 15.0) -> dict:
        """Poll /healthz until ``predicate`` holds; fail with the last answer otherwise."""
        last: dict = {}

        def check() -> bool:
            nonlocal last
            last = self.health()
            return predicate(last)

        assert wait_until(check, timeout, 0.1), f"/healthz never matched: {json.dumps(last)}"
        return last

    def client(self) -> ClientConnection:
        return connect(self.ws_url, open_timeout=10, close_timeout=2)

    def close(self) -> None:
        self.http.close()


def dashboard_argv(port: int, *args: str) -> list[str]:
    return [sys.executable, *DASHBOARD, "--port", str(port), "--no-browser", *args]


def start_dashboard(procs: Processes, *args: str, name: str = "dashboard") -> tuple[Proc, int]:
    """Start a dashboard on a free HTTP port; return once it says it serves."""
    port = free_port()
    proc = procs.start(dashboard_argv(port, *args), name)
    proc.wait_for_stderr(LOG_LINE, timeout=20.0)
    return proc, port


@dataclass
class Frames:
    """What one WebSocket client received, decoded."""

    items: list[dict] = field(default_factory=list)

    def of(self, kind: str) -> list[dict]:
        return [f for f in self.items if f["type"] == kind]


def receive_until(
    ws: ClientConnection, predicate: Callable[[dict], bool], timeout: float = 10.0
) -> Frames:
    """Receive frames until one satisfies ``predicate``; fail when ``timeout`` passes first."""
    frames = Frames()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            frame = json.loads(ws.recv(timeout=max(0.05, deadline - time.monotonic())))
        except TimeoutError:
            break
        frames.items.append(frame)
        if predicate(frame):
            return frames
    kinds = [f["type"] for f in frames.items]
    raise AssertionError(f"no matching frame within {timeout:g} s; got {kinds[-20:]}")


def series_rows(frames: list[dict], series: str) -> list[list[float]]:
    """The rows of ``series`` over ``frames`` (history and data), as [t, v...] lists."""
    rows: list[list[float]] = []
    for frame in frames:
        columns = frame.get("series", {}).get(series)
        if columns:
            rows += [list(row) for row in zip(*columns, strict=True)]
    return rows


# -- a client that stops reading ---------------------------------------------------------------
def stalled_client(port: int, drone: str) -> socket.socket:
    """A WebSocket client that subscribes to ``drone`` and then never reads, with a tiny
    receive buffer: the server's sends to it back up within seconds."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    sock.settimeout(5.0)
    answer = sock.recv(1024)
    assert answer.startswith(b"HTTP/1.1 101"), answer
    sock.sendall(masked_text_frame(json.dumps({"subscribe": drone})))
    return sock


def masked_text_frame(text: str) -> bytes:
    """One client-to-server WebSocket text frame (clients must mask, RFC 6455 §5.3)."""
    payload = text.encode()
    assert len(payload) < 126
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return bytes([0x81, 0x80 | len(payload)]) + mask + masked
