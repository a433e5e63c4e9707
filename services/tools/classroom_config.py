"""The documents of ``pidrone classroom credentials``: who is in the classroom (``Roster``), the
router's config with its access control, and one client config per drone, viewer and grader
(``Classroom``), as dicts; with the names and endpoints they are built from.

Nothing here touches a file: :mod:`pidrone.services.tools.credentials` writes these documents
with their secrets, and :mod:`pidrone.services.tools.certificates` makes the TLS certificates.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from pathlib import Path

from pidrone.interfaces.keys import ROOT, sanitize_chunk
from pidrone.interfaces.transport_options import CLIENT_CONNECT_TIMEOUT_MS, DEFAULT_RENDEZVOUS
from pidrone.services.password_file import CredentialsError

PASSWORDS_FILE = "passwords.txt"
TLS_DIR = "tls"
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
GRADER = "grader"
VIEWER_PREFIX = "viewer-"
_VIEWER = re.compile(rf"^{VIEWER_PREFIX}([1-9][0-9]*)$")

# What a drone does on its own keys: publish, subscribe, hold and look up liveliness tokens.
DRONE_MESSAGES = [
    "put",
    "declare_subscriber",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
VIEWER_REQUESTS = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
VIEWER_RECEIVES = ["put", "liveliness_token"]


# -- names and endpoints -------------------------------------------------------------------------
def validate_name(name: str) -> str:
    """``name`` if it can be a drone's name: one key chunk (no ``/ * $ # ?``, no spaces), not a
    viewer's or the grader's name. Raises ``CredentialsError`` naming the value otherwise."""
    if not name.strip(".") or sanitize_chunk(name) != name:
        raise CredentialsError(
            f"drone name {name!r} is not one key chunk: use letters, digits, '_', '-' and '.' "
            "(no '/', '*', '$', '#', '?', ':' or spaces)"
        )
    if name == GRADER or _VIEWER.match(name):
        raise CredentialsError(f"drone name {name!r} is reserved for a viewer or the grader")
    return name


@dataclass(frozen=True)
class Listen:
    """The router's listening endpoint, ``tcp/HOST:PORT`` (``tls/`` with --tls)."""

    host: str
    port: int

    @classmethod
    def parse(cls, endpoint: str) -> Listen:
        match = re.fullmatch(r"(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[^/:\[\]\s]+):([0-9]{1,5})", endpoint)
        if not match or not 0 < int(match.group(3)) < 65536:
            raise CredentialsError(
                f"--listen {endpoint!r} is not tcp/HOST:PORT (e.g. {DEFAULT_LISTEN})"
            )
        return cls(match.group(2), int(match.group(3)))

    def endpoint(self, tls: bool) -> str:
        return f"{'tls' if tls else 'tcp'}/{self.host}:{self.port}"


def validate_router_address(host: str) -> str:
    """A host name or an IP address that clients can connect to."""
    if not is_ip(host) and not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?", host):
        raise CredentialsError(
            f"--router-address {host!r} is not a host name or an IP address (e.g. 192.168.1.10)"
        )
    return host


def client_endpoint(router_address: str, port: int, tls: bool) -> str:
    host = f"[{router_address}]" if ":" in router_address else router_address
    return f"{'tls' if tls else 'tcp'}/{host}:{port}"


def is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


# -- who is in the classroom ---------------------------------------------------------------------
@dataclass
class Roster:
    """The drones, viewers and grader of a classroom, in the order their files are written."""

    drones: list[str] = field(default_factory=list)
    viewers: int = 0
    grader: bool = False

    @property
    def viewer_names(self) -> list[str]:
        return [f"{VIEWER_PREFIX}{n}" for n in range(1, self.viewers + 1)]

    @property
    def users(self) -> list[str]:
        return [*self.drones, *self.viewer_names, *([GRADER] if self.grader else [])]

    def add(self, user: str) -> None:
        viewer = _VIEWER.match(user)
        if viewer:
            self.viewers = max(self.viewers, int(viewer.group(1)))
        elif user == GRADER:
            self.grader = True
        elif user not in self.drones:
            self.drones.append(validate_name(user))


# -- access control ------------------------------------------------------------------------------
def _rule(rule_id: str, flows: list[str], messages: list[str], keys: list[str]) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": keys,
    }


