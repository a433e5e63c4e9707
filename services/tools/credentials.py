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
import json
import re
import secrets
import sys
from collections.abc import Iterable
from pathlib import Path

import json5

from pidrone.interfaces.transport_options import DEFAULT_RENDEZVOUS
from pidrone.services.password_file import CredentialsError, read_passwords
from pidrone.services.tools.certificates import CLIENTS_DIR, Openssl
from pidrone.services.tools.classroom_config import (
    DEFAULT_LISTEN,
    PASSWORDS_FILE,
    TLS_DIR,
    Classroom,
    Listen,
    Roster,
    client_file_name,
    client_header,
    validate_name,
    validate_router_address,
)
from pidrone.services.tools.private_files import write_private, write_public

ROUTER_FILE = "router.json5"
DEFAULT_ROUTER_ADDRESS = "pidrone-router.local"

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


# -- files ---------------------------------------------------------------------------------------
def _base64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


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


def _json5(header: Iterable[str], config: dict) -> str:
    """``config`` as JSON (which is JSON5) under ``//`` comment lines."""
    comments = "".join(f"// {line}".rstrip() + "\n" for line in header)
    return comments + json.dumps(config, indent=2) + "\n"


# -- the classroom folder --------------------------------------------------------------------------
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
        target = classroom.out / client_file_name(user)
        write_private(target, _json5(client_header(classroom, user, False), config))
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
        target = classroom.out / client_file_name(user)
        write_private(target, _json5(client_header(classroom, user, uplink), config))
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
