"""``pidrone bridge lcm``: the live bus on LCM's UDP multicast, read by LCM's own Python
subscriber and its ``lcm-logger``, and LCM's messages into Zenoh, each crossing once.

Every test has its own LCM multicast port (``free_udp_port``) and a short drone name: an LCM
channel is 63 bytes at most, and the suite's usual drone names make longer keys.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import lcm
import pytest

from pidrone.interfaces import Keys, ReplayNode, codec, imu_t, range_t, state_t
from pidrone.interfaces.keys import message_type_for
from pidrone.services.lcm_bridge import (
    LCM_DEFAULT_URL,
    LcmBridge,
    RecentSends,
    check_url,
    lcm_channel_regex,
)
from tests.support.bus import Bus
from tests.support.ports import free_udp_port
from tests.support.processes import CLI, Processes
from tests.support.waiting import wait_until

from .checks import assert_sane_state

SELF_TEST = "LCM_SELF_TEST"
LCM_LOGGER = Path(lcm.LCM_BIN_DIR) / "lcm-logger"  # the wheel's own binary, not its wrapper


@pytest.fixture
def drone() -> str:
    """A drone name short enough for every key of it to be an LCM channel."""
    return f"lb{uuid.uuid4().hex[:8]}"


@pytest.fixture
def lcm_url() -> str:
    return f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"


class LcmTap:
    """LCM's own subscriber in this process: every (channel, payload), in arrival order."""

    def __init__(self, url: str) -> None:
        self.lc = lcm.LCM(url)
        self._items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.lc.subscribe(".*", self._add)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _add(self, channel: str, data: bytes) -> None:
        with self._lock:
            self._items.append((channel, bytes(data)))

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.lc.handle_timeout(50)

    def on(self, channel: str) -> list[bytes]:
        with self._lock:
            return [data for c, data in self._items if c == channel]

    def channels(self) -> set[str]:
        with self._lock:
            return {c for c, _ in self._items}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.fixture
def lcm_tap(lcm_url: str) -> Iterator[Callable[[], LcmTap]]:
    taps: list[LcmTap] = []

    def factory() -> LcmTap:
        taps.append(LcmTap(lcm_url))
        return taps[-1]

    yield factory
    for tap in taps:
        tap.close()


def bridge_counts(stderr: str) -> dict[str, int]:
    """The figures of the bridge's two lines at exit."""
    found = re.search(
        r"bridged (\d+) messages Zenoh → LCM and (\d+) LCM → Zenoh; refused (\d+) Zenoh → LCM "
        r"and (\d+) LCM → Zenoh\n.*its own messages back and not sent again: (\d+) from LCM, "
        r"(\d+) from Zenoh",
        stderr,
    )
    assert found, stderr[-3000:]
    names = ("to_lcm", "to_zenoh", "refused_to_lcm", "refused_to_zenoh", "own_lcm", "own_zenoh")
    return dict(zip(names, map(int, found.groups()), strict=True))


