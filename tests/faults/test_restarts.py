"""Services killed mid-run: the launcher restarts each, and the restarted one starts over cleanly.

``pidrone up --others simulator ema`` runs the simulator, ukf2d, ema and analytics; a recorder and
the witness watch the bus. Each service in turn is killed with SIGKILL (no chance to clean up):
the launcher restarts it, the new process publishes again, and its first outputs are finite (a
restarted estimator initialises from its next range, it never resumes a stale state).
The run ends with the rig's four promises (see ``rig.py``), and the recorder's log holds every
restarted publisher from its first message: on each key, each time the seqs start over they
start at 0 (a restarted service whose first messages reached the witness but not the recorder
is how this test once failed on a busy machine).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, codec, ukf_stats_t
from pidrone.interfaces.eventlog import read_events
from pidrone.interfaces.seq_gaps import read_seq
from tests.support.bus import Bus
from tests.support.processes import Processes, children_of, cmdline

from .rig import Rig, assert_positive_definite

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

SERVICES = {"simulator", "ukf2d", "ema", "analytics"}


def service_pid(launcher_pid: int, name: str) -> int:
    """The pid of the launcher's child that runs ``pidrone run NAME``."""
    for pid in children_of(launcher_pid):
        argv = cmdline(pid)
        if "run" in argv and argv[argv.index("run") + 1 : argv.index("run") + 2] == [name]:
            return pid
    raise AssertionError(f"the launcher runs no {name}: {children_of(launcher_pid)}")


def run_starts(log: Path) -> dict[str, list[int]]:
    """Per key, the seq each run of it in the log begins with: a run starts at the key's first
    message and wherever its seq does not go up (one publisher a key at a time here)."""
    starts: dict[str, list[int]] = {}
    last: dict[str, int] = {}
    for _, key, payload in read_events(log):
        seq = read_seq(payload, key)
        if seq is None:
            continue
        if key not in last or seq <= last[key]:
            starts.setdefault(key, []).append(seq)
        last[key] = seq
    return starts


def test_each_service_killed_mid_run_is_restarted_and_starts_over_cleanly(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys, tmp_path: Path
) -> None:
    rig = Rig.under_launcher(
        procs, open_bus, keys, tmp_path, SERVICES, ["--others", "simulator", "ema"]
    )
    launcher = rig.services["up"]
    rig.wait_for_states("ukf2d", count=20)
    rig.wait_for_states("ema", count=20)

    for name in ("ukf2d", "ema", "analytics", "simulator"):
        victim = service_pid(launcher.pid, name)
        os.kill(victim, signal.SIGKILL)
        killed_at = time.monotonic()
        launcher.wait_for_stderr(f"{name} exited with signal 9; restarting", timeout=10.0)
        launcher.wait_for_stderr(f"started {name} (pid", count=2, timeout=10.0)
        assert service_pid(launcher.pid, name) != victim

        if name in ("ukf2d", "ema"):
            fresh = rig.wait_for_states(name, count=20, timeout=20.0, since=killed_at + 0.5)
            first = fresh[0]
            # A new process numbers its estimates from the start again.
            assert first.header.seq < 20, first.header.seq
            if name == "ukf2d":
                assert_positive_definite(first)
        elif name == "analytics":
            key = keys.analysis("ukf2d")
            rig.witness.wait_for(key, count=20, timeout=20.0, since=killed_at + 0.5)  # type: ignore[union-attr]
            for sample in rig.received(key, since=killed_at + 0.5):
                codec.decode(sample.payload, ukf_stats_t, sample.key)
        else:
            # A new simulator: sensor readings again, and both estimators follow them.
            rig.witness.wait_for(keys.range, count=50, timeout=20.0, since=killed_at + 0.5)  # type: ignore[union-attr]
            rig.wait_for_states("ukf2d", count=20, timeout=20.0, since=killed_at + 1.0)
        rig.assert_running()

    rig.finish()
    assert "all services stopped" in launcher.stderr()
    starts = run_starts(rig.log_path)
    restarted = {key: runs[1:] for key, runs in starts.items()}
    assert all(seqs == [0] * len(seqs) for seqs in restarted.values()), starts
    for key in (keys.state("ukf2d"), keys.state("ema"), keys.analysis("ukf2d"), keys.range):
        assert restarted.get(key), (key, starts)  # the recorder saw each victim start over
