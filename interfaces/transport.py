"""How a pidrone process joins Zenoh: one set of flags for every program, one config builder.

Default (no flags): **peer mode on loopback, multicast scouting off**. The first pidrone process
on the machine listens on the rendezvous endpoint (``tcp/127.0.0.1:7447``); later ones find it
taken, listen on an ephemeral loopback port instead and connect to it. Gossip then meshes the
peers, so they keep talking when the first one exits, and whichever process starts next takes
the rendezvous over. A plain zenoh session with ``connect: tcp/127.0.0.1:7447`` reaches them.

Classroom: ``--connect tcp/ROUTER:7447`` (client mode to a router), or ``--config FILE.json5``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
RENDEZVOUS_ENV = "PIDRONE_RENDEZVOUS"
MODES = ("peer", "client", "router")
CLIENT_CONNECT_TIMEOUT_MS = 15_000


@dataclass
class TransportOptions:
    mode: str | None = None
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config: Path | None = None
    rendezvous: str = field(
        default_factory=lambda: os.environ.get(RENDEZVOUS_ENV, DEFAULT_RENDEZVOUS)
    )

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
    return TransportOptions(
        mode=args.mode,
        connect=list(args.connect),
        listen=list(args.listen),
        config=args.config,
        rendezvous=args.rendezvous,
    )


def _base_config(opts: TransportOptions) -> zenoh.Config:
    if opts.config is not None:
        if not opts.config.exists():
            raise FileNotFoundError(f"Zenoh config file not found: {opts.config}")
        conf = zenoh.Config.from_file(str(opts.config))
    else:
        conf = zenoh.Config()
        # No multicast: works on a laptop with no network and never leaks onto a classroom LAN.
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _set(conf: zenoh.Config, path: str, value: object) -> None:
    conf.insert_json5(path, json.dumps(value))


def build_config(opts: TransportOptions, listen_on_rendezvous: bool = True) -> zenoh.Config:
    """The Zenoh config for ``opts``. In default loopback mode, ``listen_on_rendezvous``
    chooses between being the meeting point and joining it."""
    conf = _base_config(opts)
    mode = opts.mode or ("client" if opts.connect else None)
    if mode:
        _set(conf, "mode", mode)
    if opts.connect:
        _set(conf, "connect/endpoints", opts.connect)
        if mode == "client" and opts.config is None:
            # A drone may boot before the classroom router: keep trying for a while (zenoh's
            # client default gives up at once), then fail with a clear line so that the
            # launcher or the init system starts it again.
            _set(conf, "connect/timeout_ms", {"client": CLIENT_CONNECT_TIMEOUT_MS})
            _set(conf, "connect/exit_on_failure", {"client": False})
    if opts.listen:
        _set(conf, "listen/endpoints", opts.listen)
    if opts.is_default_loopback:
        _set(conf, "mode", "peer")
        if listen_on_rendezvous:
            _set(conf, "listen/endpoints", [opts.rendezvous])
        else:
            host = opts.rendezvous.rsplit(":", 1)[0]
            _set(conf, "listen/endpoints", [f"{host}:0"])
            _set(conf, "connect/endpoints", [opts.rendezvous])
    return conf


def open_session(opts: TransportOptions, log: logging.Logger) -> zenoh.Session:
    """Open a Zenoh session for ``opts``; in default mode, become or join the rendezvous."""
    if not opts.is_default_loopback:
        session = zenoh.open(build_config(opts))
        log.debug("zenoh session %s opened (%s)", session.info.zid(), opts)
        return session
    try:
        session = zenoh.open(build_config(opts, listen_on_rendezvous=True))
        log.debug("zenoh peer listening on rendezvous %s", opts.rendezvous)
    except zenoh.ZError:
        # Another local process holds the rendezvous: join it instead.
        session = zenoh.open(build_config(opts, listen_on_rendezvous=False))
        log.debug("zenoh peer joined rendezvous %s", opts.rendezvous)
    return session
