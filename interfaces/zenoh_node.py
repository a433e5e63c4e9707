"""The Zenoh backend of the Node runtime: a real session, wall-clock time.

Callbacks run directly on the thread of Zenoh that receives the sample (``indirect=False``):
zenoh-python's default gives every subscription a thread of its own, which let an IMU reading
overtake the range reading published just before it. Now messages that come over one
connection are handled one at a time, in the order they were sent; messages from different
processes (a range driver and an IMU bridge) can still arrive concurrently, which is why the
handout's ``in_callback`` flag exists. Keep callbacks short: a slow one holds up that connection
for this process. Closing undeclares subscribers and publishers before the session, which is
what lets a service exit promptly on SIGINT.

A queued subscription (``queued=True``, the dashboard's intake of every drone's 1 kHz IMU) is
the cheaper path for thousands of messages a second: Zenoh puts its samples in a bounded FIFO
without taking the GIL, and one thread of the node empties every queued subscription's FIFO in
turn, sleeping ``QUEUE_POLL_S`` when all are empty. Measured here at 12k samples a second: 12 µs
of CPU a sample against 30 µs for a callback that Zenoh's thread calls (which has to take the
GIL for each sample and contends for it with the process's other threads).

**Streams: reliable, dropped only for a subscriber that stopped reading.** Every publisher of a
service (``Publisher``: sensors, truth, states, analysis) is declared ``RELIABLE`` with
congestion control ``DROP`` (``congestion_control``), priority ``DATA``, not express. Zenoh
keeps one transmission pipeline per link (per subscribing process), here 16 batches of 64 KB
for priority ``DATA`` (``transport.DATA_QUEUE_BATCHES``; Zenoh's default of 2 lost 12 estimates
to a recorder starved of CPU in a 10x burst with both cores busy), and a message joins the
current batch until it is full. So ``DROP`` only drops on the link to a process over 1 MB
behind (a dashboard stopped in a debugger, a viewer piped into a paused pager, a recorder
without CPU for many seconds), and only for that process; the publisher waits at most
``wait_before_drop`` (1 ms) once, then drops at once while that link stays full. ``BLOCK``
would make a stalled viewer stall the estimator (up to 5 s, Zenoh's ``wait_before_close``,
then the link is closed), which is worse than the viewer losing messages it could not read;
what a subscriber loses is counted from ``header.seq`` (``pidrone.interfaces.seq_gaps``), never
silent. The player
(``publish_raw``: ``pidrone play``, possibly at ``--speed 0``) is no estimator and publishes
``BLOCK``: as fast as possible means as fast as its slowest subscriber takes the log, never
faster with messages dropped. Every put carries ``source_info`` (the publisher's entity id, its
session's id and eid, and a per-publisher count), so a subscriber tells a restarted publisher
(a new session) and two publishers on one key apart (``subscribe_raw_with_source``).

**Joining the mesh before publishing.** A peer that joins the rendezvous learns of the other
peers by gossip and links to each of them some milliseconds later; Zenoh peers do not forward
for each other, so until a link is up a put reaches only the peers linked already. A service
restarted next to a running recorder lost its first estimates to the recorder that way while a
viewer linked sooner had them (``tests/faults/test_restarts.py`` on a busy machine). So each
node declares a liveliness token and a queryable under ``MESH_PREFIX`` (a verbatim chunk: no
``pidrone/**`` subscription or query sees it) and, in default loopback mode, waits after
opening until every pidrone node that any node it reaches knows of has answered its query
(``_join_mesh``). A node answers over the same link on which it sent its declarations when the
link came up, so an answer means its subscribers are known here too. Bounded by
``MESH_TIMEOUT_S``. A node that takes the rendezvous over (its holder stopped) knows nobody
when it opens, and the peers left behind reconnect to the port on their own back-off (0.1-4 s
later): its first messages reached none of them. So each loopback node writes itself into its
rendezvous' ``MeshRegister`` too, and a joining node also waits for every live node named
there (the first node of a rendezvous finds nobody). Through a router (``--connect``,
``--config``) nothing of this is declared: the router knows every subscriber.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from pidrone.interfaces.keys import Keys, default_drone_name
from pidrone.interfaces.node import Node, Rate, RawCallback, SourcedCallback
from pidrone.interfaces.transport import open_session
from pidrone.interfaces.transport_options import TransportOptions

QUEUE_SAMPLES = 1 << 16  # per queued subscription (~4 s of 4 drones x 1 kHz); full: Zenoh waits
QUEUE_POLL_S = 0.005  # the drain thread's sleep when every queue is empty
QUEUE_BATCH = 512  # samples taken from one queue before the next queue's turn
MESH_PREFIX = "pidrone/@node"  # + "/<session id>": each node's liveliness token and queryable
MESH_TIMEOUT_S = 5.0  # the longest a joining node waits for the other nodes' links
MESH_POLL_S = 0.02
MESH_EVENTS = 1024  # token events kept between two queries (a node's start or end is one)
SOURCE_SN_MODULUS = 1 << 32  # SourceInfo's source_sn is a u32


class MeshRegister:
    """The live loopback pidrone nodes of this user on one rendezvous: a file per node in one
    folder, ``<rendezvous>@<session id>``, with its pid and its process's start time (a pid
    the kernel has given to another process since is no node). Best effort: a folder that
    cannot be written, or is not this user's, names nobody."""

    def __init__(self, directory: Path, rendezvous: str) -> None:
        self.directory = directory
        self.prefix = re.sub(r"[^A-Za-z0-9.]+", "_", rendezvous) + "@"

    @classmethod
    def of(cls, rendezvous: str) -> MeshRegister:
        base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())
        return cls(base / f"pidrone-{os.getuid()}-mesh", rendezvous)

    def add(self, zid: str) -> None:
        pid = os.getpid()
        staged = self.directory / f".{self.prefix}{zid}"
        try:
            self.directory.mkdir(mode=0o700, exist_ok=True)
            if self.directory.stat().st_uid == os.getuid():
                staged.write_text(f"{pid} {_started(pid)}\n")
                os.replace(staged, self.directory / f"{self.prefix}{zid}")  # never half read
        except OSError:
            pass

    def remove(self, zid: str) -> None:
        with contextlib.suppress(OSError):
            (self.directory / f"{self.prefix}{zid}").unlink()

    def live(self) -> set[str]:
        """The session ids of this rendezvous' nodes whose process still runs; the files of
        every node whose process is gone (killed: no close), whatever its rendezvous, go."""
        try:
            entries = [e for e in self.directory.iterdir() if not e.name.startswith(".")]
        except OSError:
            return set()
        found = set()
        for entry in entries:
            try:
                pid, started = (int(field) for field in entry.read_text().split())
            except (OSError, ValueError):
                pid, started = -1, -1
            if pid <= 0 or _started(pid) != started:
                with contextlib.suppress(OSError):
                    entry.unlink()
            elif entry.name.startswith(self.prefix):
                found.add(entry.name.removeprefix(self.prefix))
        return found


