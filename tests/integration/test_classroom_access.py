"""A secured classroom: the files of ``pidrone classroom credentials``, a real ``pidrone router``
running them, and clients in other processes that do or do not get in and through.

One router (and one set of clients) serves most of the module. The same small client script
(``PUTTER``) puts on a key with different credentials, so that what one set of credentials
gets through and another does not is the router's doing, not the client's: a drone's put on
another drone's keys and a viewer's put never arrive where the owner's and the grader's do.
A TCP relay between a client and the router shows what crosses the wire with passwords and
with TLS; the page course_docs/classroom_network.md is held to its commands here.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import logging
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import json5
import pytest
import zenoh

from pidrone.interfaces.keys import Keys
from pidrone.interfaces.transport import RouterRefused, open_session
from pidrone.interfaces.transport_options import TransportOptions
from pidrone.services import router
from pidrone.services.tools import cli, credentials
from tests.support.bus import Bus, Collector
from tests.support.ports import free_port
from tests.support.processes import Proc, Processes
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "course_docs" / "classroom_network.md"
ALPHA, BRAVO = Keys("alpha"), Keys("bravo")
LOG = logging.getLogger(__name__)
REFUSED_TIMEOUT_MS = 1000  # the generated 15 s, shortened for the clients meant to fail

# PUTTER CONFIG LABEL KEY...: puts LABEL on each KEY every 50 ms, and holds the liveliness
# token pidrone/<the KEY's drone>/alive/putter-LABEL beside each.
PUTTER = """
import sys, time, zenoh
config, label, *keys = sys.argv[1:]
session = zenoh.open(zenoh.Config.from_file(config))
tokens = [
    session.liveliness().declare_token("/".join(k.split("/")[:2]) + f"/alive/putter-{label}")
    for k in keys
]
print("open", flush=True)
while True:
    for key in keys:
        session.put(key, label.encode())
    time.sleep(0.05)
"""


# -- helpers ---------------------------------------------------------------------------------
class ConfigBus(Bus):
    """A ``Bus`` whose session comes from a classroom config file: a client of the router."""

    def __init__(self, config: Path) -> None:
        self.session = zenoh.open(zenoh.Config.from_file(str(config)))
        self._subscribers: list[zenoh.Subscriber] = []
        self._publishers: dict[str, zenoh.Publisher] = {}


def variant(
    source: Path,
    target: Path,
    edit: Callable[[dict], object],
    timeout_ms: int = REFUSED_TIMEOUT_MS,
) -> Path:
    """A copy of the client config ``source`` changed by ``edit``, that gives up on the router
    after ``timeout_ms`` (the generated configs wait 15 s)."""
    config = json5.loads(source.read_text())
    edit(config)
    config["connect"]["timeout_ms"] = {"client": timeout_ms}
    target.write_text(json.dumps(config))
    target.chmod(0o600)
    return target


def generate(*args: str) -> tuple[int, str]:
    """``pidrone classroom credentials ARGS`` in this process: (exit code, stderr)."""
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["classroom", "credentials", *args])
    return code, stderr.getvalue()


def generated(*args: str) -> None:
    code, err = generate(*args)
    assert code == 0, err


def labels(collector: Collector, key: str, since: float = float("-inf")) -> set[bytes]:
    return {r.payload for r in collector.on(key, since)}


def load_validator() -> ModuleType:
    """docker/validate.py, which reads compose files as compose does (loaded once a process:
    tests/drone/test_docker_files.py loads it under the same name)."""
    if "docker_validate" in sys.modules:
        return sys.modules["docker_validate"]
    path = REPO / "docker" / "validate.py"
    spec = importlib.util.spec_from_file_location("docker_validate", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


class Tap:
    """A TCP relay in front of the router that keeps every byte it carries, both ways."""

    def __init__(self, router_port: int) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.router_port = router_port
        self._seen = bytearray()
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def seen(self) -> bytes:
        with self._lock:
            return bytes(self._seen)

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.server.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.router_port))
            for source, sink in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(source, sink), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65536):
                with self._lock:
                    self._seen += data
                sink.sendall(data)
        with contextlib.suppress(OSError):
            sink.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        self.server.close()


@dataclass
class Room:
    """A classroom folder, its router process, and this module's clients of it."""

    dir: Path
    port: int
    protocol: str  # tcp, or tls
    procs: Processes
    buses: list[Bus] = field(default_factory=list)
    router: Proc = field(init=False)

    @property
    def endpoint(self) -> str:
        return f"{self.protocol}/127.0.0.1:{self.port}"

    def file(self, name: str) -> Path:
        return self.dir / name

    def start_router(self, name: str = "router") -> Proc:
        self.router = self.procs.cli(
            "router", "--config", str(self.file("router.json5")), name=name
        )
        return self.router

    def bus(self, config: str) -> ConfigBus:
        bus = ConfigBus(self.file(config))
        self.buses.append(bus)
        return bus

    def putter(self, config: Path, label: str, *keys: str) -> Proc:
        """PUTTER in a process of its own; returns once its session is open."""
        proc = self.procs.start([sys.executable, "-c", PUTTER, str(config), label, *keys], label)
        assert wait_until(lambda: "open" in proc.stdout(), 15.0), proc.describe()
        return proc


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # A rendezvous of its own: nothing here may meet a pidrone on the default port by accident.
    env.update(PIDRONE_RENDEZVOUS=f"tcp/127.0.0.1:{free_port()}", PYTHONUNBUFFERED="1")
    env.pop("PIDRONE_DRONE", None)
    return env


