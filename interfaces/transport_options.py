"""The flags every pidrone program shares for joining Zenoh, and the options they make.

:mod:`pidrone.interfaces.transport` builds the Zenoh configs from these options and opens the
sessions.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
RENDEZVOUS_ENV = "PIDRONE_RENDEZVOUS"
MODES = ("peer", "client", "router")
CLIENT_CONNECT_TIMEOUT_MS = 15_000


def _rendezvous_from_env() -> str:
    return os.environ.get(RENDEZVOUS_ENV, DEFAULT_RENDEZVOUS)


@dataclass(frozen=True)
class TransportOptions:
    """How a program joins Zenoh. ``rendezvous`` defaults to ``$PIDRONE_RENDEZVOUS`` as it is
    when the options are made, else ``DEFAULT_RENDEZVOUS``."""

    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: Path | None = None
    rendezvous: str = field(default_factory=_rendezvous_from_env)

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
        default=_rendezvous_from_env(),
        metavar="ENDPOINT",
        help=f"loopback meeting point of local peers (default {DEFAULT_RENDEZVOUS}, "
        f"or ${RENDEZVOUS_ENV})",
    )


def options_from_args(args: argparse.Namespace) -> TransportOptions:
    return TransportOptions(
        args.mode, tuple(args.connect), tuple(args.listen), args.config, args.rendezvous
    )
