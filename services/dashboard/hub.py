"""The dashboard's hub: from Zenoh callbacks to batched WebSocket frames, never blocking either.

    Zenoh threads   ingest(key, msg): one row into a pending list and the key's traffic
                    counters, under one lock; O(1) per message
    event loop      pump(), every FRAME_PERIOD_S: the pending rows go into each drone's history
                    (the last HISTORY_S seconds) and into one JSON data frame per drone, which
                    is offered to every client watching that drone
    each client     a bounded queue of frames, emptied by its own sender task; a client slower
                    than the stream loses its oldest frames (counted), and nobody else does

The row each message makes, its series and the rate cap on a series are in
:mod:`pidrone.services.dashboard.series`. A frame carries columns, ``{"range": [[t...], [z...]],
...}``, which is what the page's charts take. IMU readings are counted (rates, silence) but not
forwarded: no view draws them. A series thinned to ``MAX_SERIES_HZ`` for the pages still has
every message counted.

Every message's ``header.seq`` is counted per key (``pidrone.interfaces.seq_gaps``): the rates
panel shows, beside each key's rate, how many messages it lost since the dashboard started and
how often its publisher started over (a restart is no loss). The queued intake does not read
who published a message (``source_info`` would cost it about 3 µs a sample, a quarter of what
it spends on one now), so a key's publishers are one stream here: a restarted service reads as
a restart by its seqs (back to 0), two services on one key as restarts and losses. What tells
the two apart is the tools' (``pidrone.services.publishers``): two ``header.seq`` sequences
that run at the same time are two publishers; the panel and ``/healthz`` then carry a warning
on that key, and the log says so once, as ``pidrone hz`` and ``doctor`` do.

The protocol a page speaks is one message, ``{"subscribe": "<drone>"}``; that and each page's
bounded queue are in :mod:`pidrone.services.dashboard.clients`.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from collections.abc import Callable

from pidrone.interfaces import (
    Node,
    camera_pose_t,
    flow_t,
    ground_truth_7d_t,
    ground_truth_t,
    imu_t,
    innovation_t,
    range_t,
    state_t,
    ukf_stats_t,
)
from pidrone.interfaces.keys import ANY, Keys, Kind, parse
from pidrone.interfaces.node import ThrottledLog
from pidrone.interfaces.seq_gaps import GapCounter
from pidrone.services.dashboard.clients import Client, ClientMessageError
from pidrone.services.dashboard.intake import RATE_WINDOW_S, DroneInfo, KeyIntake
from pidrone.services.dashboard.nis import (
    NIS_BOUND_95,
    NIS_MEAN_BAND,
    NIS_WINDOW,
    view_mode,
)
from pidrone.services.dashboard.series import (
    HISTORY_S,
    Columns,
    History,
    RateCap,
    Row,
    finite,
    series_row,
)
from pidrone.services.dashboard.topview import compact, top_row
from pidrone.services.publishers import Sources

PROTOCOL_VERSION = 1
FRAME_PERIOD_S = 0.075  # data frames to the pages: ~13 a second
STATUS_PERIOD_S = 1.0  # rates, silences and counters
STALE_AFTER_S = 2.0  # the page shows "no data for N s" for a key silent longer than this
MAX_PENDING_ROWS = 200_000  # rows waiting for the pump; past this (a stalled loop) they drop

log = logging.getLogger("pidrone.dashboard")

KeySummary = dict[str, object]  # one key's line of the rates panel and /healthz


def dumps(obj: object) -> str:
    """Compact JSON; every value was checked finite where it came in (JSON has no NaN)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class Hub:
    """Everything the dashboard knows, and the pages it serves.

    ``ingest`` and ``reject`` are called on Zenoh's threads; everything else on the event loop.
    ``preferred_drone`` is shown to a page that has not chosen one, once it has been heard
    (else the first drone heard is)."""

    def __init__(
        self,
        preferred_drone: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.preferred_drone = preferred_drone
        self._clock = clock
        self._wall_clock = wall_clock
        self.started = clock()
        self.warn = ThrottledLog(log)
        # Shared with Zenoh's threads, under _lock:
        self._lock = threading.Lock()
        self._pending: list[tuple[str, str, Row]] = []
        self._drones: dict[str, DroneInfo] = {}  # in the order first heard
        self._intake: dict[str, KeyIntake] = {}  # read without the lock, written under it
        self._gaps = GapCounter()  # losses per key, from header.seq
        self._sources = Sources(forget_after_s=RATE_WINDOW_S)  # publishers per key, from seqs
        self.messages_received = 0
        self.bad_payloads = 0
        self.rows_thinned = 0
        self.rows_dropped = 0  # the pending list was full: the event loop is stalled
        self.non_finite = 0
        # Event loop only:
        self.histories: dict[str, History] = {}
        self.clients: dict[int, Client] = {}
        self._client_ids = itertools.count(1)
        self.rows_forwarded = 0
        self._history_frames: dict[str, str] = {}  # drone -> its history frame, until rows come
        self._warned: set[str] = set()  # keys whose two publishers the log has named

    # -- Zenoh threads ---------------------------------------------------------------------
    def ingest(self, key: str, msg: object) -> None:
        """Take one decoded message heard on the concrete ``key``."""
        intake = self._intake.get(key) or self._first_heard(key)
        if intake is None:
            return
        parsed = intake.parsed
        series, row = series_row(parsed.kind, parsed.name, msg)
        top = top_row(parsed.kind, parsed.name, msg) if intake.top is not None else None
        now = self._clock()
        header = getattr(msg, "header", None)
        if header is not None:
            self._sources.note(key, header.seq, header.frame_id, now=now)
        with self._lock:
            self.messages_received += 1
            intake.traffic.add(now)
            if header is not None:
                self._gaps.add(key, header.seq)
            if top is not None:
                self._take_top(intake, *top)
            if row is None:
                return
            if not finite(row):
                self.non_finite += 1
                return
            if parsed.kind == Kind.ANALYSIS and row[2] > 0:
                tally = intake.info.coverage.setdefault(parsed.name, [0, 0])
                tally[0] += abs(row[1]) <= row[2]
                tally[1] += 1
            elif intake.nis is not None:
                row = (*row, intake.nis.add(row[1]))
            cap = intake.cap
            if cap is None:
                cap = intake.cap = RateCap(now)
            if not cap.allow(now):
                self.rows_thinned += 1
            elif len(self._pending) >= MAX_PENDING_ROWS:
                self.rows_dropped += 1
            else:
                self._pending.append((parsed.drone, series, row))

    def _take_top(self, intake: KeyIntake, series: str, row: Row) -> None:
        """Queue a row of the top view, one per 1 / TOP_HZ s of header time (under _lock)."""
        if not finite(row):
            self.non_finite += 1
        elif intake.top is not None and intake.top.allow(row[0]):
            if intake.parsed.kind == Kind.STATE:
                intake.info.estimators_7d.add(intake.parsed.name)
            if len(self._pending) >= MAX_PENDING_ROWS:
                self.rows_dropped += 1
            else:
                self._pending.append((intake.parsed.drone, series, compact(row)))

    def _first_heard(self, key: str) -> KeyIntake | None:
        """What ``ingest`` keeps of a key it has not heard before (its drone is registered)."""
        parsed = parse(key)
        if parsed is None:
            return None
        with self._lock:
            known = self._intake.get(key)  # another thread was first
            if known is not None:
                return known
            info = self._drones.get(parsed.drone)
            if info is None:
                info = self._drones[parsed.drone] = DroneInfo()
            if parsed.kind in (Kind.STATE, Kind.ANALYSIS):
                info.estimators.add(parsed.name)
            intake = self._intake[key] = KeyIntake(parsed, info)
        return intake

    def reject(self, key: str) -> None:
        """Count a payload on ``key`` that did not decode (the node has logged it)."""
        with self._lock:
            self.bad_payloads += 1

    # -- event loop: clients -----------------------------------------------------------------
    def connect(self, peer: str = "") -> Client:
        client = Client(next(self._client_ids), peer)
        self.clients[client.id] = client
        client.offer(
            dumps(
                {
                    "type": "hello",
                    "protocol": PROTOCOL_VERSION,
                    "frame_period_s": FRAME_PERIOD_S,
                    "status_period_s": STATUS_PERIOD_S,
                    "history_s": HISTORY_S,
                    "stale_after_s": STALE_AFTER_S,
                    "nis": {"window": NIS_WINDOW, "band": NIS_MEAN_BAND, "bound": NIS_BOUND_95},
                    "drones": self.drones(),
                    "default_drone": self.default_drone(),
                }
            )
        )
        return client

    def disconnect(self, client: Client) -> None:
        self.clients.pop(client.id, None)
        client.close()

    def close_clients(self) -> None:
        for client in list(self.clients.values()):
            self.disconnect(client)

    def watch(self, client: Client, drone: str) -> None:
        """Show ``client`` the drone ``drone`` from now on: its history first, then its frames.
        A drone not heard yet is fine: its rows come when it starts."""
        client.drone = drone
        frame = self._history_frames.get(drone)
        if frame is None:
            history = self.histories.get(drone)
            series = history.columns() if history else {}
            frame = dumps({"type": "history", "drone": drone, "series": series})
            self._history_frames[drone] = frame
        client.offer(frame)

    def bad_message(self, client: Client, error: ClientMessageError) -> None:
        """A page sent something outside the protocol: tell it, log it once, keep serving it."""
        client.bad_messages += 1
        self.warn.warning(
            f"bad-message:{client.id}",
            f"dashboard client {client.id} ({client.peer or 'unknown'}): ignored a bad "
            f"message: {error}",
        )
        client.offer(dumps({"type": "error", "error": str(error)}))

    # -- event loop: the pump ----------------------------------------------------------------
    def pump(self) -> None:
        """Move the pending rows into the histories and out to the clients, one frame per
        drone. Clients that follow the default drone are given it first (with its history as
        it was before these rows, so nothing reaches them twice)."""
        default = self.default_drone()
        if default is not None:
            for client in self.clients.values():
                if client.drone is None:
                    self.watch(client, default)
        with self._lock:
            pending, self._pending = self._pending, []
        batches: dict[str, dict[str, Columns]] = {}
        for drone, series, row in pending:
            history = self.histories.get(drone)
            if history is None:
                history = self.histories[drone] = History()
            history.add(series, row)
            columns = batches.setdefault(drone, {}).get(series)
            if columns is None:
                columns = batches[drone][series] = [[] for _ in row]
            for column, value in zip(columns, row, strict=True):
                column.append(value)
        for history in self.histories.values():
            history.trim()
        if pending:
            self._history_frames.clear()  # they were built from the histories before these rows
        sent = self._wall_clock()
        for drone, series_columns in batches.items():
            watchers = [c for c in self.clients.values() if c.drone == drone]
            if not watchers:
                continue
            frame = dumps({"type": "data", "drone": drone, "sent": sent, "series": series_columns})
            rows = sum(len(columns[0]) for columns in series_columns.values())
            for client in watchers:
                client.offer(frame)
                self.rows_forwarded += rows

    def publish_status(self) -> None:
        """Rates, silences and counters to every page (each with its own counters); a key that
        has two publishers now is logged once, until it has one again."""
        status = self.status()
        self._log_shared_keys()
        for client in self.clients.values():
            client.offer(dumps({"type": "status", **status, "client": client.summary()}))

    # -- snapshots -----------------------------------------------------------------------------
    def drones(self) -> list[str]:
        with self._lock:
            return list(self._drones)

    def default_drone(self) -> str | None:
        with self._lock:
            if self.preferred_drone in self._drones:
                return self.preferred_drone
            return next(iter(self._drones), None)

    def _snapshot(self) -> tuple[dict[str, KeySummary], dict[str, DroneInfo], dict[str, int]]:
        now = self._clock()
        shared = self.shared_keys()
        with self._lock:
            keys: dict[str, KeySummary] = {}
            for key, intake in sorted(self._intake.items()):
                publishers, warning = shared.get(key, (1, None))
                keys[key] = {
                    **intake.traffic.summary(now),
                    **self._losses(key),
                    "publishers": publishers,
                    "warning": warning,
                }
            drones = {name: info.copy() for name, info in self._drones.items()}
            counters = {
                "messages_received": self.messages_received,
                "bad_payloads": self.bad_payloads,
                "rows_thinned": self.rows_thinned,
                "rows_dropped": self.rows_dropped,
                "non_finite": self.non_finite,
            }
        return keys, drones, counters

    def shared_keys(self) -> dict[str, tuple[int, str]]:
        """The keys two or more publishers share now (heard in the last ``RATE_WINDOW_S``):
        how many, and the one-line warning ``pidrone hz`` gives."""
        since = self._clock() - RATE_WINDOW_S
        shared = {}
        for key in self._sources.heard():
            publishers = self._sources.publishers(key, since)
            warning = self._sources.warning(key, since) if publishers else None
            if warning is not None:
                shared[key] = (len(publishers), warning)
        return shared

    def _losses(self, key: str) -> dict[str, int]:
        """``key``'s losses for the rates panel (under ``_lock``)."""
        gaps = self._gaps[key]
        return {"lost": gaps.lost, "expected": gaps.expected, "restarts": gaps.restarts}

    def status(self) -> dict[str, object]:
        """The status frame's body: per drone its estimators (and which of them are 7-D: the
        top view's), keys, ±1σ coverage, NIS under its 95 % bound, and what its UKF Analysis
        view shows (``view_mode``)."""
        keys, drones, counters = self._snapshot()
        keys_of: dict[str, dict[str, KeySummary]] = {name: {} for name in drones}
        ages: dict[str, dict[str, float]] = {name: {} for name in drones}
        for key, summary in keys.items():
            parsed = parse(key)
            if parsed is not None and parsed.drone in keys_of:
                keys_of[parsed.drone][key] = summary
                age, kinds = float(summary["age_s"]), ages[parsed.drone]  # type: ignore[arg-type]
                kinds[parsed.kind] = min(age, kinds.get(parsed.kind, age))
        by_drone: dict[str, dict[str, object]] = {
            name: {
                "estimators": sorted(info.estimators),
                "estimators_7d": sorted(info.estimators_7d),
                "coverage": {
                    est: {"inside": inside, "count": count}
                    for est, (inside, count) in sorted(info.coverage.items())
                },
                "nis": {
                    est: {"inside": nis.inside, "count": nis.count}
                    for est, nis in sorted(info.nis.items())
                },
                "view": view_mode(ages[name], STALE_AFTER_S),
                "keys": keys_of[name],
            }
            for name, info in drones.items()
        }
        return {
            "now": self._wall_clock(),
            "drones": by_drone,
            "default_drone": self.default_drone(),
            "clients": len(self.clients),
            **counters,
        }

    def _log_shared_keys(self) -> None:
        """Log a key that has two publishers now, once, until it has one again: whichever of
        the status frames and /healthz sees it first (a stalled loop must not miss it)."""
        shared = self.shared_keys()
        for key in sorted(shared.keys() - self._warned):
            log.warning("%s", shared[key][1])
        self._warned = set(shared)

    def health(self) -> dict[str, object]:
        """``GET /healthz``: every key with its rate, silence, count and publishers; drones,
        estimators, bad payloads, the connected clients with their frame counters, and the
        warnings (two publishers on one key)."""
        keys, drones, counters = self._snapshot()
        self._log_shared_keys()
        return {
            "status": "ok",
            "uptime_s": round(self._clock() - self.started, 1),
            "drones": list(drones),
            "estimators": {name: sorted(info.estimators) for name, info in drones.items()},
            "keys": keys,
            "warnings": [summary["warning"] for summary in keys.values() if summary["warning"]],
            **counters,
            "rows_forwarded": self.rows_forwarded,
            "connected_clients": len(self.clients),
            "clients": [client.summary() for client in self.clients.values()],
            "frame_period_s": FRAME_PERIOD_S,
            "stale_after_s": STALE_AFTER_S,
        }


# -- from Zenoh --------------------------------------------------------------------------------
def subscribed_keys() -> list[tuple[str, type]]:
    """The key expressions the dashboard listens to, every drone's, with their types."""
    everyone = Keys(ANY)
    return [
        (everyone.range, range_t),
        (everyone.imu, imu_t),
        (everyone.flow, flow_t),
        (everyone.camera_pose, camera_pose_t),
        (everyone.truth, ground_truth_t),
        (everyone.truth_7d, ground_truth_7d_t),
        (everyone.state(), state_t),
        (everyone.analysis(), ukf_stats_t),
        (everyone.innovation(), innovation_t),
    ]


def feed(node: Node, hub: Hub) -> None:
    """Subscribe ``hub`` to every drone's sensors, truth, states, analysis and innovations.

    Queued: a classroom's IMUs at 1 kHz are tens of thousands of messages a second, which a
    callback per message on the transport's thread could not keep up with on a 2-core machine;
    the few ms a message waits in the queue are nothing next to the 75 ms frame period."""
    for key_expr, msg_type in subscribed_keys():
        node.subscribe_keyed(key_expr, msg_type, hub.ingest, on_reject=hub.reject, queued=True)