@contextlib.contextmanager
def _room(folder: Path, port: int, *extra: str) -> Iterator[Room]:
    """Credentials for alpha, bravo, two viewers and the grader in ``folder``, and their
    router listening on ``port``, until the end of the block."""
    code, err = generate(
        "--drones", "alpha", "bravo", "--viewers", "2", "--grader",
        "--router-address", "127.0.0.1", "--listen", f"tcp/127.0.0.1:{port}",
        "--out", str(folder), *extra,
    )  # fmt: skip
    assert code == 0, err
    procs = Processes(folder.parent / f"{folder.name}-procs", _env(), "alpha")
    room = Room(folder, port, "tls" if "--tls" in extra else "tcp", procs)
    try:
        room.start_router()
        room.router.wait_for_stderr("listening on " + room.endpoint)
        yield room
    finally:
        for bus in room.buses:
            with contextlib.suppress(zenoh.ZError):
                bus.close()
        procs.cleanup()


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Room]:
    """The password classroom: drones alpha and bravo, two viewers, the grader; its router."""
    with _room(tmp_path_factory.mktemp("room") / "classroom", free_port()) as room:
        yield room


@dataclass
class Traffic:
    """What the module's clients received, and the processes that put it."""

    viewer: ConfigBus
    viewer_seen: Collector
    alpha_seen: Collector
    bravo_seen: Collector
    simulator: Proc
    putters: dict[str, Proc]


@pytest.fixture(scope="module")
def traffic(room: Room) -> Traffic:
    """alpha's simulator (a pidrone service on drone-alpha.json5), and PUTTER on bravo's range
    key with bravo's, the grader's, alpha's and viewer-2's credentials; viewer-1 listens to
    everything, alpha and bravo each to their own keys."""
    viewer = room.bus("viewer-1.json5")
    viewer_seen = viewer.collect("pidrone/**")
    alpha_seen = room.bus("drone-alpha.json5").collect(f"{ALPHA.prefix}/**")
    bravo_seen = room.bus("drone-bravo.json5").collect(f"{BRAVO.prefix}/**")
    simulator = room.procs.cli(
        "run", "simulator", "--drone", "alpha", "--seed", "1",
        "--config", str(room.file("drone-alpha.json5")), name="simulator-alpha",
    )  # fmt: skip
    configs = {
        "bravo": "drone-bravo.json5",
        "grader": "grader.json5",
        "alpha": "drone-alpha.json5",
        "viewer-2": "viewer-2.json5",
    }
    putters = {
        label: room.putter(room.file(config), label, BRAVO.range)
        for label, config in configs.items()
    }
    simulator.wait_running(timeout=20.0)
    return Traffic(viewer, viewer_seen, alpha_seen, bravo_seen, simulator, putters)


