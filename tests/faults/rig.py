"""The fault-injection rig: the service set started for real, a witness session on the bus, a
recorder, and the invariants every fault case asserts when it ends.

Every case checks the same four promises:

1. **no crash**: every service process is still running when the faults end, and stops with
   exit code 0 on SIGINT (it never logged an ERROR or a traceback);
2. **nothing non-finite**: every ``state_t`` and ``ukf_stats_t`` the witness received is finite;
3. **a sane covariance**: every ukf2d covariance is symmetric and positive definite;
4. **nothing lost by the recorder, or every loss counted exactly**: on each key, from the
   first message the recorder logged there to the last one published (the services stop
   before the recorder does), every message the witness received (and every reading the test
   itself published) is in the recorder's log, byte for byte, and the log has no gap in any
   stream's ``header.seq`` (``pidrone log info --json``'s ``"lost"`` is 0 on every key). Only
   where the test cut the recorder off on purpose (``outages``: a router restart) may the
   log lack messages, and then each one the witness got is among those the seq accounting
   counts lost on its key. Either way, the losses the recorder itself reported when it
   stopped ("lost N of M on KEY") are, key by key, exactly those its log lacks.
"""

from __future__ import annotations

import math
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pidrone.interfaces import Keys, codec, state_t, ukf_stats_t
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.seq_gaps import GapCounter, read_seq
from tests.support.bus import Bus, Collector, Received
from tests.support.processes import Proc, Processes
from tests.support.waiting import wait_until

ESTIMATOR_DIMENSIONS = {"ukf2d": 2, "ema": 1}
# The recorder's summary when it stops: a line per key that lost messages (seq_gaps.loss_text).
RECORDED_LINE = "recorded "
REPORTED_LOSS = re.compile(r"lost (\d+) of \d+ on (\S+)")


def assert_positive_definite(msg: state_t) -> None:
    """Finite, symmetric and strictly positive definite: what a UKF's P must stay."""
    cov = np.asarray(msg.covariance, dtype=float)
    assert np.all(np.isfinite(cov)) and np.all(np.isfinite(msg.mean)), (msg.mean, cov)
    assert np.allclose(cov, cov.T, rtol=0.0, atol=1e-12), cov
    eigenvalues = np.linalg.eigvalsh(cov)
    assert float(eigenvalues.min()) > 0.0, (eigenvalues, cov)


