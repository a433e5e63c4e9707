"""The flight controller's MAVLink link: URL spellings, opening it with pymavlink, reading frames,
and asking for the streams the IMU bridge needs.

URL spellings (``--mavlink``)::

    serial:/dev/ttyAMA0:115200   a serial port and its baud (the baud may be left out: 115200)
    /dev/ttyAMA0                 pymavlink's own spelling of a serial port; /dev/ttyACM0,57600
                                 gives the baud after a comma
    udpin:0.0.0.0:14550          listen for UDP datagrams (the FC, SITL or a router sends here)
    udpout:10.0.0.2:14550        send to that address (we speak first; the FC answers)
    udp:0.0.0.0:14550            pymavlink's older spelling of udpin
    tcp:HOST:5760                connect to a TCP server (SITL, a telemetry bridge)
    tcpin:0.0.0.0:5760           wait for one TCP connection
    flight.tlog                  a telemetry log, read back (nothing is sent)

Every spelling becomes one ``pymavlink.mavutil.mavlink_connection(device, baud=...,
source_system=..., source_component=..., dialect=...)`` call. pymavlink keeps the dialect in a
module global and picks MAVLink 1 or 2 from ``$MAVLINK20``; we always set MAVLINK20 so the
parser reads both v1 (0xFE) and v2 (0xFD) frames, and pass the dialect on every open.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import logging
import os
import select
import socket
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from pidrone.services.hardware.mavlink_imu import ATTITUDE, IMU_TYPES

DEFAULT_BAUD = 115200
DEFAULT_DIALECT = "ardupilotmega"
DEFAULT_SOURCE_SYSTEM = 255  # a ground station's id; the FC answers any


def checked_source_system(value: int) -> int:
    """``--source-system`` as MAVLink allows it (1..255); ValueError naming the flag else."""
    if not 1 <= value <= 255:
        raise ValueError(f"--source-system must be in 1..255, got {value}")
    return value


SOURCE_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: a companion computer on the drone
LOG_SUFFIXES = (".tlog", ".mavlink")
UDP_TCP_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")
CONNECT_TIMEOUT_S = 5.0
MAX_BATCH = 500  # messages read per poll, so a flood cannot starve the caller's timers

SPELLINGS = (
    "serial:/dev/ttyAMA0:115200, /dev/ttyAMA0, udpin:0.0.0.0:14550, udpout:HOST:14550, "
    "tcp:HOST:5760, tcpin:0.0.0.0:5760, or a FILE.tlog"
)


class LinkError(Exception):
    """The link could not be opened, or failed while in use: the message says why."""


@dataclass(frozen=True)
class LinkSpec:
    """A parsed ``--mavlink`` URL: ``device`` is what ``mavlink_connection`` is given."""

    url: str
    kind: str  # serial, udpin, udpout, tcp, tcpin, tlog
    device: str
    baud: int = DEFAULT_BAUD

    @property
    def is_log(self) -> bool:
        return self.kind == "tlog"


def parse_mavlink_url(url: str) -> LinkSpec:
    """Parse any spelling above; ``ValueError`` with the accepted spellings otherwise."""
    text = url.strip()
    if not text:
        raise ValueError(f"empty --mavlink URL; use one of {SPELLINGS}")
    if text.lower().endswith(LOG_SUFFIXES):
        return LinkSpec(url, "tlog", text.removeprefix("file:"))
    scheme, _, rest = text.partition(":")
    if scheme == "serial":
        return _serial_spec(url, rest, separator=":")
    if scheme in UDP_TCP_SCHEMES:
        host, port = _host_port(url, rest)
        kind = "udpin" if scheme == "udp" else scheme
        return LinkSpec(url, kind, f"{kind}:{host}:{port}")
    if text.startswith("/"):
        return _serial_spec(url, text, separator=",")
    raise ValueError(f"cannot read --mavlink {url!r}; use one of {SPELLINGS}")


def _serial_spec(url: str, rest: str, separator: str) -> LinkSpec:
    device, sep, baud_text = rest.rpartition(separator)
    if not sep or not baud_text.isdigit():
        device, baud_text = rest, str(DEFAULT_BAUD)
    baud = int(baud_text)
    if not device.startswith("/") or baud <= 0:
        raise ValueError(
            f"cannot read serial port and baud from {url!r}; e.g. serial:/dev/ttyAMA0:115200"
        )
    return LinkSpec(url, "serial", device, baud)


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"cannot read HOST:PORT from {url!r}; e.g. udpin:0.0.0.0:14550")
    return host, int(port_text)


def dialect_module(dialect: str) -> ModuleType:
    """pymavlink's MAVLink 2 module of ``dialect``; ``ValueError`` naming the choices."""
    try:
        return importlib.import_module(f"pymavlink.dialects.v20.{dialect}")
    except ImportError:
        folder = Path(importlib.import_module("pymavlink.dialects.v20").__file__ or "").parent
        known = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
        raise ValueError(
            f"unknown MAVLink dialect {dialect!r}; choose from {', '.join(known)}"
        ) from None