# -- the generator ---------------------------------------------------------------------------
def test_the_files_are_what_the_router_and_clients_need(room: Room) -> None:
    """Secrets are 0600, the router config is what the issue asks for, and each client
    config is a client of the router's endpoint that logs in as its own user."""
    passwords = credentials.read_passwords(room.file("passwords.txt"))
    assert set(passwords) == {"alpha", "bravo", "viewer-1", "viewer-2", "grader"}
    assert len(set(passwords.values())) == 5 and min(map(len, passwords.values())) >= 20
    for name in ("passwords.txt", "drone-alpha.json5", "viewer-1.json5", "grader.json5"):
        assert room.file(name).stat().st_mode & 0o777 == 0o600, name
    conf = json5.loads(room.file("router.json5").read_text())
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == [room.endpoint]
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["transport"]["auth"]["usrpwd"] == {"dictionary_file": "passwords.txt"}
    assert conf["access_control"]["enabled"] is True
    assert conf["access_control"]["default_permission"] == "deny"
    client = json5.loads(room.file("drone-alpha.json5").read_text())
    assert client["mode"] == "client"
    assert client["connect"]["endpoints"]["client"] == [room.endpoint]
    assert client["connect"]["timeout_ms"] == {"client": 15000}
    assert client["transport"]["auth"]["usrpwd"] == {
        "user": "alpha",
        "password": passwords["alpha"],
    }


def test_running_it_again_adds_drones_and_keeps_every_password(tmp_path: Path) -> None:
    out = tmp_path / "classroom"
    generated("--drones", "pi1", "pi2", "--router-address", "10.0.0.5", "--out", str(out))
    before = credentials.read_passwords(out / "passwords.txt")
    generated("--drones", "pi3", "--viewers", "2", "--out", str(out))
    after = credentials.read_passwords(out / "passwords.txt")
    assert set(after) == {"pi1", "pi2", "pi3", "viewer-1", "viewer-2"}
    assert {user: after[user] for user in before} == before
    # The router address and the rules follow: pi3 is a client of the same router, with rules.
    pi3 = json5.loads((out / "drone-pi3.json5").read_text())
    assert pi3["connect"]["endpoints"]["client"] == ["tcp/10.0.0.5:7447"]
    acl = json5.loads((out / "router.json5").read_text())["access_control"]
    assert {"id": "drone-pi3", "usernames": ["pi3"]} in acl["subjects"]


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--drones", "pi/1"], "'pi/1'"),
        (["--drones", "pi*"], "'pi*'"),
        (["--drones", "pi 1"], "'pi 1'"),
        (["--drones", "a#b"], "'a#b'"),
        (["--drones", "pi$1"], "'pi$1'"),
        (["--drones", "pi?"], "'pi?'"),
        (["--drones", "viewer-3"], "'viewer-3'"),
        (["--drones", "pi1", "--listen", "udp/0.0.0.0:7447"], "udp/0.0.0.0:7447"),
        (["--drones", "pi1", "--listen", "tcp/0.0.0.0:99999"], "tcp/0.0.0.0:99999"),
        (["--drones", "pi1", "--router-address", "bad host"], "'bad host'"),
        (["--drones", "pi1", "--rendezvous", "udp/1.2.3.4:1"], "udp/1.2.3.4:1"),
        (["--viewers", "2"], "--drones"),
    ],
)
def test_bad_values_exit_2_with_one_line_naming_them(
    tmp_path: Path, args: list[str], named: str
) -> None:
    code, err = generate(*args, "--out", str(tmp_path / "classroom"))
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and named in err, err
    assert not (tmp_path / "classroom" / "router.json5").exists()


def test_an_out_folder_that_is_not_one_it_wrote_is_one_line(tmp_path: Path) -> None:
    a_file = tmp_path / "notes.txt"
    a_file.write_text("not a folder")
    code, err = generate("--drones", "pi1", "--out", str(a_file))
    assert code == 2 and len(err.splitlines()) == 1 and "is not a folder" in err, err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "router.json5").write_text('{ mode: "router" }')
    code, err = generate("--drones", "pi1", "--out", str(foreign))
    assert code == 2 and len(err.splitlines()) == 1 and "not a router config" in err, err


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda p: p.chmod(0o644), "mode 0644"),
        (lambda p: p.write_text("pi1:abc\npi2 no colon\n"), "passwords.txt:2"),
        (lambda p: p.write_text("pi1:\n"), "passwords.txt:1"),
        (lambda p: p.write_text("pi1:a\npi1:b\n"), "appears twice"),
    ],
)
def test_a_damaged_password_file_is_refused_by_generator_and_router(
    tmp_path: Path, damage: Callable[[Path], object], named: str
) -> None:
    out = tmp_path / "classroom"
    generated("--drones", "pi1", "--out", str(out))
    damage(out / "passwords.txt")
    code, err = generate("--drones", "pi2", "--out", str(out))
    assert code == 2 and len(err.splitlines()) == 1 and named in err, err
    with pytest.raises(ValueError, match=re.escape(named)):
        router.check_config(out / "router.json5")


