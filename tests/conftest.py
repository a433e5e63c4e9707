"""Fixtures of the suites that start real services in separate processes over real Zenoh sessions
(integration, faults, drone, dashboard).

Every test gets its own rendezvous port (``$PIDRONE_RENDEZVOUS`` in its subprocesses) and its
own drone name, so tests never see each other, nor a ``pidrone`` running on the default port
7447. Whatever a test leaves running is killed (with its process group) at teardown.
"""

from __future__ import annotations

import os
import re
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from pidrone.interfaces import Keys
from pidrone.services.tools.wheel import build_wheel
from tests.support.bus import Bus
from tests.support.ports import free_port
from tests.support.processes import Processes

ROOT = Path(__file__).resolve().parents[1]
# The grader's cache of the canned flights (grader/scenario_cache.py): one for every test
# process of every run, outside the tester's home; its file names carry the code's hash.
os.environ.setdefault("PIDRONE_CACHE", str(Path(tempfile.gettempdir()) / "pidrone-test-cache"))


@pytest.fixture(scope="session")
def course_wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This checkout's wheel, built once a test process (what the template and the
    Gradescope bundle carry)."""
    return build_wheel(ROOT, tmp_path_factory.mktemp("wheel"))


@pytest.fixture
def port() -> int:
    """A free loopback TCP port: this test's rendezvous."""
    return free_port()


@pytest.fixture
def endpoint(port: int) -> str:
    """This test's rendezvous endpoint."""
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def drone(request: pytest.FixtureRequest) -> str:
    """A drone name no other test uses (a safe key chunk)."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", request.node.name)[:40]
    return f"it_{base}_{uuid.uuid4().hex[:6]}"


@pytest.fixture
def keys(drone: str) -> Keys:
    return Keys(drone)


@pytest.fixture
def env(endpoint: str, drone: str) -> dict[str, str]:
    """The environment of every subprocess of this test."""
    result = dict(os.environ)
    result.update(
        PIDRONE_RENDEZVOUS=endpoint,
        PIDRONE_DRONE=drone,
        PYTHONUNBUFFERED="1",
        MPLBACKEND="Agg",
    )
    return result


@pytest.fixture
def procs(tmp_path: Path, env: dict[str, str], drone: str) -> Iterator[Processes]:
    """Start subprocesses (``procs.service``, ``procs.cli``); leftovers are killed."""
    processes = Processes(tmp_path / "procs", env, drone)
    try:
        yield processes
    finally:
        processes.cleanup()


@pytest.fixture
def open_bus(endpoint: str) -> Iterator[Callable[[], Bus]]:
    """Open plain Zenoh sessions on this test's endpoint; call it once a service listens there
    (a peer retries a refused connect only after a back-off)."""
    buses: list[Bus] = []

    def factory() -> Bus:
        bus = Bus(endpoint)
        buses.append(bus)
        return bus

    try:
        yield factory
    finally:
        for bus in buses:
            bus.close()


# The modules that take longest (corpora graded in module fixtures, whole guides run), longest
# first, as `--durations=0` summed per file found them. Collected first, they start at once
# and overlap the rest of the suite instead of trailing it on one worker while the others idle.
HEAVIEST_FIRST = (
    "tests/grader/test_batch.py",
    "tests/checkoff/test_checkoff.py",
    "tests/grader/test_grading.py",
    "tests/dashboard/test_browser.py",
    "tests/unit/test_cli.py",
    "tests/grader/test_sandbox.py",
    "tests/integration/test_ctrl_c.py",
    "tests/integration/test_topic_info.py",
    "tests/grader/test_history.py",
    "tests/grader/test_realworld.py",
    "tests/grader/test_grade7d.py",
)


# Tests that count every message of a busy bus (Zenoh drops when a link falls behind, as it is
# made to): collected last, they run once the corpora's grading no longer loads the machine.
LOADED_BUS_LAST = ("tests/faults/",)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {path: i for i, path in enumerate(HEAVIEST_FIRST)}

    def order(item: pytest.Item) -> int:
        path = item.nodeid.split("::")[0]
        if path.startswith(LOADED_BUS_LAST):
            return len(rank) + 1
        return rank.get(path, len(rank))

    items.sort(key=order)
