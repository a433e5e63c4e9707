"""A simulated flight controller that speaks MAVLink 2 (or 1) over UDP.

It behaves as ArduPilot or PX4 do towards a companion computer: a HEARTBEAT at 1 Hz; nothing
else until asked; a COMMAND_LONG ``MAV_CMD_SET_MESSAGE_INTERVAL`` is answered with a
COMMAND_ACK and the message is then streamed (HIGHRES_IMU, SCALED_IMU, RAW_IMU, ATTITUDE),
``time_boot_ms`` / ``time_usec`` advancing from its boot. The motion is known (``Motion``): a
constant tilt, a vertical acceleration, an optional shake, an accelerometer bias and noise, so a
test knows what the bridge must publish.

It also takes what a companion computer sends it: every ODOMETRY (``pidrone run fc_feed``) is
kept, with the FC's boot time and this machine's time at its arrival (``odometry``,
``on_odometry``; ``--record-odometry FILE.jsonl`` writes one JSON object a line). ``autopilot``
says which autopilot its HEARTBEAT claims to be ("ardupilot" or "px4"), and SYSTEM_TIME
(``time_boot_ms``) streams on request like the IMU messages.

Faults on demand: ``stop_heartbeats()``, ``go_silent()`` (link loss, both ways), ``reboot()``
(time restarts from 0 and the requested streams are forgotten, as on a real FC),
``inject_bad_samples("nan" | "saturated")``, ``send_corrupt_bytes()``, ``send_foreign_frames()``
(frames of other dialects), ``mavlink1=True`` (MAVLink 1 framing), ``boot_ms_start`` near 2**32
(the 49.7-day wrap) and ``refuse`` (message names it will not stream: COMMAND_ACK DENIED).

Its length is one job, one flight controller on one socket: its loop, its controls and faults
and its answers to commands share one state (streams, requests, faults, ODOMETRY received)
under one lock. Its manual use, ``pidrone sim-fc``, is
:mod:`pidrone.services.hardware.mavlink_sim_fc`, which only starts it. What it sends is built
by :mod:`pidrone.services.hardware.mavlink_fc_model`; ``.tlog`` files are written by
:mod:`pidrone.services.hardware.mavlink_tlog`.
"""

from __future__ import annotations

import contextlib
import json
import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from pidrone.services.hardware.mavlink_fc_model import (
    STREAMABLE,
    FcModel,
    Motion,
    foreign_frames,
    pack,
)
from pidrone.services.hardware.mavlink_imu import IMU_TYPES

DEFAULT_STREAM_HZ = 10.0  # what an interval of 0 ("the default rate") means here


@dataclass(frozen=True)
class OdometryRecord:
    """One ODOMETRY the simulated FC received: when (its boot time and this machine's Unix
    time, µs), from whom, and the message's fields by name."""

    boot_us: int
    unix_us: int
    source: tuple[int, int]
    fields: dict[str, Any]

    def to_json(self) -> str:
        """One line of JSON; NaN (MAVLink's "unknown") becomes null."""

        def clean(value: Any) -> Any:
            if isinstance(value, float) and not math.isfinite(value):
                return None
            if isinstance(value, list | tuple):
                return [clean(v) for v in value]
            return value

        record = {"boot_us": self.boot_us, "unix_us": self.unix_us, "source": self.source}
        return json.dumps(record | {k: clean(v) for k, v in self.fields.items()})


@dataclass(frozen=True)
class IntervalRequest:
    """One SET_MESSAGE_INTERVAL the simulated FC received."""

    message: str
    interval_us: float
    source: tuple[int, int]


class _Sink:
    """The file pymavlink's ``MAVLink.send`` writes to: a UDP datagram to the bridge."""

    def __init__(self, fc: SimFlightController) -> None:
        self._fc = fc

    def write(self, data: bytes) -> None:
        self._fc._sendto(data)


@dataclass
class _Streams:
    period_s: dict[str, float] = field(default_factory=dict)
    due: dict[str, float] = field(default_factory=dict)