def _started(pid: int) -> int:
    """When process ``pid`` started (clock ticks after boot; 0 without /proc), -1 if it
    does not exist."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except FileNotFoundError:
        if Path("/proc/self").exists():
            return -1
    except (OSError, IndexError, ValueError):
        return -1
    try:  # no /proc (macOS): whether the pid exists is all there is to know
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return -1
    except PermissionError:
        pass
    return 0


def congestion_control(raw: bool) -> zenoh.CongestionControl:
    """How our publishers meet a full link (see the module's docstring): a service's never
    blocks, the player's (``raw``) waits for its slowest subscriber."""
    return zenoh.CongestionControl.BLOCK if raw else zenoh.CongestionControl.DROP


def source_of(sample: zenoh.Sample) -> str | None:
    """The publisher a sample names in its ``source_info`` (``<session id>/<entity id>``, an
    opaque id), None when it names none (a plain zenoh publisher). About 3 µs a sample: the
    raw subscriptions that ask for it (recorder, doctor) pay it, the dashboard's queued intake
    does not."""
    info = sample.source_info
    if info is None:
        return None
    source = info.source_id
    zid: Any = source.zid  # the stub omits ZenohId.__bytes__, the cheaper half of __str__
    return f"{bytes(zid).hex()}/{source.eid}"


class WallRate(Rate):
    """rospy.Rate on the monotonic clock; after a long stall it re-anchors instead of
    bursting to catch up."""

    def __init__(self, node: ZenohNode, hz: float) -> None:
        super().__init__(hz)
        self._node = node
        self._next = time.monotonic() + self.period

    def sleep(self) -> None:
        delay = self._next - time.monotonic()
        if delay > 0:
            self._node.sleep(delay)
            self._next += self.period
        else:
            self._next = time.monotonic() + self.period


class ZenohNode(Node):
    """A Node over a real Zenoh session. Declares the liveliness token
    ``pidrone/<drone>/alive/<name>`` for as long as it is open."""

    def __init__(
        self,
        name: str,
        drone: str | None = None,
        transport: TransportOptions | None = None,
    ) -> None:
        super().__init__(name, drone or default_drone_name())
        self.transport = transport or TransportOptions()
        self.session = open_session(self.transport, self.log)
        self._subscribers: list[zenoh.Subscriber] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        # Per key: the SourceInfo fields of its publisher, [entity id, puts so far].
        self._sources: dict[str, list] = {}
        self._lock = threading.Lock()
        # Held across each put: zenoh refuses to undeclare a publisher while another thread is
        # inside its put() ("RuntimeError: Already borrowed"), so close() waits for it.
        self._put_lock = threading.Lock()
        self._closed = False
        # Queued subscriptions: (subscriber, deliver), replaced (never mutated) under _lock so
        # the drain thread can iterate it; _drain_lock is held while a subscriber's queue is
        # emptied, so undeclaring never meets a try_recv on another thread.
        self._queued: tuple[tuple[zenoh.Subscriber, RawCallback], ...] = ()
        self._drain_lock = threading.RLock()
        self._drain_stop = threading.Event()
        self._drainer: threading.Thread | None = None
        self._token = self.session.liveliness().declare_token(self.keys.alive(name))
        self._device_tokens: dict[str, zenoh.LivelinessToken] = {}
        self._nodes: set[str] = set()  # session ids of the pidrone nodes linked to this one
        self._mesh_lock = threading.Lock()
        self._mesh: list[zenoh.Subscriber | zenoh.Queryable | zenoh.LivelinessToken] = []
        self._register: MeshRegister | None = None
        if self.transport.is_default_loopback:
            # Only local peers need it: through a router (a classroom) every subscriber is
            # known to the router before the first put.
            self._mesh = self._declare_mesh()
            self._register = MeshRegister.of(self.transport.rendezvous)
            self._register.add(str(self.session.info.zid()))
            self._join_mesh(MESH_TIMEOUT_S)

    # -- the mesh ------------------------------------------------------------------------------
    def _declare_mesh(self) -> list[zenoh.Subscriber | zenoh.Queryable | zenoh.LivelinessToken]:
        """This node's token and queryable under ``MESH_PREFIX``, and the liveliness subscriber
        whose events make ``_nodes``: what ``_join_mesh`` of a node that joins later asks."""
        me = str(self.session.info.zid())
        own_key = f"{MESH_PREFIX}/{me}"
        # The tokens come into a channel, read only when a query comes: a Python callback on
        # liveliness would run on a Zenoh thread that holds its routing tables while it waits
        # for the GIL, and a thread of ours declaring a publisher meanwhile (with the GIL)
        # would wait for those tables: a deadlock (the likely cause of analytics once hanging
        # on SIGINT in a fuzz run, as the services beside it closed).
        watcher = self.session.liveliness().declare_subscriber(
            f"{MESH_PREFIX}/*", zenoh.handlers.RingChannel(MESH_EVENTS), history=True
        )

        def on_query(query: zenoh.Query) -> None:
            with self._mesh_lock:
                try:
                    while (sample := watcher.try_recv()) is not None:
                        zid = str(sample.key_expr).rsplit("/", 1)[1]
                        if sample.kind == zenoh.SampleKind.DELETE:
                            self._nodes.discard(zid)
                        elif zid != me:
                            self._nodes.add(zid)
                except zenoh.ZError:  # closing: the watcher is undeclared
                    pass
                nodes = sorted(self._nodes)
            query.reply(own_key, json.dumps(nodes))

        queryable = self.session.declare_queryable(own_key, on_query)
        # close() undeclares them in this order, the watcher under _mesh_lock
        return [queryable, watcher, self.session.liveliness().declare_token(own_key)]

    def _join_mesh(self, timeout: float) -> bool:
        """Wait until every pidrone node known to the nodes this one reaches, and every live one
        its rendezvous' register names, has answered it (see the module's docstring); False
        when ``timeout`` ran out first (logged)."""
        me = str(self.session.info.zid())
        deadline = time.monotonic() + timeout
        waiting: set[str] = set()
        # Those registered when this node opened, as long as they live: not one that starts
        # while this one waits (it waits for this one instead).
        registered = self._register.live() if self._register is not None else set()
        while True:
            answered: set[str] = set()
            known: set[str] = set()
            for reply in self.session.get(f"{MESH_PREFIX}/*", timeout=min(timeout, 1.0)):
                if reply.ok is None:
                    continue
                answered.add(str(reply.ok.key_expr).rsplit("/", 1)[1])
                try:
                    known.update(str(z) for z in json.loads(reply.ok.payload.to_bytes()))
                except (ValueError, TypeError):
                    continue  # not one of ours: it cannot say whom it knows
            if registered and self._register is not None:
                registered &= self._register.live()
            waiting = (known | registered) - answered - {me}
            if not waiting:
                return True
            if time.monotonic() > deadline or self._shutdown.wait(MESH_POLL_S):
                self.log.info(
                    "not yet linked to %d pidrone node(s) after %g s: their first messages "
                    "from this one may be lost",
                    len(waiting),
                    timeout,
                )
                return False

    def now(self) -> float:
        return time.time()

    def rate(self, hz: float) -> Rate:
        return WallRate(self, hz)

    def _subscribe_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            deliver(str(sample.key_expr), sample.payload.to_bytes())

        return self._declare_callback_subscriber(key, on_sample)

    def _subscribe_sourced_raw(self, key: str, deliver: SourcedCallback) -> Callable[[], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            deliver(str(sample.key_expr), sample.payload.to_bytes(), source_of(sample))

        return self._declare_callback_subscriber(key, on_sample)

    def _declare_callback_subscriber(
        self, key: str, on_sample: Callable[[zenoh.Sample], None]
    ) -> Callable[[], None]:
        sub = self.session.declare_subscriber(
            key, zenoh.handlers.Callback(on_sample, indirect=False)
        )
        with self._lock:
            self._subscribers.append(sub)

        def cancel() -> None:
            with self._lock:
                listed = self._forget(sub)
            if listed:
                sub.undeclare()

        return cancel

    def _forget(self, sub: zenoh.Subscriber) -> bool:
        """Take ``sub`` off the list (under ``_lock``); False when it was not on it: close() has
        taken it, and undeclared it there, with the session."""
        if not any(s is sub for s in self._subscribers):
            return False
        self._subscribers = [s for s in self._subscribers if s is not sub]
        return True

    def _subscribe_queued_raw(self, key: str, deliver: RawCallback) -> Callable[[], None]:
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(QUEUE_SAMPLES))
        entry = (sub, deliver)
        with self._lock:
            self._subscribers.append(sub)
            self._queued = (*self._queued, entry)
            if self._drainer is None:
                self._drainer = threading.Thread(
                    target=self._drain, name=f"{self.name}-queued-intake", daemon=True
                )
                self._drainer.start()

        def cancel() -> None:
            with self._drain_lock, self._lock:
                self._queued = tuple(e for e in self._queued if e is not entry)
                listed = self._forget(sub)
            if listed:
                sub.undeclare()

        return cancel

    def _drain(self) -> None:
        """The queued subscriptions' thread: deliver what their FIFOs hold, batch by batch."""
        while not self._drain_stop.is_set():
            delivered = 0
            for entry in self._queued:
                with self._drain_lock:
                    if self._drain_stop.is_set():
                        return
                    if not any(e is entry for e in self._queued):
                        continue  # cancelled meanwhile: its subscriber is undeclared
                    delivered += self._deliver_queued(*entry)
            if not delivered:
                self._drain_stop.wait(QUEUE_POLL_S)

    def _deliver_queued(self, sub: zenoh.Subscriber, deliver: RawCallback) -> int:
        """Up to ``QUEUE_BATCH`` samples of ``sub``'s queue to ``deliver``; how many there were."""
        for taken in range(QUEUE_BATCH):
            try:
                sample = sub.try_recv()
            except zenoh.ZError:  # a callback cancelled this subscription: nothing more comes
                return taken
            if sample is None:
                return taken
            key = str(sample.key_expr)
            try:
                deliver(key, sample.payload.to_bytes())
            except Exception as exc:  # the callbacks' own are contained in deliver already
                self.warn.warning(f"queued:{key}", f"delivery on {key!r} failed: {exc!r}")
        return QUEUE_BATCH

    def _declare_publisher(self, key: str, raw: bool = False) -> None:
        with self._lock:
            if key not in self._publishers:
                publisher = self.session.declare_publisher(
                    key,
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=congestion_control(raw),
                    priority=zenoh.Priority.DATA,
                    express=False,
                )
                self._publishers[key] = publisher
                self._sources[key] = [publisher.id, 0]

    def publish_raw(self, key: str, payload: bytes) -> None:
        """``Node.publish_raw``, on a publisher that waits for a slow subscriber (``BLOCK``)
        rather than drop: the player's."""
        if key not in self._publishers:
            self._declare_publisher(key, raw=True)
        super().publish_raw(key, payload)

    def _put(self, key: str, payload: bytes) -> None:
        with self._put_lock:
            if self._closed:
                return
            publisher = self._publishers.get(key)
            if publisher is None:
                self._declare_publisher(key)
                publisher = self._publishers[key]
            source = self._sources[key]
            source[1] = sn = (source[1] + 1) % SOURCE_SN_MODULUS
            publisher.put(payload, source_info=zenoh.SourceInfo(source[0], sn))

    def _device_changed(self, device: str, online: bool) -> None:
        with self._lock:
            if self._closed:
                return
            token = self._device_tokens.pop(device, None)
            if online:
                key = self.keys.device(device)
                self._device_tokens[device] = self.session.liveliness().declare_token(key)
        if token is not None:
            token.undeclare()

    def has_subscribers(self, key: str) -> bool:
        publisher = self._publishers.get(key)
        if publisher is None:
            return False
        return publisher.matching_status.matching  # type: ignore[attr-defined]  # stub says bool

    def alive_services(self, drone: str = "*", timeout: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens currently declared (``pidrone/<drone>/alive/*``)."""
        return self._liveliness(Keys(drone).alive(), timeout)

    def online_devices(self, drone: str = "*", timeout: float = 1.0) -> list[str]:
        """Keys of the devices that answer (``pidrone/<drone>/device/*``)."""
        return self._liveliness(Keys(drone).device(), timeout)

    def _liveliness(self, key: str, timeout: float) -> list[str]:
        replies = self.session.liveliness().get(key, timeout=timeout)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self) -> None:
        if self._register is not None:  # nobody joining from now on waits for this node
            self._register.remove(str(self.session.info.zid()))
        self.shutdown()
        self._drain_stop.set()
        drainer = self._drainer
        if drainer is not None and drainer is not threading.current_thread():
            drainer.join(timeout=5.0)
        with self._put_lock, self._drain_lock, self._lock:
            if self._closed:
                return
            self._closed = True
            subscribers, self._subscribers = self._subscribers, []
            publishers, self._publishers = list(self._publishers.values()), {}
            devices, self._device_tokens = list(self._device_tokens.values()), {}
        entities: list[zenoh.Subscriber | zenoh.Publisher | zenoh.LivelinessToken | zenoh.Queryable]
        entities = [*subscribers, *publishers, *devices, self._token, *self._mesh]
        watcher = self._mesh[1] if self._mesh else None
        for entity in entities:
            try:
                if entity is watcher:
                    with self._mesh_lock:  # a query being answered may be reading it
                        entity.undeclare()
                else:
                    entity.undeclare()
            except zenoh.ZError as exc:
                self.log.debug("undeclare failed during close: %s", exc)
        self.session.close()