@dataclass
class Rig:
    """One fault case's processes and observers. ``start`` brings them up; ``finish`` stops them
    and asserts the four promises."""

    procs: Processes
    bus: Bus
    keys: Keys
    log_path: Path
    services: dict[str, Proc] = field(default_factory=dict)
    recorder: Proc | None = None
    witness: Collector | None = None
    # Spans (monotonic) in which the recorder was cut off from the bus on purpose, e.g. a
    # router restart: what the witness got in them need not be in the log.
    outages: list[tuple[float, float]] = field(default_factory=list)
    # Hostile payloads the test put on the bus itself: not outputs of a service.
    injected: list[tuple[str, bytes]] = field(default_factory=list)

    # -- bring-up --------------------------------------------------------------------------
    @classmethod
    def start(
        cls,
        procs: Processes,
        open_bus: Callable[[], Bus],
        keys: Keys,
        tmp_path: Path,
        services: Iterable[str] = ("ukf2d", "ema"),
        service_args: Iterable[str] = (),
    ) -> Rig:
        """Start ``services`` (``pidrone run NAME``) and a recorder of the drone's keys; open the
        witness once they are up. The first service holds the rendezvous."""
        names = list(services)
        extra = list(service_args)
        started = {name: procs.service(name, *extra) for name in names}
        started[names[0]].wait_running()
        return cls._observe(procs, open_bus, keys, tmp_path, started, set(names), extra)

    @classmethod
    def under_launcher(
        cls,
        procs: Processes,
        open_bus: Callable[[], Bus],
        keys: Keys,
        tmp_path: Path,
        services: set[str],
        up_args: Iterable[str],
    ) -> Rig:
        """``pidrone up UP_ARGS`` (which runs ``services``), a recorder and the witness."""
        launcher = procs.cli("up", *up_args, "--drone", keys.drone, name="up")
        launcher.wait_for_stderr("running on drone", count=len(services), timeout=30.0)
        return cls._observe(procs, open_bus, keys, tmp_path, {"up": launcher}, services, [])

    @classmethod
    def _observe(
        cls,
        procs: Processes,
        open_bus: Callable[[], Bus],
        keys: Keys,
        tmp_path: Path,
        started: dict[str, Proc],
        alive: set[str],
        transport_args: list[str],
    ) -> Rig:
        rig = cls(procs, open_bus(), keys, tmp_path / "faults.lcmlog", started)
        rig.recorder = procs.cli(
            "record", keys.everything, "--out", str(rig.log_path), "--drone", keys.drone,
            *transport_args, name="recorder",
        )  # fmt: skip
        rig.witness = rig.bus.collect(keys.everything)
        rig.bus.wait_alive(keys, {*alive, "recorder"})
        for proc in started.values():
            proc.wait_running()
        rig.recorder.wait_running()
        return rig

    # -- observations ----------------------------------------------------------------------
    def inject(self, key: str, payload: bytes) -> None:
        """Put a hostile payload on ``key``; the checks of what services published skip it,
        the recorder must still log it."""
        self.bus.put(key, payload)
        self.injected.append((key, payload))

    def _outputs(self, key_filter: Callable[[str], bool], since: float) -> list[Received]:
        assert self.witness is not None
        injected = set(self.injected)
        return [
            r
            for r in self.witness.items
            if key_filter(r.key) and r.arrival > since and (r.key, r.payload) not in injected
        ]

    def received(self, key: str, since: float = -math.inf) -> list[Received]:
        assert self.witness is not None
        return self.witness.on(key, since)

    def states(self, estimator: str, since: float = -math.inf) -> list[state_t]:
        key = self.keys.state(estimator)
        return [
            codec.decode(r.payload, state_t, r.key)
            for r in self._outputs(lambda k: k == key, since)
        ]

    def wait_for_states(
        self, estimator: str, count: int, timeout: float = 15.0, since: float = -math.inf
    ) -> list[state_t]:
        assert self.witness is not None
        self.witness.wait_for(self.keys.state(estimator), count, timeout, since)
        return self.states(estimator, since)

    def assert_running(self) -> None:
        for proc in [*self.services.values(), self.recorder]:
            assert proc is not None and proc.alive(), f"crashed: {proc and proc.describe()}"

    # -- the promises ----------------------------------------------------------------------
    def assert_estimates_sane(self) -> None:
        """Promises 2 and 3 over everything the witness received."""
        for received in self._outputs(lambda key: True, -math.inf):
            if "/state/" in received.key:
                msg = codec.decode(received.payload, state_t, received.key)
                n = ESTIMATOR_DIMENSIONS.get(msg.estimator)
                assert n is None or msg.n == n, (received.key, msg.n)
                if msg.estimator == "ukf2d":
                    assert_positive_definite(msg)
                else:
                    assert all(map(math.isfinite, [*msg.mean, *np.ravel(msg.covariance)]))
            elif "/analysis/" in received.key:
                stats = codec.decode(received.payload, ukf_stats_t, received.key)
                assert math.isfinite(stats.error) and math.isfinite(stats.stddev), stats

    def finish(self, published: Iterable[tuple[str, bytes]] = ()) -> None:
        """Stop everything (each must exit 0 with a clean log) and assert the four promises.
        ``published`` is what the test put on the bus itself (the feed's readings)."""
        self.assert_running()
        # The publishers stop first, then the recorder: once the services have exited and the
        # witness has seen the last thing they sent, nothing is in flight, so everything the
        # witness got must be in the log, to the end (no allowance for how busy the machine is).
        for proc in self.services.values():
            proc.stop(timeout=10.0)
        assert self.witness is not None
        wait_until(_settled(self.witness), timeout=5.0, interval=0.3)
        assert self.recorder is not None
        self.recorder.stop(timeout=10.0)
        self.assert_estimates_sane()
        self.assert_recorder_kept([*published, *self.injected])

    def assert_recorder_kept(
        self, published: list[tuple[str, bytes]], up_until: float = math.inf
    ) -> None:
        """Promise 4: the log holds every message seen on the bus while the recorder was up,
        or, within an outage, lacks only messages its seq accounting counts lost.

        "Up" runs, on each key, from the first message the recorder logged there to the end:
        the witness's copy of every message in that span, and every reading the test published
        in it, must be in the log (as a multiset: a message published twice is logged twice)."""
        events = read_events(self.log_path)
        assert events, f"the recorder logged nothing: {self.recorder and self.recorder.describe()}"
        logged = Counter((key, payload) for _, key, payload in events)
        lost = self.log_losses(events)
        assert self.witness is not None
        seen = [r for r in self.witness.items if r.arrival < up_until]
        in_outage = {
            (r.key, r.payload) for r in seen if any(a <= r.arrival <= b for a, b in self.outages)
        }
        for name, stream in (
            ("witnessed", [(r.key, r.payload) for r in seen]),
            ("published", published),  # the test's own readings: never sent in an outage
        ):
            expected = _from_first_logged(stream, logged)
            missing = Counter(expected) - logged
            per_key = Counter(key for key, _ in missing.elements())
            # Missing from the log and excused: seen in an outage, on a key whose seq
            # accounting counts at least as many lost. Anything else was lost silently.
            silent = Counter(
                {
                    (key, payload): n
                    for (key, payload), n in missing.items()
                    if (key, payload) not in in_outage or per_key[key] > lost.get(key, 0)
                }
            )
            assert not silent, (
                f"{sum(silent.values())} of {len(expected)} {name} messages are not in the "
                f"recorder's log and not counted lost, on keys {sorted({k for k, _ in silent})}"
                f" (lost by seq, by key: {lost})\n"
                + _where_missing(silent, events, self.witness.items)
                + (self.recorder.describe() if self.recorder is not None else "")
            )
        if not self.outages:
            assert not any(lost.values()), f"the log has seq gaps (lost by key): {lost}"
        self.assert_losses_reported(lost)

    def log_losses(self, events: list[tuple[int, str, bytes]]) -> dict[str, int]:
        """Per key, the seqs missing from the log, by ``pidrone log info``'s rules (one stream
        per key); the test's hostile payloads, whose seqs are random, left out."""
        injected = set(self.injected)
        gaps = GapCounter()
        for _, key, payload in events:
            if (key, payload) not in injected:
                gaps.add_payload(key, payload)
        return {key: counts.lost for key, counts in gaps.items()}

    def assert_losses_reported(self, lost: dict[str, int]) -> None:
        """What the recorder said it lost when it stopped, key by key, is what its log lacks
        (keys with hostile payloads aside: their random seqs make up losses and restarts)."""
        assert self.recorder is not None and not self.recorder.alive()
        stderr = self.recorder.stderr()
        summary = stderr[stderr.rfind(RECORDED_LINE) :]
        assert RECORDED_LINE in summary, self.recorder.describe()
        reported = {key: int(n) for n, key in REPORTED_LOSS.findall(summary)}
        hostile = {key for key, _ in self.injected}
        for key in sorted((set(lost) | set(reported)) - hostile):
            assert reported.get(key, 0) == lost.get(key, 0), (
                f"{key}: the recorder reported {reported.get(key, 0)} lost, its log lacks "
                f"{lost.get(key, 0)}\n{self.recorder.describe()}"
            )


