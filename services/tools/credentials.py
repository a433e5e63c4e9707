"""``pidrone classroom credentials``: a classroom router that lets each drone publish on its own
keys only, and the files every drone and viewer joins it with.

Without this, the classroom router takes any Zenoh client on the LAN and lets it publish on any
key: one laptop can put ``pidrone/<another drone>/sensor/range``. The command writes, in OUT_DIR:

  router.json5          the router: listens on --listen, no multicast scouting, user/password
                        login against passwords.txt, and access control (default deny)
  passwords.txt         one ``user:password`` line per drone and viewer, random, mode 0600
  drone-NAME.json5      a drone's client config (its user and password), mode 0600
  viewer-N.json5        a viewer's client config (dashboard, TA laptop, echo, doctor, recorder)
  grader.json5          with --grader: a client that may put and subscribe on every drone's keys

A drone may put, subscribe, declare liveliness tokens and query liveliness under
``pidrone/<its name>/**`` only; a viewer may subscribe to and query liveliness under
``pidrone/**`` and put nothing. Run it again with more drones and it adds them: passwords and
certificates already in OUT_DIR are kept, and so are the drones and viewers they belong to.

With --tls it makes a certificate authority, the router's certificate and one client
certificate per drone and viewer (tls/, with the openssl command) instead of passwords: every
link is mutual TLS (``tls/`` endpoints), a client is known by its certificate's common name,
and what they say to each other is encrypted. A drone's TLS config also runs that drone's uplink
(``pidrone router --config drone-NAME.json5``, docker/drone.yml's ``classroom-tls`` profile),
which passwords cannot do: see course_docs/classroom_network.md.
"""

from __future__ import annotations

import argparse
import base64
import ipaddress
import json
import os
import re
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import json5

from pidrone.interfaces.keys import ROOT, sanitize_chunk
from pidrone.interfaces.transport import CLIENT_CONNECT_TIMEOUT_MS, DEFAULT_RENDEZVOUS
from pidrone.services.password_file import CredentialsError, check_private, read_passwords

ROUTER_FILE = "router.json5"
PASSWORDS_FILE = "passwords.txt"
TLS_DIR = "tls"
CLIENTS_DIR = "clients"  # under tls/: one NAME.pem and NAME.key per drone and viewer
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_ROUTER_ADDRESS = "pidrone-router.local"
GRADER = "grader"
VIEWER_PREFIX = "viewer-"
_VIEWER = re.compile(rf"^{VIEWER_PREFIX}([1-9][0-9]*)$")
PRIVATE = 0o600
CA_DAYS = 3650
CERT_DAYS = 730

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

EXAMPLES = """\
examples:
  pidrone classroom credentials --drones pi1 pi2 pi3 --viewers 2 \\
      --router-address 192.168.1.10 --out classroom
  pidrone classroom credentials --drones pi4 --out classroom     # one more; passwords kept
  pidrone classroom credentials --drones pi1 pi2 --tls --out classroom-tls

then:
  pidrone router --config classroom/router.json5
  pidrone up --drone pi1 --config classroom/drone-pi1.json5 --others simulator ema
  pidrone doctor --config classroom/viewer-1.json5
"""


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
    if not _is_ip(host) and not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?", host):
        raise CredentialsError(
            f"--router-address {host!r} is not a host name or an IP address (e.g. 192.168.1.10)"
        )
    return host


def client_endpoint(router_address: str, port: int, tls: bool) -> str:
    host = f"[{router_address}]" if ":" in router_address else router_address
    return f"{'tls' if tls else 'tcp'}/{host}:{port}"


# -- files ---------------------------------------------------------------------------------------
def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by its owner only, replacing it in one step."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as handle:  # mkstemp makes it 0600
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_public(path: Path, text: str) -> None:
    write_private(path, text)
    path.chmod(0o644)


def _base64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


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


def existing_users(out: Path) -> list[str]:
    """Who already has credentials in ``out``: users of passwords.txt and client certificates."""
    users: list[str] = []
    passwords = out / PASSWORDS_FILE
    if passwords.exists():
        users += read_passwords(passwords)
    clients = out / TLS_DIR / CLIENTS_DIR
    if clients.is_dir():
        users += sorted(p.stem for p in clients.glob("*.pem") if p.stem not in users)
    return users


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