@pytest.mark.parametrize(
    ("text", "named"),
    [
        (None, "does not exist"),
        ('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"] ', "is not JSON5"),
        ('["router"]', "not a JSON5 object"),
        ('{ transport: { auth: { usrpwd: { dictionary_file: "gone.txt" } } } }', "gone.txt"),
        ('{ transport: { link: { tls: { listen_certificate: "tls/x.pem" } } } }', "x.pem"),
    ],
)
def test_a_broken_router_config_is_one_line(tmp_path: Path, text: str | None, named: str) -> None:
    path = tmp_path / "router.json5"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(named)) as raised:
        router.check_config(path)
    assert "\n" not in str(raised.value)


def test_pidrone_router_stops_on_a_broken_config_with_one_line(room: Room, tmp_path: Path) -> None:
    broken = tmp_path / "router.json5"
    broken.write_text((room.file("router.json5")).read_text().replace("passwords.txt", "nope.txt"))
    proc = room.procs.cli("router", "--config", str(broken), name="router-broken")
    assert proc.wait_exit(20.0) == 2
    lines = proc.stderr().strip().splitlines()
    assert len(lines) == 1 and "nope.txt" in lines[0] and "does not exist" in lines[0], lines


# -- who gets through --------------------------------------------------------------------------
def test_a_drone_reaches_its_own_keys(traffic: Traffic) -> None:
    """alpha's simulator, a client on drone-alpha.json5, reaches a viewer and alpha's own
    subscriber through the router; its liveliness token is visible to the viewer."""
    for key in (ALPHA.range, ALPHA.imu, ALPHA.truth):
        traffic.viewer_seen.wait_for(key, count=20, timeout=20.0)
    traffic.alpha_seen.wait_for(ALPHA.range, count=20, timeout=10.0)
    traffic.viewer.wait_alive(ALPHA, {"simulator"})
    assert traffic.simulator.alive(), traffic.simulator.describe()
    traffic.simulator.assert_clean_log()


def test_a_put_on_another_drones_keys_never_arrives(traffic: Traffic) -> None:
    """The same client puts on bravo's range key as bravo, as the grader and as alpha: bravo's
    own subscriber and the viewer get bravo's and the grader's, never alpha's."""
    for seen in (traffic.bravo_seen, traffic.viewer_seen):
        assert wait_until(lambda s=seen: labels(s, BRAVO.range) >= {b"bravo", b"grader"}, 15.0)
    time.sleep(0.5)  # alpha's putter has been putting all along: long enough to have arrived
    assert traffic.putters["alpha"].alive(), traffic.putters["alpha"].describe()
    assert labels(traffic.bravo_seen, BRAVO.range) == {b"bravo", b"grader"}
    assert labels(traffic.viewer_seen, BRAVO.range) == {b"bravo", b"grader"}
    # Nor does alpha's liveliness token on bravo's keys.
    assert traffic.viewer.alive(BRAVO) == {"putter-bravo", "putter-grader"}


def test_a_viewers_put_is_dropped(traffic: Traffic) -> None:
    """viewer-2 puts on bravo's range key with the same client: nothing of it arrives, while
    viewer-1, on the same router, receives."""
    assert wait_until(lambda: b"bravo" in labels(traffic.bravo_seen, BRAVO.range), 15.0)
    time.sleep(0.5)
    assert traffic.putters["viewer-2"].alive(), traffic.putters["viewer-2"].describe()
    assert b"viewer-2" not in labels(traffic.bravo_seen, BRAVO.range)
    assert b"viewer-2" not in labels(traffic.viewer_seen, BRAVO.range)
    assert "putter-viewer-2" not in traffic.viewer.alive(BRAVO)