def _from_first_logged(
    stream: list[tuple[str, bytes]], logged: Counter[tuple[str, bytes]]
) -> list[tuple[str, bytes]]:
    """``stream`` without, on each key, what came before the first message logged on that key:
    a subscription reaches each publisher on its own, so "up" starts per key."""
    started: set[str] = set()
    kept = []
    for key, payload in stream:
        if key not in started and (key, payload) in logged:
            started.add(key)
        if key in started:
            kept.append((key, payload))
    return kept


def _seq(payload: bytes) -> int | None:
    return read_seq(payload)


def _where_missing(
    missing: Counter[tuple[str, bytes]],
    events: list[tuple[int, str, bytes]],
    witnessed: list[Received],
) -> str:
    """Where each missing message sat: its seq, when the witness got it (against the last
    message it got), and the seqs the log holds around it on its key."""
    end = witnessed[-1].arrival if witnessed else 0.0
    lines = []
    for key, payload in sorted(missing, key=lambda item: (item[0], _seq(item[1]) or -1)):
        seq = _seq(payload)
        arrival = next((r.arrival for r in witnessed if (r.key, r.payload) == (key, payload)), None)
        logged = [s for _, k, p in events if k == key and (s := _seq(p)) is not None]
        at = next((i for i, s in enumerate(logged) if seq is not None and s > seq), len(logged))
        when = "?" if arrival is None else f"{arrival - end:+.3f} s from the end"
        around = logged[max(0, at - 5) : at + 5]
        lines.append(
            f"  {key} seq {seq}, witnessed {when}; logged around it: {around} "
            f"(the key's first logged seqs {logged[:5]}, {len(logged)} logged)"
        )
    return "\n".join(lines[:20]) + "\n"


def _settled(collector: Collector) -> Callable[[], bool]:
    last = [-1]

    def check() -> bool:
        count = len(collector.items)
        settled, last[0] = count == last[0], count
        return settled

    return check


def sleep_until(started: float, offset_s: float) -> None:
    """Sleep until ``offset_s`` after ``started`` (monotonic): a long feed keeps its rate
    instead of drifting by each sleep's error."""
    delay = started + offset_s - time.monotonic()
    if delay > 0:
        time.sleep(delay)
