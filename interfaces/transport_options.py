"""The flags every pidrone program shares for joining Zenoh, and the options they make.

argparse only: a command's ``--help`` shows these flags without importing zenoh or anything of
the transport itself (:mod:`pidrone.interfaces.transport` builds the Zenoh configs from these
options and opens the sessions), nor ``dataclasses``, which imports ``inspect``.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable
from pathlib import Path

DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
RENDEZVOUS_ENV = "PIDRONE_RENDEZVOUS"
MODES = ("peer", "client", "router")
CLIENT_CONNECT_TIMEOUT_MS = 15_000


class TransportOptions:
    """How a program joins Zenoh. ``rendezvous`` defaults to ``$PIDRONE_RENDEZVOUS`` as it is
    when the options are made, else ``DEFAULT_RENDEZVOUS``."""

    __slots__ = ("config", "connect", "listen", "mode", "rendezvous")
    _NAMES = ("mode", "connect", "listen", "config", "rendezvous")  # in the order of __init__

    def __init__(
        self,
        mode: str | None = None,
        connect: Iterable[str] = (),
        listen: Iterable[str] = (),
        config: Path | None = None,
        rendezvous: str | None = None,
    ) -> None:
        self.mode = mode
        self.connect = list(connect)
        self.listen = list(listen)
        self.config = config
        self.rendezvous = rendezvous or os.environ.get(RENDEZVOUS_ENV, DEFAULT_RENDEZVOUS)

    def _fields(self) -> tuple[object, ...]:
        return tuple(getattr(self, name) for name in self._NAMES)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TransportOptions) and other._fields() == self._fields()

    __hash__ = None  # type: ignore[assignment]  # mutable, as the dataclass it replaces was

    def __repr__(self) -> str:
        values = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._NAMES)
        return f"TransportOptions({values})"

    @property
    def is_default_loopback(self) -> bool:
        return (
            self.config is None
            and not self.connect
            and not self.listen
            and self.mode in (None, "peer")
        )

    def to_argv(self) -> list[str]:
        """The flags that reproduce these options in a child process."""
        argv: list[str] = []
        if self.mode:
            argv += ["--mode", self.mode]
        for endpoint in self.connect:
            argv += ["--connect", endpoint]
        for endpoint in self.listen:
            argv += ["--listen", endpoint]
        if self.config:
            argv += ["--config", str(self.config)]
        argv += ["--rendezvous", self.rendezvous]
        return argv


def add_transport_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "transport (Zenoh)",
        "Default: peer mode on loopback, no multicast, meeting at the rendezvous endpoint.",
    )
    group.add_argument(
        "--mode", choices=MODES, help="Zenoh mode (default: peer; client with --connect)"
    )
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    group.add_argument(
        "--config",
        type=Path,
        metavar="FILE.json5",
        help="a Zenoh JSON5 config file; the flags above override it",
    )
    group.add_argument(
        "--rendezvous",
        default=os.environ.get(RENDEZVOUS_ENV, DEFAULT_RENDEZVOUS),
        metavar="ENDPOINT",
        help=f"loopback meeting point of local peers (default {DEFAULT_RENDEZVOUS}, "
        f"or ${RENDEZVOUS_ENV})",
    )


def options_from_args(args: argparse.Namespace) -> TransportOptions:
    return TransportOptions(args.mode, args.connect, args.listen, args.config, args.rendezvous)
