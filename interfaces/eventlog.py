"""LCM event logs (the format ``lcm-logger`` writes): the channel of each event is its Zenoh key.

A log is a scenario: the simulator writes one offline, the recorder writes one live, and the
replay backend, the player and the grader read them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import lcm

Event = tuple[int, str, bytes]  # (utime, key, payload)


class EventLogError(OSError):
    """A log that cannot be opened or read."""


def read_events(path: str | Path) -> list[Event]:
    """Every event of the log at ``path``, in file order."""
    return list(iter_events(path))


def iter_events(path: str | Path) -> Iterator[Event]:
    path = Path(path)
    if not path.is_file():
        raise EventLogError(f"no such log file: {path}")
    try:
        log = lcm.EventLog(str(path), "r")
    except (OSError, ValueError) as exc:
        raise EventLogError(f"cannot open {path} as an LCM log: {exc}") from None
    try:
        while True:
            try:
                event = log.read_next_event()
            except (OSError, ValueError) as exc:
                raise EventLogError(f"{path} is corrupt after {log.size()} bytes: {exc}") from None
            if event is None:
                return
            yield int(event.timestamp), str(event.channel), bytes(event.data)
    finally:
        log.close()


class EventLogWriter:
    """Write events to an LCM log; refuses to overwrite an existing file unless asked."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (pass --force to overwrite)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._log = lcm.EventLog(str(self.path), "w", overwrite=True)
        self.count = 0

    def write(self, utime: int, key: str, payload: bytes) -> None:
        self._log.write_event(int(utime), key, payload)
        self.count += 1

    def close(self) -> None:
        self._log.close()

    def __enter__(self) -> EventLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