def _explain(spec: LinkSpec, exc: BaseException) -> str:
    """A one-line reason, with what to check for the usual serial-port failures."""
    code = getattr(exc, "errno", None)
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    if spec.kind == "serial":
        if code == errno.ENOENT:
            return (
                f"serial port {spec.device} does not exist: is the flight controller plugged "
                "in and the UART enabled? (ls /dev/serial* /dev/tty{AMA,ACM,USB}*)"
            )
        if code == errno.EACCES:
            return f"no permission to open {spec.device}: add this user to the dialout group"
    return reason


def stream_load(mavlink: ModuleType, messages: tuple[str, ...], hz: float) -> float:
    """Bytes a second that ``messages`` at ``hz`` take as MAVLink 2 frames (10-byte header,
    payload, 2-byte checksum)."""
    sizes = (getattr(mavlink, f"MAVLink_{name.lower()}_message").unpacker.size for name in messages)
    return hz * sum(size + 12 for size in sizes)


def serial_capacity(baud: int) -> float:
    """Bytes a second a serial line carries (8N1: ten bits a byte)."""
    return baud / 10.0


@contextlib.contextmanager
def _connect_timeout(seconds: float | None) -> Iterator[None]:
    """pymavlink's TCP connect blocks with no timeout (minutes, for a host that does not answer)
    and gives no way to set one: set the default for the sockets created meanwhile (it then
    makes them non-blocking itself)."""
    if seconds is None:
        yield
        return
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(seconds)
    try:
        yield
    finally:
        socket.setdefaulttimeout(previous)