def test_pidrone_doctor_works_as_a_viewer(room: Room, traffic: Traffic) -> None:
    traffic.viewer_seen.wait_for(ALPHA.range, count=5, timeout=20.0)
    doctor = room.procs.cli(
        "doctor", "--seconds", "1.5", "--config", str(room.file("viewer-1.json5")), name="doctor"
    )
    doctor.finish(timeout=30.0)
    out = doctor.stdout()
    assert re.search(r"alpha\s.*simulator", out), out
    assert ALPHA.range in out and "putter-bravo" in out, out
    assert "putter-alpha" not in out and "putter-viewer-2" not in out, out


def test_the_dashboard_works_as_a_viewer(room: Room, traffic: Traffic) -> None:
    """``pidrone dashboard --config viewer-1.json5``: a viewer sees alpha's keys through the
    secured router, and its own subscriptions put nothing."""
    traffic.viewer_seen.wait_for(ALPHA.range, count=5, timeout=20.0)
    port = free_port()
    dashboard = room.procs.cli(
        "dashboard", "--port", str(port), "--config", str(room.file("viewer-1.json5")),
        name="dashboard-viewer",
    )  # fmt: skip
    health: dict = {}

    def sees_alpha() -> bool:
        nonlocal health
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                health = json.loads(r.read())
        except OSError:
            return False
        return ALPHA.range in health.get("keys", {})

    assert wait_until(sees_alpha, 30.0), (health, dashboard.describe())
    assert "alpha" in health["drones"]
    assert health["keys"][ALPHA.range]["count"] > 0
    os.kill(dashboard.pid, signal.SIGINT)
    assert dashboard.wait_exit(10.0) == 0