# -- certificates (openssl) ----------------------------------------------------------------------
class Openssl:
    """A classroom certificate authority in ``tls/``, and the certificates it signs."""

    def __init__(self, tls_dir: Path) -> None:
        binary = shutil.which("openssl")
        if binary is None:
            raise CredentialsError("--tls needs the openssl command, which is not on PATH")
        self.binary = binary
        self.dir = tls_dir
        self.ca_key = tls_dir / "ca.key"
        self.ca_cert = tls_dir / "ca.pem"

    def _run(self, *args: str, stdin: str | None = None) -> str:
        result = subprocess.run(
            [self.binary, *args],
            input=stdin,
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode != 0:
            last = (result.stderr.strip().splitlines() or ["no message"])[-1]
            raise CredentialsError(f"openssl {args[0]} failed: {last}")
        return result.stdout

    def _new_key(self, path: Path) -> None:
        write_private(
            path, self._run("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256")
        )

    def ensure_ca(self) -> None:
        """The classroom's CA: made once, kept, since every certificate hangs off it."""
        self.dir.mkdir(exist_ok=True, mode=0o700)
        (self.dir / CLIENTS_DIR).mkdir(exist_ok=True, mode=0o700)
        if self.ca_key.exists() and self.ca_cert.exists():
            check_private(self.ca_key)
            return
        self._new_key(self.ca_key)
        self._run(
            "req", "-x509", "-new", "-key", str(self.ca_key), "-sha256",
            "-days", str(CA_DAYS), "-subj", "/CN=pidrone classroom CA",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign",
            "-out", str(self.ca_cert),
        )  # fmt: skip

    def issue(self, cert: Path, key: Path, common_name: str, server_names: list[str]) -> None:
        """A certificate for ``common_name`` signed by the CA: a server certificate valid for
        ``server_names`` (the router), or a client certificate when that list is empty."""
        if not key.exists():
            self._new_key(key)
        check_private(key)
        extensions = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature"]
        if server_names:
            alt = [f"IP:{n}" if _is_ip(n) else f"DNS:{n}" for n in dict.fromkeys(server_names)]
            extensions += ["extendedKeyUsage=serverAuth", f"subjectAltName={','.join(alt)}"]
        else:
            extensions.append("extendedKeyUsage=clientAuth")
        request = self._run("req", "-new", "-key", str(key), "-subj", f"/CN={common_name}")
        with tempfile.TemporaryDirectory() as scratch:
            extfile = Path(scratch) / "ext.cnf"
            extfile.write_text("\n".join(extensions) + "\n")
            pem = self._run(
                "x509", "-req", "-CA", str(self.ca_cert), "-CAkey", str(self.ca_key),
                "-set_serial", str(secrets.randbits(63)), "-days", str(CERT_DAYS),
                "-sha256", "-extfile", str(extfile),
                stdin=request,
            )  # fmt: skip
        write_public(cert, pem)

    def client(self, name: str) -> tuple[Path, Path]:
        """(certificate, key) of a drone or viewer, issued on first use and kept after."""
        cert = self.dir / CLIENTS_DIR / f"{name}.pem"
        key = self.dir / CLIENTS_DIR / f"{name}.key"
        if not (cert.exists() and key.exists()):
            self.issue(cert, key, name, [])
        return cert, key


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


# -- the configs -----------------------------------------------------------------------------------
def _json5(header: Iterable[str], config: dict) -> str:
    """``config`` as JSON (which is JSON5) under ``//`` comment lines."""
    comments = "".join(f"// {line}".rstrip() + "\n" for line in header)
    return comments + json.dumps(config, indent=2) + "\n"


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


def _file_name(user: str) -> str:
    return f"{user}.json5" if user == GRADER or _VIEWER.match(user) else f"drone-{user}.json5"


def _client_header(classroom: Classroom, user: str, uplink: bool) -> list[str]:
    path = classroom.out / _file_name(user)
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


def write_classroom(
    out: Path,
    drones: list[str],
    viewers: int = 1,
    grader: bool = False,
    listen: str | None = None,
    router_address: str | None = None,
    tls: bool | None = None,
    rendezvous: str = DEFAULT_RENDEZVOUS,
) -> list[Path]:
    """Write (or bring up to date) the classroom in ``out``; return the files written.

    Parameters
    ----------
    out : Path
        The classroom folder; made if missing (mode 0700).
    drones : list of str
        Drone names to add. Those already in ``out`` stay, with their passwords or
        certificates.
    viewers : int
        At least this many viewers ``viewer-1`` ... ``viewer-N``.
    grader : bool
        Add a ``grader`` client that may drive any drone.
    listen, router_address, tls : optional
        Where the router listens, the host clients connect to, and mutual TLS instead of
        passwords. None keeps what ``out`` has (or ``tcp/0.0.0.0:7447``,
        ``pidrone-router.local`` and passwords in a new folder).
    rendezvous : str
        Where a drone's own services meet (its uplink connects there; TLS only).
    """
    if out.exists() and not out.is_dir():
        raise CredentialsError(f"--out {out} exists and is not a folder")
    previous = _previous(out)
    listen_at = Listen.parse(listen or previous.get("listen") or DEFAULT_LISTEN)
    address = validate_router_address(
        router_address or previous.get("router_address") or DEFAULT_ROUTER_ADDRESS
    )
    use_tls = previous.get("tls", False) if tls is None else tls
    if viewers < 0:
        raise CredentialsError(f"--viewers {viewers} is negative")
    if not re.fullmatch(r"tcp/[^/\s]+:[0-9]{1,5}", rendezvous):
        raise CredentialsError(f"--rendezvous {rendezvous!r} is not tcp/HOST:PORT")
    roster = Roster()
    for user in existing_users(out) if out.exists() else []:
        roster.add(user)
    for name in drones:
        roster.add(validate_name(name))
    roster.viewers = max(roster.viewers, viewers)
    roster.grader = roster.grader or grader
    if not roster.drones:
        raise CredentialsError("no drone: give their names with --drones NAME...")
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    classroom = Classroom(out, roster, listen_at, address, use_tls, rendezvous)
    written = _write_tls(classroom) if use_tls else _write_passwords(classroom)
    router = out / ROUTER_FILE
    header = [
        f"The classroom router: {len(roster.drones)} drone(s), {roster.viewers} viewer(s)"
        + (", the grader" if roster.grader else "")
        + (", mutual TLS." if use_tls else ", user/password login."),
        "Written by `pidrone classroom credentials`; run it again to add drones.",
        "",
        f"  pidrone router --config {router}",
    ]
    write_public(router, _json5(header, classroom.router_config()))
    return [router, *written]


def _previous(out: Path) -> dict:
    """The settings of an earlier run in ``out``: listen endpoint, router address, TLS."""
    router = out / ROUTER_FILE
    if not router.is_file():
        return {}
    try:
        endpoint = str(json5.loads(router.read_text())["listen"]["endpoints"][0])
        protocol, address = endpoint.split("/", 1)
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise CredentialsError(
            f"{router} is not a router config this command wrote: {exc}"
        ) from None
    settings = {"listen": f"tcp/{address}", "tls": protocol == "tls"}
    for client in sorted(out.glob("*.json5")):
        if client.name == ROUTER_FILE:
            continue
        try:
            connect = json5.loads(client.read_text())["connect"]["endpoints"]["client"][0]
        except (ValueError, KeyError, IndexError, TypeError, OSError):
            continue
        host = connect.split("/", 1)[1].rsplit(":", 1)[0]
        settings["router_address"] = host.strip("[]")
        break
    return settings


def _write_passwords(classroom: Classroom) -> list[Path]:
    path = classroom.out / PASSWORDS_FILE
    passwords = read_passwords(path) if path.exists() else {}
    for user in classroom.roster.users:
        passwords.setdefault(user, secrets.token_urlsafe(18))
    write_private(path, "".join(f"{u}:{passwords[u]}\n" for u in classroom.roster.users))
    written = [path]
    for user in classroom.roster.users:
        secret = {"auth": {"usrpwd": {"user": user, "password": passwords[user]}}}
        config = classroom.client_config(user, secret, uplink=False)
        target = classroom.out / _file_name(user)
        write_private(target, _json5(_client_header(classroom, user, False), config))
        written.append(target)
    return written


def _write_tls(classroom: Classroom) -> list[Path]:
    ssl = Openssl(classroom.out / TLS_DIR)
    ssl.ensure_ca()
    # Issued again on every run, so that a new --router-address is in it; clients trust the CA.
    names = [classroom.router_address, "localhost", "127.0.0.1"]
    ssl.issue(ssl.dir / "router.pem", ssl.dir / "router.key", "pidrone classroom router", names)
    written = [ssl.ca_cert, ssl.dir / "router.pem"]
    ca = _base64(ssl.ca_cert)
    for user in classroom.roster.users:
        cert, key = ssl.client(user)
        secret = {
            "link": {
                "tls": {
                    "root_ca_certificate_base64": ca,
                    "connect_certificate_base64": _base64(cert),
                    "connect_private_key_base64": _base64(key),
                    "enable_mtls": True,
                }
            }
        }
        uplink = user in classroom.roster.drones
        config = classroom.client_config(user, secret, uplink=uplink)
        target = classroom.out / _file_name(user)
        write_private(target, _json5(_client_header(classroom, user, uplink), config))
        written.append(target)
    return written


# -- the command ---------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--drones",
        nargs="+",
        default=[],
        metavar="NAME",
        help="drone names to add (their --drone names: pidrone/NAME/... keys)",
    )
    parser.add_argument(
        "--viewers",
        type=int,
        default=1,
        metavar="N",
        help="viewer configs viewer-1 ... viewer-N: dashboard, TA laptops, doctor (default 1)",
    )
    parser.add_argument(
        "--grader",
        action="store_true",
        help="also a grader config that may put and subscribe on every drone's keys",
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help=f"where the router listens (default {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--router-address",
        metavar="HOST",
        help=f"the host or IP clients connect to (default {DEFAULT_ROUTER_ADDRESS})",
    )
    parser.add_argument(
        "--tls",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="mutual TLS with certificates instead of passwords (needs openssl)",
    )
    parser.add_argument(
        "--rendezvous",
        default=DEFAULT_RENDEZVOUS,
        metavar="ENDPOINT",
        help=f"where a drone's own services meet, for its TLS uplink ({DEFAULT_RENDEZVOUS})",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="the classroom folder"
    )


def credentials_main(args: argparse.Namespace) -> int:
    try:
        written = write_classroom(
            args.out,
            args.drones,
            viewers=args.viewers,
            grader=args.grader,
            listen=args.listen,
            router_address=args.router_address,
            tls=args.tls,
            rendezvous=args.rendezvous,
        )
    except (CredentialsError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    print(f"start the router with: pidrone router --config {args.out / ROUTER_FILE}")
    return 0