class FlightControllerLink:
    """One open MAVLink connection and who answers on it.

    ``target`` is (system, component) of the first vehicle heartbeat seen; requests go there.
    """

    def __init__(
        self,
        spec: LinkSpec,
        dialect: str = DEFAULT_DIALECT,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
    ) -> None:
        self.spec = spec
        self.dialect = dialect
        self.mavlink = dialect_module(dialect)
        self.source_system = source_system
        self.conn: Any = None
        self.target: tuple[int, int] | None = None

    # -- opening and closing -----------------------------------------------------------------
    def open(self) -> None:
        """Open the port, socket or file; ``LinkError`` with a clear reason if it cannot."""
        os.environ["MAVLINK20"] = "1"  # parse MAVLink 2 and 1 frames (see the module doc)
        # Lazy: mavutil picks MAVLink 1 or 2 from $MAVLINK20 as it loads, and takes ~0.5 s.
        from pymavlink import mavutil

        spec = self.spec
        if spec.is_log and not Path(spec.device).is_file():
            raise LinkError(f"no such telemetry log: {spec.device}")
        options: dict[str, Any] = {
            "source_system": self.source_system,
            "source_component": SOURCE_COMPONENT,
            "dialect": self.dialect,
        }
        if spec.kind == "serial":
            options["baud"] = spec.baud
        if spec.kind == "tcp":
            # One attempt (we back off ourselves), and on EOF pymavlink re-dials once and
            # raises if the server is gone, instead of spinning on a dead socket.
            options.update(retries=0, autoreconnect=True)
        try:
            if spec.is_log:
                # A telemetry log is opened as one, never through mavlink_connection: that picks
                # a reader from the file name and *executes* any path containing "/bin/".
                mavutil.set_dialect(options.pop("dialect"))
                self.conn = mavutil.mavlogfile(spec.device, **options)
            else:
                with _connect_timeout(CONNECT_TIMEOUT_S if spec.kind == "tcp" else None):
                    self.conn = mavutil.mavlink_connection(spec.device, **options)
        except ImportError as exc:
            raise LinkError(
                f"serial links need the pyserial package ({exc}): pip install pyserial"
            ) from None
        except (OSError, ValueError) as exc:  # pyserial's SerialException is an OSError
            raise LinkError(_explain(spec, exc)) from None
        self.conn.robust_parsing = True
        self.conn.mav.robust_parsing = True  # corrupt bytes come back as BAD_DATA, never raise
        self.target = None

    def close(self) -> None:
        if self.conn is not None:
            with contextlib.suppress(OSError, AttributeError):  # a TCP socket already dropped
                self.conn.close()
            self.conn = None

    # -- reading -------------------------------------------------------------------------------
    def poll(self, timeout: float) -> list[Any]:
        """Every message that has arrived, waiting up to ``timeout`` s for the first one."""
        messages = self._drain()
        if not messages and self._wait_readable(timeout):
            messages = self._drain()
        return messages

    def next_log_message(self) -> Any | None:
        """The next message of a ``.tlog`` (``msg._timestamp``: recorded receive time, s), or
        None at its end."""
        return self._read_one()

    def _wait_readable(self, timeout: float) -> bool:
        fd = getattr(self.conn, "fd", None)
        if fd is None:
            return bool(self.conn.select(timeout))
        try:
            readable, _, _ = select.select([fd], [], [], timeout)
        except (OSError, ValueError) as exc:  # the descriptor was closed under us
            raise LinkError(f"the link closed: {exc}") from None
        return bool(readable)

    def _drain(self) -> list[Any]:
        messages: list[Any] = []
        while len(messages) < MAX_BATCH:
            msg = self._read_one()
            if msg is None:
                break
            messages.append(msg)
        return messages

    def _read_one(self) -> Any | None:
        try:
            return self.conn.recv_msg()
        except (OSError, ValueError, AttributeError) as exc:
            # OSError: a serial port unplugged, a TCP peer gone; AttributeError: pymavlink's
            # TCP socket already dropped after a failed re-dial.
            raise LinkError(_explain(self.spec, exc)) from None

    # -- who answers ---------------------------------------------------------------------------
    def is_vehicle_heartbeat(self, msg: Any) -> bool:
        """A heartbeat from an autopilot (not from a ground station, gimbal or companion)."""
        m = self.mavlink
        if msg.get_type() != "HEARTBEAT":
            return False
        not_vehicles = (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_TYPE_GIMBAL)
        if msg.type in not_vehicles or msg.autopilot == m.MAV_AUTOPILOT_INVALID:
            return False
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.target is None:
            self.target = source
        return source[0] == self.target[0]

    def from_target(self, msg: Any) -> bool:
        """Whether ``msg`` came from the system whose heartbeat we locked onto."""
        return self.target is not None and msg.get_srcSystem() == self.target[0]

    # -- writing -------------------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        """Say we are here, as a companion computer (some FCs only stream to a live peer)."""
        m = self.mavlink
        self.send(
            lambda mav: mav.heartbeat_send(
                m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE
            )
        )

    def request_interval(self, message: str, hz: float) -> None:
        """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL: stream ``message`` at ``hz``."""
        if self.target is None:
            raise LinkError("no heartbeat yet: do not know whom to ask")
        m = self.mavlink
        msg_id = getattr(m, f"MAVLINK_MSG_ID_{message}")
        interval_us = round(1e6 / hz)
        system, component = self.target
        params = dict.fromkeys(("param3", "param4", "param5", "param6", "param7"), 0)
        self.send(
            lambda mav: mav.command_long_send(
                target_system=system,
                target_component=component,
                command=m.MAV_CMD_SET_MESSAGE_INTERVAL,
                confirmation=0,
                param1=msg_id,
                param2=interval_us,
                **params,
            )
        )

    def send(self, write: Callable[[Any], None]) -> None:
        """Call ``write(mav)`` with pymavlink's sender (``mav.odometry_send(...)``); a failed
        write raises ``LinkError``. Nothing is sent on a telemetry log or a closed link."""
        if self.spec.is_log or self.conn is None:
            return
        try:
            write(self.conn.mav)
        except OSError as exc:
            raise LinkError(_explain(self.spec, exc)) from None

    def result_name(self, result: int) -> str:
        entry = self.mavlink.enums["MAV_RESULT"].get(result)
        return entry.name if entry is not None else f"result {result}"