# -- who is refused ----------------------------------------------------------------------------
def test_a_wrong_password_is_refused_in_one_log_line(room: Room, tmp_path: Path) -> None:
    """A pidrone service with a wrong password: exit 2 and one line that names the router and
    the user, no traceback. Zenoh's own error says nothing of credentials."""

    def wrong(config: dict) -> None:
        config["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"

    config = variant(room.file("drone-alpha.json5"), tmp_path / "wrong.json5", wrong)
    proc = room.procs.cli("run", "ema", "--drone", "alpha", "--config", str(config), name="ema")
    with pytest.raises(zenoh.ZError, match=r"^Unable to connect to any of") as raw:
        zenoh.open(zenoh.Config.from_file(str(config)))
    assert "credential" not in str(raw.value) and "password" not in str(raw.value)
    assert proc.wait_exit(30.0) == 2
    lines = proc.stderr().strip().splitlines()
    expected = f"the router at {room.endpoint} refused these credentials (user alpha)"
    assert len(lines) == 1 and expected in lines[0], lines


def _refusal(config: Path) -> str:
    """What the transport says when the router turns the client of ``config`` away."""
    try:
        session = open_session(TransportOptions(config=config), LOG)
    except RouterRefused as exc:
        return str(exc)
    session.close()
    return f"{config.name} was let in"


def _refusals(*configs: Path) -> list[str]:
    """``_refusal`` of each config, all at once: each waits out its connect timeout."""
    with ThreadPoolExecutor(len(configs)) as pool:
        return list(pool.map(_refusal, configs))


def test_an_unknown_user_and_an_anonymous_client_are_refused(room: Room, tmp_path: Path) -> None:
    def stranger(config: dict) -> None:
        config["transport"]["auth"]["usrpwd"] = {"user": "zulu", "password": "whatever"}

    def anonymous(config: dict) -> None:
        del config["transport"]

    unknown = variant(room.file("drone-alpha.json5"), tmp_path / "unknown.json5", stranger)
    nobody = variant(room.file("viewer-1.json5"), tmp_path / "anonymous.json5", anonymous)
    said_unknown, said_nobody = _refusals(unknown, nobody)
    assert f"at {room.endpoint} refused these credentials (user zulu)" in said_unknown
    assert f"at {room.endpoint} refused a client without credentials" in said_nobody


def test_a_router_that_is_down_is_not_called_a_refusal(room: Room, tmp_path: Path) -> None:
    def elsewhere(config: dict) -> None:
        config["connect"]["endpoints"]["client"] = [f"tcp/127.0.0.1:{free_port()}"]

    config = variant(room.file("drone-alpha.json5"), tmp_path / "down.json5", elsewhere)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        open_session(TransportOptions(config=config), LOG)


def _session_config(mode: str, **values: object) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in values.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def test_a_password_session_cannot_link_to_a_session_without_one() -> None:
    """Why a drone's uplink needs TLS: a router that logs in with a password reaches nothing
    that has no password to answer with, such as the drone's own loopback services; the same
    router without one does."""
    rendezvous = f"tcp/127.0.0.1:{free_port()}"
    uplink = {"connect__endpoints": [rendezvous], "listen__endpoints": ["tcp/127.0.0.1:0"]}
    usrpwd = {"transport__auth__usrpwd": {"user": "alpha", "password": "secret"}}
    with (
        zenoh.open(_session_config("peer", listen__endpoints=[rendezvous])),
        zenoh.open(_session_config("router", **uplink, **usrpwd)) as with_password,
        zenoh.open(_session_config("router", **uplink)) as without,
    ):
        assert wait_until(lambda: bool(list(without.info.peers_zid())), 5.0)
        time.sleep(0.5)  # as long again as the one without a password took, and more
        assert list(with_password.info.peers_zid()) == []


# -- what crosses the wire ---------------------------------------------------------------------
def _through_tap(room: Room, tmp_path: Path, source: str, key: str, marker: bytes) -> Tap:
    """Open ``source``'s config through a tap, put ``marker`` where a viewer listens."""
    tap = Tap(room.port)

    def via_tap(config: dict) -> None:
        config["connect"]["endpoints"]["client"] = [f"{room.protocol}/127.0.0.1:{tap.port}"]

    config = variant(room.file(source), tmp_path / "tapped.json5", via_tap, timeout_ms=15_000)
    seen = room.bus("viewer-1.json5").collect(key)
    with zenoh.open(zenoh.Config.from_file(str(config))) as session:
        publisher = session.declare_publisher(key)

        def delivered() -> bool:
            publisher.put(marker)
            return bool(seen.on(key))

        assert wait_until(delivered, 15.0, interval=0.1), "the tapped put never arrived"
        publisher.undeclare()
    tap.close()
    return tap


def test_with_passwords_the_password_stays_home_but_the_data_does_not(
    room: Room, tmp_path: Path
) -> None:
    password = credentials.read_passwords(room.file("passwords.txt"))["alpha"]
    marker = b"tap-marker-7f3a"
    tap = _through_tap(room, tmp_path, "drone-alpha.json5", f"{ALPHA.prefix}/tap", marker)
    assert password.encode() not in tap.seen
    assert b"alpha" in tap.seen and marker in tap.seen


# -- a router restart (last of the password classroom: it restarts the module's router) -------
def test_a_restarted_router_keeps_the_rules(room: Room, traffic: Traffic) -> None:
    room.router.stop()
    restarted = room.start_router(name="router-restarted")
    restarted.wait_for_stderr("listening on " + room.endpoint)
    since = time.monotonic()
    traffic.viewer_seen.wait_for(ALPHA.range, count=20, timeout=30.0, since=since)
    assert wait_until(
        lambda: labels(traffic.bravo_seen, BRAVO.range, since) >= {b"bravo", b"grader"}, 20.0
    )
    time.sleep(0.5)
    assert labels(traffic.bravo_seen, BRAVO.range, since) == {b"bravo", b"grader"}
    assert labels(traffic.viewer_seen, BRAVO.range, since) == {b"bravo", b"grader"}
    assert traffic.simulator.alive(), traffic.simulator.describe()


# -- TLS ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tls_room(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Room]:
    """The TLS classroom. A drone charlie had a certificate, then was removed (its files
    deleted, the command run again): ``charlie-kept.json5`` is the config it kept."""
    folder = tmp_path_factory.mktemp("tls") / "classroom"
    port = free_port()
    tls = ["--tls", "--rendezvous", f"tcp/127.0.0.1:{free_port()}"]
    where = ["--router-address", "127.0.0.1", "--listen", f"tcp/127.0.0.1:{port}"]
    code, err = generate("--drones", "charlie", *where, "--out", str(folder), *tls)
    assert code == 0, err
    charlie = folder / "drone-charlie.json5"
    (folder.parent / "charlie-kept.json5").write_bytes(charlie.read_bytes())
    for path in (charlie, folder / "tls/clients/charlie.pem", folder / "tls/clients/charlie.key"):
        path.unlink()
    with _room(folder, port, *tls) as room:
        yield room


def test_tls_certificates_and_router_config(tls_room: Room) -> None:
    tls = tls_room.file("tls")
    conf = json5.loads(tls_room.file("router.json5").read_text())
    assert conf["listen"]["endpoints"] == [f"tls/127.0.0.1:{tls_room.port}"]
    assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
    assert "auth" not in conf["transport"]
    assert {"id": "drone-alpha", "cert_common_names": ["alpha"]} in conf["access_control"][
        "subjects"
    ]
    assert not any(s["id"] == "drone-charlie" for s in conf["access_control"]["subjects"])
    for key in ("ca.key", "router.key", "clients/alpha.key"):
        assert (tls / key).stat().st_mode & 0o777 == 0o600, key

    def openssl(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["openssl", *args], capture_output=True, text=True, check=False)

    text = openssl("x509", "-in", str(tls / "router.pem"), "-noout", "-text").stdout
    assert "IP Address:127.0.0.1" in text and "DNS:localhost" in text
    cert = str(tls / "clients" / "alpha.pem")
    assert openssl("verify", "-CAfile", str(tls / "ca.pem"), cert).returncode == 0
    assert "CN = alpha" in openssl("x509", "-in", cert, "-noout", "-subject").stdout
    day = 86400
    assert openssl("x509", "-in", cert, "-noout", "-checkend", str(729 * day)).returncode == 0
    assert openssl("x509", "-in", cert, "-noout", "-checkend", str(731 * day)).returncode == 1
    ca = str(tls / "ca.pem")
    assert openssl("x509", "-in", ca, "-noout", "-checkend", str(3649 * day)).returncode == 0


def test_tls_end_to_end_through_the_drones_uplink(tls_room: Room, tmp_path: Path) -> None:
    """drone.yml's ``uplink-tls`` command, run here with alpha's TLS config, carries alpha's
    loopback services to the classroom (a viewer receives), and nothing on bravo's keys."""
    validate = load_validator()
    config = tls_room.file("drone-alpha.json5")
    document = validate.load_compose(
        REPO / "docker" / "drone.yml",
        {**validate.REQUIRED_ENV, "PIDRONE_CLASSROOM_CONFIG": str(config)},
    )
    service = document["services"]["uplink-tls"]
    mounts = {target: source for source, target in validate.volume_mounts(service)}
    argv = [mounts.get(arg, arg) for arg in validate.pidrone_argv(service["command"])]
    assert str(config) in argv, argv
    viewer = tls_room.bus("viewer-1.json5")
    seen = viewer.collect("pidrone/**")
    rendezvous = json5.loads(config.read_text())["connect"]["endpoints"]["router"][0]
    local = tmp_path / "local-peer.json5"
    local.write_text(
        json.dumps({"mode": "peer", "listen": {"endpoints": [rendezvous]},
                    "scouting": {"multicast": {"enabled": False}}})
    )  # fmt: skip
    tls_room.putter(local, "local", ALPHA.range, BRAVO.range)  # the drone's loopback services
    uplink = tls_room.procs.cli(*argv, "--drone", "alpha", name="uplink-tls")
    seen.wait_for(ALPHA.range, count=10, timeout=30.0)
    viewer.wait_alive(ALPHA, {"router", "putter-local"})
    assert seen.on(BRAVO.range) == [] and viewer.alive(BRAVO) == set()
    uplink.stop(timeout=10.0)


def test_tls_refuses_a_client_without_a_certificate_or_from_another_ca(
    tls_room: Room, tmp_path: Path
) -> None:
    def no_certificate(config: dict) -> None:
        tls = config["transport"]["link"]["tls"]
        del tls["connect_certificate_base64"], tls["connect_private_key_base64"]

    nobody = variant(tls_room.file("viewer-1.json5"), tmp_path / "nocert.json5", no_certificate)
    other = tmp_path / "other"
    same_router = ["--router-address", "127.0.0.1", "--listen", f"tcp/127.0.0.1:{tls_room.port}"]
    generated("--drones", "alpha", "--tls", *same_router, "--out", str(other))
    foreign = variant(other / "drone-alpha.json5", tmp_path / "foreign.json5", lambda c: None)
    said_nobody, said_foreign = _refusals(nobody, foreign)
    where = f"tls/127.0.0.1:{tls_room.port}"
    assert f"at {where} refused a client without credentials" in said_nobody
    assert f"at {where} refused these credentials" in said_foreign


def test_tls_a_removed_drone_connects_but_can_do_nothing(tls_room: Room) -> None:
    viewer = tls_room.bus("viewer-1.json5")
    charlie = Keys("charlie")
    seen = viewer.collect(f"{charlie.prefix}/**")
    proc = tls_room.putter(tls_room.dir.parent / "charlie-kept.json5", "charlie", charlie.range)
    time.sleep(1.0)
    assert proc.alive() and seen.items == []
    assert viewer.alive(charlie) == set()


def test_tls_hides_the_data_on_the_wire(tls_room: Room, tmp_path: Path) -> None:
    marker = b"tap-marker-9c21"
    tap = _through_tap(tls_room, tmp_path, "drone-alpha.json5", f"{ALPHA.prefix}/tap", marker)
    assert len(tap.seen) > 1000 and marker not in tap.seen


# -- the page ----------------------------------------------------------------------------------
def _doc_commands() -> list[str]:
    """The command lines of the page's code blocks that have no language (not ```text),
    backslash continuations joined."""
    commands: list[str] = []
    fence: str | None = None  # the opening line of the block being read
    body: list[str] = []
    for line in DOC.read_text().splitlines():
        if not line.startswith("```"):
            body.append(line)
        elif fence is None:
            fence, body = line, []
        else:
            if fence == "```":
                commands += "\n".join(body).replace("\\\n", " ").splitlines()
            fence = None
    return [line.strip() for line in commands if line.strip()]


def test_every_command_on_the_page_is_one_pidrone_or_compose_takes() -> None:
    validate = load_validator()
    parser = cli.build_parser()
    uid = re.search(r"useradd .*--uid (\d+)", (REPO / "docker" / "Dockerfile.base").read_text())
    assert uid
    commands = _doc_commands()
    assert len(commands) >= 10
    for line in commands:
        argv = shlex.split(line, comments=True)
        env = {}
        while argv and re.fullmatch(r"[A-Z_]+=\S*", argv[0]):
            name, _, value = argv.pop(0).partition("=")
            env[name] = value
        if argv[0] == "pidrone":
            with contextlib.redirect_stderr(io.StringIO()) as err:
                try:
                    parser.parse_args(argv[1:])
                except SystemExit:
                    pytest.fail(f"pidrone refuses {line!r}: {err.getvalue()}")
        elif argv[:2] == ["docker", "compose"]:
            compose = REPO / argv[argv.index("-f") + 1]
            document = validate.load_compose(compose, {**validate.REQUIRED_ENV, **env})
            services = document["services"].values()
            if "--profile" in argv:
                profile = argv[argv.index("--profile") + 1]
                assert any(profile in s.get("profiles", []) for s in services), line
            for name in env:
                assert name in compose.read_text(), f"{compose.name} never reads {name}"
            assert argv[-2:] == ["up", "-d"], line
        elif argv[:2] == ["sudo", "chown"]:
            assert argv[2] == f"{uid.group(1)}:{uid.group(1)}", line
        else:
            pytest.fail(f"the page shows {line!r}, which no test runs or parses")


def test_classroom_yml_runs_the_folders_router_config_from_the_folder(room: Room) -> None:
    validate = load_validator()
    compose = REPO / "docker" / "classroom.yml"
    open_router = validate.load_compose(compose, validate.REQUIRED_ENV)["services"]["zenoh-router"]
    assert open_router["command"] == ["-c", "/etc/zenoh/router.json5"]
    assert open_router["working_dir"] == "/etc/zenoh"
    env = {**validate.REQUIRED_ENV, "PIDRONE_CLASSROOM_DIR": str(room.dir)}
    secured = validate.load_compose(compose, env)["services"]["zenoh-router"]
    mounts = dict(validate.volume_mounts(secured))
    assert mounts[str(room.dir)] == secured["working_dir"] == "/etc/zenoh/classroom"
    assert secured["command"] == ["-c", "/etc/zenoh/classroom/router.json5"]
    assert (room.dir / "router.json5").is_file()
