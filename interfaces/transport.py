"""How a pidrone process joins Zenoh: one set of flags for every program, one config builder.

Default (no flags): **peer mode on loopback, multicast scouting off**. The first pidrone process
on the machine listens on the rendezvous endpoint (``tcp/127.0.0.1:7447``); later ones find it
taken, listen on an ephemeral loopback port instead and connect to it. Gossip then meshes the
peers, so they keep talking when the first one exits, and whichever process starts next takes
the rendezvous over. A plain zenoh session with ``connect: tcp/127.0.0.1:7447`` reaches them.

Classroom: ``--connect tcp/ROUTER:7447`` (client mode to a router), or ``--config FILE.json5``.
"""

from __future__ import annotations

import json
import logging
import socket

import zenoh

from pidrone.interfaces.transport_options import (
    CLIENT_CONNECT_TIMEOUT_MS,
    TransportOptions,
)

DATA_QUEUE_BATCHES = 16  # per link, for priority DATA: Zenoh's most (its default is 2)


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


def build_config(
    opts: TransportOptions, listen_on_rendezvous: bool = True, adminspace: bool = False
) -> zenoh.Config:
    """The Zenoh config for ``opts``. In default loopback mode, ``listen_on_rendezvous``
    chooses between being the meeting point and joining it.

    Every session stamps what it publishes (Zenoh's timestamps carry the publishing session's
    id), so that a subscriber can tell two publishers on one key apart (``pidrone topic
    info``). ``adminspace``: this session answers, read-only, on ``@/<its id>/**``, where its
    routing tables list the subscribers and liveliness tokens it knows of, with their
    sessions; for a tool's own short-lived session, never a service's."""
    conf = _base_config(opts)
    _set(conf, "timestamping/enabled", True)
    # Our streams are sent DROP (interfaces/zenoh_node.py): a link's queue is what a subscriber
    # starved of CPU for a while (a recorder on a loaded machine) may fall behind by and still
    # get everything. Zenoh's 2 batches of 64 KB were a fraction of a second of a 10x sensor
    # burst; 16 (its most) hold seconds of it, allocated only while a link is behind.
    _set(conf, "transport/link/tx/queue/size/data", DATA_QUEUE_BATCHES)
    if adminspace:
        _set(conf, "adminspace", {"enabled": True, "permissions": {"read": True, "write": False}})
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


class RouterRefused(ConnectionError):
    """The router answers on its port but ended the Zenoh handshake: it refused this client's
    credentials, or it asks for credentials and the client has none."""


def _answers(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether something accepts TCP connections at a ``tcp/`` or ``tls/`` endpoint."""
    protocol, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    if protocol not in ("tcp", "tls") or not port.isdigit():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def _refusal(conf: zenoh.Config, error: zenoh.ZError) -> RouterRefused | None:
    """What a client that could not connect should say, when the reason is the router's no.

    Zenoh's error is the same "Unable to connect to any of [...]" for a wrong password, an
    unknown user, a client without credentials and a router that is down; only its own log
    (off here) tells them apart. The router's port accepting a plain TCP connection does: then
    the router is up, and what it refused was this client."""
    if "Unable to connect" not in str(error) or json.loads(conf.get_json("mode")) != "client":
        return None
    endpoints = json.loads(conf.get_json("connect/endpoints"))
    if isinstance(endpoints, dict):  # per mode
        endpoints = endpoints.get("client") or []
    router = next((e for e in endpoints if _answers(str(e))), None)
    if router is None:
        return None
    user = json.loads(conf.get_json("transport/auth/usrpwd/user"))
    tls = "transport/link/tls/connect_certificate"
    if user:
        who = f"user {user}"
    elif json.loads(conf.get_json(tls)) or json.loads(conf.get_json(tls + "_base64")):
        who = "the client certificate of this config"
    else:
        return RouterRefused(
            f"the router at {router} refused a client without credentials: join it with the "
            "--config file `pidrone classroom credentials` wrote for you"
        )
    return RouterRefused(
        f"the router at {router} refused these credentials ({who}): check that they come "
        "from the classroom folder the router's config was made in"
    )


def open_session(
    opts: TransportOptions, log: logging.Logger, adminspace: bool = False
) -> zenoh.Session:
    """Open a Zenoh session for ``opts``; in default mode, become or join the rendezvous.
    A client the router refuses raises ``RouterRefused``, whose message says so in one line.
    ``adminspace``: see ``build_config``."""
    if not opts.is_default_loopback:
        conf = build_config(opts, adminspace=adminspace)
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            refusal = _refusal(conf, exc)
            if refusal is None:
                raise
            raise refusal from None
        log.debug("zenoh session %s opened (%s)", session.info.zid(), opts)
        return session
    try:
        session = zenoh.open(build_config(opts, True, adminspace))
        log.debug("zenoh peer listening on rendezvous %s", opts.rendezvous)
    except zenoh.ZError:
        # Another local process holds the rendezvous: join it instead.
        session = zenoh.open(build_config(opts, False, adminspace))
        log.debug("zenoh peer joined rendezvous %s", opts.rendezvous)
    return session
