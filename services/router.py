"""``pidrone router``: a Zenoh router for a classroom, in this process.

zenoh-python opens a session in ``"mode": "router"`` with the same Rust core as ``zenohd``
(which has no package here), so a base station needs no separate binary. Drones, dashboards
and graders join it with ``--connect tcp/ROUTER_HOST:7447`` (client mode); one that starts
before the router waits up to 15 s for it, then exits with a clear line to be started again.

    pidrone router                                  # listens on tcp/0.0.0.0:7447
    pidrone router --listen tcp/192.168.1.10:7447   # one interface only
    pidrone router --config classroom.json5         # a full Zenoh router config
    pidrone router --config classroom/router.json5  # made by `pidrone classroom credentials`

A router config names its password file and certificates relative to its own folder (the
router runs there). One that is not JSON5, or names a missing file, or a password file that
other users may read or that is not ``user:password`` lines, stops the router at once with one
line and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import json5

from pidrone.interfaces import Node
from pidrone.interfaces.transport import build_config
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.password_file import read_passwords
from pidrone.services.runner import run_service, setup_logging

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
REPORT_EVERY_S = 10.0


class Router:
    """Keeps the router session open and says, now and then, who is connected."""

    def __init__(self, node: ZenohNode) -> None:
        self.node = node
        self._last: tuple[str, ...] | None = None

    def _peers(self) -> tuple[str, ...]:
        info = self.node.session.info
        return tuple(sorted(str(z) for z in [*info.routers_zid(), *info.peers_zid()]))

    def _listen_endpoints(self) -> list[str]:
        """The endpoints of --listen, or else of the --config file."""
        transport = self.node.transport
        if transport.listen:
            return list(transport.listen)
        endpoints = json.loads(build_config(transport).get_json("listen/endpoints"))
        if isinstance(endpoints, dict):  # per mode: {"router": [...], "peer": [...]}
            endpoints = endpoints.get("router", [])
        return [str(e) for e in endpoints or []]

    def _security(self) -> str:
        """Who may join and what they may do, as the config says."""
        conf = build_config(self.node.transport)

        def get(key: str) -> Any:
            return json.loads(conf.get_json(key))

        parts = []
        if get("transport/auth/usrpwd/dictionary_file"):
            parts.append("user/password login")
        if get("transport/link/tls/enable_mtls"):
            parts.append("mutual TLS")
        if get("access_control/enabled"):
            subjects = get("access_control/subjects") or []
            default = get("access_control/default_permission")
            parts.append(f"access control for {len(subjects)} subject(s), {default} by default")
        return "; ".join(parts) or "open: any client may join and put on any key"

    def run(self) -> None:
        self.node.log.info(
            "router %s listening on %s (%s)",
            self.node.session.zid(),
            ", ".join(self._listen_endpoints()) or "no endpoint (it only connects)",
            self._security(),
        )
        while self.node.ok():
            peers = self._peers()
            if peers != self._last:
                self.node.log.info("%d other router(s) or peer(s) connected", len(peers))
                self._last = peers
            self.node.wait(REPORT_EVERY_S)


@dataclass(frozen=True)
class RouterConfig:
    """Nothing of its own: the transport flags, which the runner reads, are all it needs."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The transport flags (--listen, --config, ...) are all a router needs."""


def build(node: Node, config: RouterConfig) -> Router:
    if not isinstance(node, ZenohNode):  # the runner opens a Zenoh node: the router's session
        raise TypeError(f"a router needs a Zenoh node, not {type(node).__name__}")
    return Router(node)


def _section(config: object, *names: str) -> dict:
    for name in names:
        config = config.get(name) if isinstance(config, dict) else None
    return config if isinstance(config, dict) else {}


def check_config(path: Path) -> None:
    """Raise ``ValueError`` with one line if the router config at ``path`` is not JSON5, or
    names a password file or certificate that is missing (or, for the password file, is
    readable by other users or not ``user:password`` lines). Zenoh's own messages for these
    span several lines or come only when the first client logs in."""
    try:
        config = json5.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"router config {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read router config {path}: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"{path} is not JSON5: {' '.join(str(exc).split())}") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path} is not a JSON5 object")
    dictionary = _section(config, "transport", "auth", "usrpwd").get("dictionary_file")
    if dictionary:
        file = path.parent / str(dictionary)
        if not file.is_file():
            raise ValueError(f"the password file {file} that {path} names does not exist")
        read_passwords(file)
    tls = _section(config, "transport", "link", "tls")
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        if tls.get(key) and not (path.parent / str(tls[key])).is_file():
            raise ValueError(f"{path} names {key} {path.parent / str(tls[key])}, which is missing")


def router_main(args: argparse.Namespace) -> int:
    args.mode = "router"
    if args.config is not None:
        setup_logging(args.verbose)
        try:
            check_config(args.config)
        except ValueError as exc:
            logging.getLogger("pidrone.router").error("%s", exc)
            return 2
        # Zenoh opens the files a config names relative to the working directory: make that
        # the config's folder, as docker/classroom.yml does for zenohd.
        args.config = args.config.resolve()
        os.chdir(args.config.parent)
    if not args.listen and args.config is None:
        args.listen = [DEFAULT_LISTEN]
    return run_service("router", build, RouterConfig.from_args, args)