class SimFlightController:
    """A MAVLink flight controller on a UDP socket of 127.0.0.1, sending to ``target``
    (where the bridge listens with ``udpin:``). Runs in a thread: ``start()``/``stop()``, or
    use it as a context manager."""

    def __init__(
        self,
        target: tuple[str, int],
        motion: Motion | None = None,
        *,
        seed: int = 0,
        mavlink1: bool = False,
        system_id: int = 1,
        component_id: int = 1,
        boot_ms_start: int = 0,
        refuse: Iterable[str] = (),
        heartbeat_hz: float = 1.0,
        heartbeats: bool = True,
        on_request: Callable[[IntervalRequest], None] | None = None,
        autopilot: str = "ardupilot",
        on_odometry: Callable[[OdometryRecord], None] | None = None,
    ) -> None:
        self.target = target
        self.model = FcModel(motion or Motion(), seed, autopilot=autopilot)
        self.mavlink1 = mavlink1
        self.refuse = frozenset(refuse)
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.on_request = on_request
        self.on_odometry = on_odometry
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = apm.MAVLink(_Sink(self), system_id, component_id)
        self.system_id = system_id
        self._parser = apm.MAVLink(None)
        self._parser.robust_parsing = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._streams = _Streams()
        self._requests: list[IntervalRequest] = []
        self._odometry: list[OdometryRecord] = []
        self._faults: list[str] = []
        self.sent: Counter[str] = Counter()
        self.heartbeats = heartbeats
        self.silent = False
        self._silent_until = 0.0
        self._boot_monotonic = time.monotonic()
        self._boot_offset_us = boot_ms_start * 1000
        self._next_heartbeat = 0.0

    @property
    def address(self) -> tuple[str, int]:
        """Where the simulated FC sends from (and listens for commands)."""
        return self.sock.getsockname()

    def boot_us(self, now: float | None = None) -> int:
        """Microseconds since the simulated FC booted."""
        now = time.monotonic() if now is None else now
        return round((now - self._boot_monotonic) * 1e6) + self._boot_offset_us

    # -- life --------------------------------------------------------------------------------
    def start(self) -> SimFlightController:
        self._thread = threading.Thread(target=self._run, name="sim-fc", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sock.close()

    def __enter__(self) -> SimFlightController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- controls ----------------------------------------------------------------------------
    @property
    def requests(self) -> list[IntervalRequest]:
        with self._lock:
            return list(self._requests)

    @property
    def odometry(self) -> list[OdometryRecord]:
        """Every ODOMETRY received so far, oldest first."""
        with self._lock:
            return list(self._odometry)

    @property
    def streaming(self) -> dict[str, float]:
        """The messages it streams now, and at what rate (Hz)."""
        with self._lock:
            return {name: 1.0 / period for name, period in self._streams.period_s.items()}

    def stop_heartbeats(self) -> None:
        self.heartbeats = False

    def resume_heartbeats(self) -> None:
        self.heartbeats = True

    def go_silent(self) -> None:
        """Link loss: nothing is sent and nothing heard until ``resume()``."""
        self.silent = True

    def resume(self) -> None:
        self.silent = False
        self.heartbeats = True

    def set_motion(self, motion: Motion) -> None:
        with self._lock:
            self.model.motion = motion

    def reboot(self, downtime_s: float = 0.3) -> None:
        """Go quiet for ``downtime_s``, then boot again: time from 0, no streams requested."""
        with self._lock:
            now = time.monotonic()
            self._silent_until = now + downtime_s
            self._boot_monotonic = now + downtime_s
            self._boot_offset_us = 0
            self._streams = _Streams()

    def inject_bad_samples(self, fault: str, count: int = 1) -> None:
        """Spoil the next ``count`` IMU samples: "nan" (HIGHRES_IMU) or "saturated"."""
        if fault not in ("nan", "saturated"):
            raise ValueError(f"unknown fault {fault!r}: 'nan' or 'saturated'")
        with self._lock:
            self._faults.extend([fault] * count)

    def send_raw(self, data: bytes) -> None:
        self._sendto(data)

    def send_corrupt_bytes(self) -> None:
        """Line noise, a frame cut short and a frame with a wrong checksum."""
        good = pack(self.mav, self.model.heartbeat(), self.mavlink1)
        bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
        self._sendto(bytes(self.model.rng.integers(0, 256, 40, dtype=np.uint8)))
        self._sendto(good[: len(good) // 2])
        self._sendto(bad_crc)

    def send_foreign_frames(self) -> None:
        for frame in foreign_frames():
            self._sendto(frame)

    # -- the loop ----------------------------------------------------------------------------
    def _sendto(self, data: bytes) -> None:
        with contextlib.suppress(OSError):  # nobody listens (ICMP refused): an FC goes on
            self.sock.sendto(data, self.target)

    def _send(self, msg: Any) -> None:
        self.mav.send(msg, force_mavlink1=self.mavlink1)
        self.sent[msg.get_type()] += 1

    def _quiet(self, now: float) -> bool:
        return self.silent or now < self._silent_until

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            self._receive(now)
            if not self._quiet(now):
                if self.heartbeats and now >= self._next_heartbeat:
                    self._send(self.model.heartbeat())
                    self._next_heartbeat = now + self.heartbeat_period
                self._send_due_streams(now)
            select.select([self.sock], [], [], self._time_to_next(now))

    def _time_to_next(self, now: float) -> float:
        """Seconds until something is due (at most 20 ms, so controls take effect soon)."""
        upcoming = [now + 0.02]
        if not self._quiet(now):
            if self.heartbeats:
                upcoming.append(self._next_heartbeat)
            with self._lock:
                upcoming.extend(self._streams.due.values())
        return max(min(upcoming) - time.monotonic(), 0.0)

    def _send_due_streams(self, now: float) -> None:
        with self._lock:
            streams = self._streams
            for name, period in streams.period_s.items():
                if now < streams.due[name]:
                    continue
                # Behind by more than a period (a stall): re-anchor instead of bursting.
                due = streams.due[name] + period
                streams.due[name] = due if due > now else now + period
                fault = self._faults.pop(0) if self._faults and name in IMU_TYPES else None
                self._send(self.model.message(name, self.boot_us(now), fault))

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            if self._quiet(now):
                continue
            for msg in self._parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG":
                    self._command(msg, now)
                elif msg.get_type() == "ODOMETRY":
                    self._odometry_received(msg)

    def _odometry_received(self, msg: Any) -> None:
        fields = {name: getattr(msg, name) for name in msg.get_fieldnames()}
        record = OdometryRecord(
            self.boot_us(),
            time.time_ns() // 1000,
            (msg.get_srcSystem(), msg.get_srcComponent()),
            fields,
        )
        with self._lock:
            self._odometry.append(record)
        if self.on_odometry is not None:
            self.on_odometry(record)

    def _command(self, msg: Any, now: float) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        if msg.command != apm.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = apm.MAV_RESULT_UNSUPPORTED
        else:
            result = self._set_interval(msg, now)
        self._send(
            self.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _set_interval(self, msg: Any, now: float) -> int:
        entry = apm.mavlink_map.get(int(msg.param1))
        name = entry.msgname if entry is not None else f"id {int(msg.param1)}"
        request = IntervalRequest(name, msg.param2, (msg.get_srcSystem(), msg.get_srcComponent()))
        with self._lock:
            self._requests.append(request)
        if self.on_request is not None:
            self.on_request(request)
        if name not in STREAMABLE or name in self.refuse:
            return apm.MAV_RESULT_DENIED
        with self._lock:
            if msg.param2 < 0:  # -1: stop streaming it
                self._streams.period_s.pop(name, None)
                self._streams.due.pop(name, None)
            else:
                period = msg.param2 / 1e6 if msg.param2 > 0 else 1.0 / DEFAULT_STREAM_HZ
                self._streams.period_s[name] = period
                self._streams.due[name] = now
        return apm.MAV_RESULT_ACCEPTED


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])
