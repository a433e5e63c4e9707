"""Who is on the bus, as this session's routing tables know it: ``pidrone topic info``'s view of
the other sessions (``pidrone.services.tools.topics``).

Zenoh keeps, in each session's admin space (``@/<zid>/**``), the subscribers and liveliness
tokens of the sessions it routes to, each with its session id. A peer knows those of the whole
mesh; a client knows none, and can only ask whether anyone subscribes to a key at all (a
publisher's matching status).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import zenoh

from pidrone.interfaces.keys import parse


@dataclass(frozen=True)
class Session:
    """A Zenoh session, and the pidrone service it runs when its liveliness token says so."""

    session: str
    drone: str | None = None
    service: str | None = None

    def label(self) -> str:
        if self.service is None:  # no liveliness token of its seen (or a client cannot see)
            return f"session {self.session}"
        return f"{self.drone}/{self.service} (session {self.session})"

    def as_json(self) -> dict[str, str | None]:
        return {"session": self.session, "drone": self.drone, "service": self.service}


class AdminView:
    """What this session's routing tables know (its admin space, ``@/<zid>/**``): the
    subscribers and liveliness tokens of the other sessions, each with its session id. A peer
    knows those of the whole mesh; a client knows none (``known`` is False)."""

    def __init__(self, session: zenoh.Session, timeout: float = 1.0) -> None:
        self.own = str(session.zid())
        self.subscribers: list[tuple[str, list[str]]] = []  # (key expression, sessions)
        self.services: dict[str, tuple[str, str]] = {}  # session -> (drone, service)
        prefix = f"@/{self.own}/"
        for reply in session.get(f"{prefix}**", timeout=timeout):
            if reply.ok is None:
                continue
            key = str(reply.ok.key_expr)
            _whatami, _, rest = key[len(prefix) :].partition("/")
            kind, _, expression = rest.partition("/")
            if kind not in ("subscriber", "token"):
                continue
            try:
                holders = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            sessions = sorted(
                {str(z) for part in ("routers", "peers", "clients") for z in holders.get(part, [])}
                - {self.own}
            )
            if kind == "subscriber":
                self.subscribers.append((expression, sessions))
            else:
                parsed = parse(expression)
                if parsed is not None and parsed.kind == "alive":
                    for zid in sessions:
                        self.services[zid] = (parsed.drone, parsed.name)
        self.known = bool(self.subscribers or self.services)

    def session(self, zid: str) -> Session:
        drone, service = self.services.get(zid, (None, None))
        return Session(zid, drone, service)

    def subscribers_of(self, key: str) -> list[tuple[Session, str]]:
        """The sessions subscribed to an expression that takes ``key``, and that expression."""
        found = []
        for expression, sessions in self.subscribers:
            try:
                if not zenoh.KeyExpr(expression).intersects(zenoh.KeyExpr(key)):
                    continue
            except zenoh.ZError:
                continue
            found += [(self.session(zid), expression) for zid in sessions]
        return sorted(found, key=lambda item: (item[0].service or "~", item[0].session))


def remote_subscribers(session: zenoh.Session, key: str, wait_s: float = 0.5) -> bool:
    """Whether any other session subscribes to ``key``, when the admin space cannot say who
    (a client): a publisher's matching status, declared for the question alone."""
    publisher = session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)

    def matched() -> bool:
        return bool(publisher.matching_status.matching)  # type: ignore[attr-defined]  # stub: bool

    try:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not matched():
            time.sleep(0.05)
        return matched()
    finally:
        publisher.undeclare()
