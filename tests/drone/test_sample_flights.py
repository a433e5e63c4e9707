"""The sample flight logs in ``course_docs/samples/`` are the project's own simulated flight
controller's (``pidrone sim-fc --write-tlog/--write-bin``): the command makes them again byte
for byte, each is small, and ``pidrone log import`` turns each into a scenario that holds the
hover they record."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import codec, range_t
from pidrone.interfaces.eventlog import read_events

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "course_docs" / "samples"
CLI = [sys.executable, "-m", "pidrone.services.tools.cli"]
# the command that made them
MOTION = ["--wobble", "1", "--wobble-hz", "0.5", "--roll", "2", "--pitch", "-1.5", "--yaw", "40"]


def test_the_samples_are_what_sim_fc_writes(tmp_path: Path) -> None:
    tlog, dataflash = tmp_path / "hover.tlog", tmp_path / "hover.bin"
    argv = [*CLI, "sim-fc", "--write-tlog", str(tlog), "--write-bin", str(dataflash)]
    done = subprocess.run(
        [*argv, *MOTION, "--seconds", "20"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert f"wrote {tlog}: 20 s of flight" in done.stdout
    for made in (tlog, dataflash):
        committed = SAMPLES / made.name
        assert made.read_bytes() == committed.read_bytes(), f"{committed} is not sim-fc's"
        assert committed.stat().st_size < 200_000


@pytest.mark.parametrize("name", ["hover.tlog", "hover.bin"])
def test_log_import_takes_each_sample(name: str, tmp_path: Path) -> None:
    out = tmp_path / "hover.lcmlog"
    done = subprocess.run(
        [*CLI, "log", "import", str(SAMPLES / name), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    events = read_events(out)
    kinds = {key.split("/", 2)[2] for _, key, _ in events}
    assert kinds == {"sensor/imu", "sensor/range", "truth/state"}
    ranges = [
        codec.decode(payload, range_t).range for _, key, payload in events if key.endswith("range")
    ]
    assert len(ranges) == 360  # 20 Hz for 20 s, a reading in ten without a return skipped
    assert abs(np.mean(ranges) - 0.6) < 0.02 and 0.005 < np.std(ranges) < 0.15


def test_a_bad_log_option_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run(
        [*CLI, "sim-fc", "--write-tlog", str(tmp_path / "no" / "such" / "dir.tlog")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "cannot write" in done.stderr
    assert "Traceback" not in done.stderr