# -- the live bus to LCM -------------------------------------------------------------------------
@pytest.mark.zenoh
def test_the_live_bus_reaches_lcms_subscriber_and_lcm_logger(
    procs: Processes, keys: Keys, lcm_url: str, lcm_tap: Callable[[], LcmTap], tmp_path: Path
) -> None:
    """simulator + ukf2d + the bridge: LCM's Python subscriber gets the drone's keys as
    channels, each payload of the key's type and each once; lcm-logger's log of the same
    bus is what ``pidrone log info --json`` reads, with those keys and their types."""
    tap = lcm_tap()
    log_path = tmp_path / "bus.lcmlog"
    logger = procs.start([str(LCM_LOGGER), "--lcm-url", lcm_url, "-q", str(log_path)], "logger")
    # all at once: the first takes the rendezvous, the others join it
    procs.service("simulator")
    procs.service("ukf2d")
    bridge = procs.cli("bridge", "lcm", "--url", lcm_url, name="bridge")
    live = [keys.range, keys.imu, keys.truth, keys.state("ukf2d"), keys.innovation("ukf2d")]
    enough = {keys.range: 40, keys.imu: 15, keys.state("ukf2d"): 40}
    arrived = wait_until(
        lambda: all(len(tap.on(k)) >= n for k, n in enough.items()) and set(live) <= tap.channels(),
        timeout=30.0,
    )
    assert arrived, ({k: len(tap.on(k)) for k in live}, bridge.describe())
    logger.popen.send_signal(signal.SIGINT)  # lcm-logger closes its log on SIGINT
    assert logger.wait_exit(10.0) == 0, logger.describe()
    bridge.stop()
    counts = bridge_counts(bridge.stderr())

    # and LCM's own: each LCM instance checks its multicast with a message to itself
    ours = tap.channels() - {SELF_TEST}
    assert all(channel.startswith(keys.prefix + "/") for channel in ours), ours
    for key in live:
        payloads = tap.on(key)
        msg_type = message_type_for(key)
        assert msg_type is not None
        for payload in payloads:
            codec.decode(payload, msg_type, key)  # raises on a payload not of the key's type
        assert max(Counter(payloads).values()) == 1, f"{key}: a message came twice"
    seen = sum(len(tap.on(k)) for k in ours)
    assert 0 < seen <= counts["to_lcm"], (seen, counts)
    assert counts["to_zenoh"] == counts["refused_to_lcm"] == counts["own_lcm"] == 0, counts

    info = subprocess.run(
        [*CLI, "log", "info", str(log_path), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    summary = json.loads(info.stdout)
    logged = {k["key"]: k for k in summary["keys"]}
    assert set(live) <= set(logged), sorted(logged)
    for key in live:
        assert logged[key]["type"] == message_type_for(key).__name__  # type: ignore[union-attr]
    # the logger ran from before the bridge's first message to after the tap had 40 ranges
    assert logged[keys.range]["messages"] >= 20, logged[keys.range]
    assert sum(k["messages"] for k in logged.values()) <= counts["to_lcm"]
    assert logged[keys.range]["lost"] <= logged[keys.range]["messages"] // 10


# -- LCM into Zenoh ------------------------------------------------------------------------------
def range_payload(value: float, utime: int, seq: int) -> bytes:
    msg = range_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = utime, seq, "lcm"
    msg.range, msg.min_range, msg.max_range = value, 0.0, 3.0
    return codec.encode(msg)


@pytest.mark.zenoh
def test_lcm_ranges_reach_zenoh_once_and_ukf2d_estimates_from_them(
    procs: Processes,
    open_bus: Callable[[], Bus],
    keys: Keys,
    lcm_url: str,
    lcm_tap: Callable[[], LcmTap],
) -> None:
    """``--to-zenoh sensor/range 'state/*'`` beside ukf2d: ranges an LCM publisher sends come
    to a Zenoh subscriber once each, in order, and ukf2d estimates from them; nothing crosses
    twice though both directions take both keys (LCM's subscriber sees each range once, its
    own send; the estimates once on each side); three malformed payloads are refused with one
    log line and the ranges after them still cross."""
    ukf = procs.service("ukf2d")
    bridge = procs.cli(
        "bridge", "lcm", "--url", lcm_url, "--to-zenoh", "sensor/range", "state/*", name="bridge"
    )
    bridge.wait_running()  # its LCM subscription is up
    bus = open_bus()
    zenoh_side = bus.collect(keys.everything)
    bus.wait_alive(keys, {"ukf2d", "bridge"})
    tap = lcm_tap()
    sender = lcm.LCM(lcm_url)

    start = time.time_ns() // 1000
    sent = [range_payload(0.5 + 0.001 * i, start + 20_000 * i, i) for i in range(40)]
    malformed = [b"not lcm", sent[0][:-3], codec.encode(imu_t())]
    for payload in [*sent[:30], *malformed, *sent[30:]]:
        sender.publish(keys.range, payload)
        time.sleep(0.005)

    zenoh_side.wait_for(keys.range, count=len(sent), timeout=15.0)
    estimates = zenoh_side.wait_for(keys.state("ukf2d"), count=len(sent), timeout=15.0)
    assert wait_until(lambda: len(tap.on(keys.state("ukf2d"))) >= len(sent), 15.0)
    bridge.stop()
    ukf.stop()
    counts = bridge_counts(bridge.stderr())

    assert [r.payload for r in zenoh_side.on(keys.range)] == sent  # once each, in order
    sent_times = {codec.decode(p, range_t).header.utime for p in sent}
    for msg in zenoh_side.decoded(keys.state("ukf2d"), state_t):
        assert_sane_state(msg, 2)
        assert msg.header.utime in sent_times
    assert len(estimates) >= len(sent)
    # Each crosses once: LCM's subscriber has the test's own sends only, and every estimate
    # once on each side (one that came back would be there twice).
    assert tap.on(keys.range) == [*sent[:30], *malformed, *sent[30:]]
    on_zenoh = [r.payload for r in zenoh_side.on(keys.state("ukf2d"))]
    on_lcm = tap.on(keys.state("ukf2d"))
    assert max(Counter(on_zenoh).values()) == max(Counter(on_lcm).values()) == 1
    assert set(on_lcm) <= set(on_zenoh)
    assert counts["to_zenoh"] == len(sent) and counts["refused_to_zenoh"] == len(malformed)
    assert counts["own_zenoh"] == len(sent), counts  # its range puts, back at its subscription
    assert counts["own_lcm"] == len(on_lcm), counts  # its estimates' sends, looped back
    refusals = [line for line in bridge.stderr().splitlines() if "not bridged to Zenoh" in line]
    assert len(refusals) == 1 and keys.range in refusals[0], refusals


@pytest.mark.zenoh
def test_a_bad_url_or_an_untyped_key_exits_2_in_one_line(procs: Processes) -> None:
    for argv, why in (
        (["--url", "udpm://10.1.2.3:7667"], "no IPv4 multicast group"),
        (["--to-zenoh", "alive/simulator"], "no message type"),
    ):
        bridge = procs.cli("bridge", "lcm", *argv, name="bad")
        assert bridge.wait_exit(30.0) == 2, bridge.describe()
        errors = [line for line in bridge.stderr().splitlines() if "ERROR" in line]
        assert len(errors) == 1 and why in errors[0], bridge.stderr()


# -- the parts -----------------------------------------------------------------------------------
def test_the_bridge_knows_its_own_sends_once_each_for_a_while() -> None:
    now = [0.0]
    recent = RecentSends(window_s=2.0, limit=3, clock=lambda: now[0])
    recent.add("a", b"1")
    recent.add("a", b"1")
    assert not recent.take("b", b"1") and not recent.take("a", b"2")
    assert recent.take("a", b"1") and recent.take("a", b"1") and not recent.take("a", b"1")
    recent.add("a", b"1")
    now[0] = 2.5  # its copy never came back: forgotten after the window
    assert not recent.take("a", b"1") and len(recent) == 0
    for payload in (b"1", b"2", b"3", b"4"):  # the oldest beyond the limit goes
        recent.add("a", payload)
    assert not recent.take("a", b"1") and recent.take("a", b"4") and len(recent) == 2


def test_the_lcm_subscription_takes_every_channel_the_patterns_do() -> None:
    patterns = ["pidrone/d-1.x/sensor/range", "pidrone/d-1.x/state/*"]
    regex = re.compile(lcm_channel_regex(patterns))
    assert regex.fullmatch("pidrone/d-1.x/sensor/range")
    assert not regex.fullmatch("pidrone/d-1.x/sensor/range2")
    assert not regex.fullmatch("pidrone/dX1.x/sensor/range")  # the dot is no wildcard
    assert regex.fullmatch("pidrone/d-1.x/state/ukf2d")
    assert regex.fullmatch("pidrone/d-1.x/state/a/b")  # more than the pattern: includes decides
    assert not regex.fullmatch("pidrone/d-1.x/sensor/imu")
    wide = re.compile(lcm_channel_regex(["pidrone/*/sensor/range", "pidrone/d/**"]))
    assert wide.fullmatch("pidrone/pi7/sensor/range") and wide.fullmatch("pidrone/d/sensor/imu")


def test_lcm_urls_are_checked_where_the_bridge_can_tell() -> None:
    assert check_url(LCM_DEFAULT_URL) == LCM_DEFAULT_URL
    assert check_url("udpm://239.255.76.67:7668") and check_url("memq://")
    for bad, why in (
        ("239.255.76.67:7667", "no LCM URL"),
        ("udpm://10.0.0.1:7667", "multicast"),
        ("udpm://239.255.76.67:99999", "port"),
        ("udpm://239.255.76.67:7667?ttl=x", "ttl"),
    ):
        with pytest.raises(ValueError, match=why):
            check_url(bad)


def test_a_burst_waits_in_lcm_for_the_bridges_intake() -> None:
    """A hundred ranges sent while the bridge's intake is held (its thread starved of a CPU)
    all reach Zenoh once it goes on: LCM's own queue of a subscription, 30 by default, lost
    one of 40 so in a loaded test run, silently."""
    url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    node = ReplayNode([], drone="burst")
    held = threading.Event()
    publish = node.publish_raw

    def held_publish(key: str, payload: bytes) -> None:
        held.wait(10.0)
        publish(key, payload)

    node.publish_raw = held_publish  # type: ignore[method-assign]
    bridge = LcmBridge(node, url, [], [node.keys.range], "this-session")
    sender = lcm.LCM(url)
    sent = [range_payload(0.3 + i / 1000, 1_000_000 + i * 10_000, i) for i in range(100)]
    for payload in sent:
        sender.publish(node.keys.range, payload)
    time.sleep(0.5)  # the first in the intake, held; the rest in LCM's queue
    held.set()

    def received() -> list[bytes]:
        return [o.payload for o in node.outputs if o.key == node.keys.range]

    assert wait_until(lambda: len(received()) >= len(sent), 10.0), len(received())
    assert received() == sent
    bridge.close()