class StreamRequester:
    """Asks the FC for ATTITUDE and one IMU message at ``rate_hz`` with SET_MESSAGE_INTERVAL,
    preferring HIGHRES_IMU, then SCALED_IMU, then RAW_IMU.

    It falls back to the next IMU message when the FC refuses one (COMMAND_ACK not ACCEPTED) or
    none comes within ``retry_s``; when data that was coming stops (the FC rebooted and forgot
    the request) it asks again from the top. Whatever IMU message does arrive is accepted.
    """

    def __init__(
        self,
        link: FlightControllerLink,
        rate_hz: float,
        log: logging.Logger,
        warn: Callable[[str, str], None],
        want_attitude: bool = True,
        retry_s: float = 2.0,
    ) -> None:
        self.link = link
        self.mavlink = link.mavlink
        self.rate_hz = rate_hz
        self.log = log
        self.warn = warn
        self.want_attitude = want_attitude
        self.retry_s = retry_s
        self.imu_index = 0
        self._pending: deque[str] = deque(maxlen=16)  # names asked for, oldest first
        self._asked_imu = self._asked_attitude = 0.0
        self._last_imu = self._last_attitude = 0.0
        self._got_imu = False

    @property
    def imu_type(self) -> str:
        return IMU_TYPES[self.imu_index]

    def start(self, now: float) -> None:
        """Ask for everything, from the most preferred IMU message (after a heartbeat)."""
        self.imu_index = 0
        if self.want_attitude:
            self._ask_attitude(now)
        self._ask_imu(now)
        wanted = f"ATTITUDE and {self.imu_type}" if self.want_attitude else self.imu_type
        self.log.info("asking the flight controller for %s at %g Hz", wanted, self.rate_hz)

    def _ask_attitude(self, now: float) -> None:
        self._pending.append(ATTITUDE)
        self.link.request_interval(ATTITUDE, self.rate_hz)
        self._asked_attitude = now

    def _ask_imu(self, now: float) -> None:
        self._pending.append(self.imu_type)
        self.link.request_interval(self.imu_type, self.rate_hz)
        self._asked_imu = now
        self._got_imu = False

    def on_message(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind in IMU_TYPES:
            self._last_imu = now
            self._got_imu = True
        elif kind == ATTITUDE:
            self._last_attitude = now
        elif kind == "COMMAND_ACK" and msg.command == self.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            asked = self._pending.popleft() if self._pending else "a message"
            if msg.result == self.mavlink.MAV_RESULT_ACCEPTED:
                self.log.debug("the flight controller accepted the interval of %s", asked)
                return
            self.log.info(
                "the flight controller refused to stream %s (%s)",
                asked,
                self.link.result_name(msg.result),
            )
            if asked == self.imu_type and not self._got_imu:
                self._next_imu(now, f"{asked} refused")

    def tick(self, now: float) -> None:
        """Re-ask for what has not come within ``retry_s``."""
        attitude_since = max(self._last_attitude, self._asked_attitude)
        if self.want_attitude and now - attitude_since > self.retry_s:
            self.warn("ask-attitude", f"no ATTITUDE for {self.retry_s:g} s: asking again")
            self._ask_attitude(now)
        if now - max(self._last_imu, self._asked_imu) > self.retry_s:
            if self._got_imu:  # it was coming and stopped: start over from the top
                self.imu_index = len(IMU_TYPES) - 1
                self._next_imu(now, f"IMU data stopped for {self.retry_s:g} s")
            else:
                self._next_imu(now, f"no {self.imu_type} within {self.retry_s:g} s")

    def _next_imu(self, now: float, why: str) -> None:
        self.imu_index = (self.imu_index + 1) % len(IMU_TYPES)
        self.warn(f"ask-{self.imu_type}", f"{why}: asking for {self.imu_type}")
        self._ask_imu(now)