def access_control(roster: Roster, identity: str) -> dict:
    """Zenoh's ``access_control`` section for ``roster``: deny by default; each drone on its own
    keys; viewers subscribe and look; the grader may drive any drone. ``identity`` is the
    subject property clients are known by: ``usernames`` or ``cert_common_names``."""
    everything = [f"{ROOT}/**"]
    both = ["ingress", "egress"]
    rules = [
        _rule(f"own-keys-{d}", both, DRONE_MESSAGES, [f"{ROOT}/{d}/**"]) for d in roster.drones
    ]
    # A client's publisher sends only what a subscriber it knows of wants: a drone must learn
    # of the viewers' subscriptions (pidrone/**, not under its own keys) or it publishes nothing.
    rules.append(_rule("see-subscribers", ["egress"], ["declare_subscriber"], everything))
    rules.append(_rule("view", ["ingress"], VIEWER_REQUESTS, everything))
    rules.append(_rule("receive", ["egress"], VIEWER_RECEIVES, everything))
    # Subject ids of drones are prefixed: a drone may be called "viewers".
    subjects = [{"id": f"drone-{d}", identity: [d]} for d in roster.drones]
    policies = [
        {
            "id": f"drone-{d}",
            "rules": [f"own-keys-{d}", "see-subscribers"],
            "subjects": [f"drone-{d}"],
        }
        for d in roster.drones
    ]
    if roster.viewers:
        subjects.append({"id": "viewers", identity: roster.viewer_names})
        policies.append({"id": "viewers", "rules": ["view", "receive"], "subjects": ["viewers"]})
    if roster.grader:
        rules.append(_rule("drive-any-drone", both, DRONE_MESSAGES, everything))
        subjects.append({"id": GRADER, identity: [GRADER]})
        policies.append({"id": GRADER, "rules": ["drive-any-drone"], "subjects": [GRADER]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# -- the configs -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Classroom:
    """What ``pidrone classroom credentials`` writes, and where clients find the router."""

    out: Path
    roster: Roster
    listen: Listen
    router_address: str
    tls: bool
    rendezvous: str = DEFAULT_RENDEZVOUS

    @property
    def router_endpoint(self) -> str:
        return client_endpoint(self.router_address, self.listen.port, self.tls)

    def router_config(self) -> dict:
        config: dict = {
            "mode": "router",
            "listen": {"endpoints": [self.listen.endpoint(self.tls)]},
            "scouting": {"multicast": {"enabled": False}},
        }
        if self.tls:
            # Paths relative to this folder: `pidrone router` and the classroom's zenohd
            # (docker/classroom.yml) both read them from here.
            config["transport"] = {
                "link": {
                    "tls": {
                        "root_ca_certificate": f"{TLS_DIR}/ca.pem",
                        "listen_certificate": f"{TLS_DIR}/router.pem",
                        "listen_private_key": f"{TLS_DIR}/router.key",
                        "enable_mtls": True,
                    }
                }
            }
        else:
            config["transport"] = {"auth": {"usrpwd": {"dictionary_file": PASSWORDS_FILE}}}
        identity = "cert_common_names" if self.tls else "usernames"
        config["access_control"] = access_control(self.roster, identity)
        return config

    def client_config(self, user: str, secret: dict, uplink: bool) -> dict:
        connect: dict = {
            "endpoints": {"client": [self.router_endpoint]},
            # Wait for the router, then fail with one line; a restart policy starts it again.
            "timeout_ms": {"client": CLIENT_CONNECT_TIMEOUT_MS},
        }
        config: dict = {"mode": "client", "connect": connect}
        scouting: dict = {"multicast": {"enabled": False}}
        if uplink:
            # Run as a router (`pidrone router --config` on the drone), the same file links
            # the drone's loopback services to the classroom, as docker/drone-uplink.json5 does.
            connect["endpoints"]["router"] = [self.rendezvous, self.router_endpoint]
            config["listen"] = {"endpoints": {"router": [self.rendezvous.rsplit(":", 1)[0] + ":0"]}}
            scouting["gossip"] = {"autoconnect": {"router": ["peer"], "peer": ["router", "peer"]}}
        config["scouting"] = scouting
        config["transport"] = secret
        return config


def _role(user: str) -> str:
    if user == GRADER:
        return "the grader (may put and subscribe on every drone's keys)"
    if _VIEWER.match(user):
        return "a viewer (subscribes to pidrone/**, puts nothing)"
    return f"drone {user!r} (puts and subscribes under pidrone/{user}/** only)"


def client_file_name(user: str) -> str:
    return f"{user}.json5" if user == GRADER or _VIEWER.match(user) else f"drone-{user}.json5"


def client_header(classroom: Classroom, user: str, uplink: bool) -> list[str]:
    path = classroom.out / client_file_name(user)
    lines = [
        f"{_role(user)},",
        f"a client of the classroom router at {classroom.router_endpoint}.",
        "Written by `pidrone classroom credentials`. It holds a secret: keep it mode 0600 and",
        "give it to this client only.",
        "",
    ]
    if _VIEWER.match(user) or user == GRADER:
        lines.append(f"  pidrone doctor --config {path}")
    else:
        lines.append(f"  pidrone up --drone {user} --config {path} --others simulator ema")
        if uplink:
            lines.append(f"  pidrone router --config {path}    # the drone's uplink")
    return lines
