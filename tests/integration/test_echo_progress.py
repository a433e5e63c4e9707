"""``pidrone echo KEY -n N`` shows its progress on a terminal's standard error (count, rate,
time left) and nothing of it anywhere else: ``> ir_data.txt`` holds the values alone."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from pidrone.interfaces import Keys, codec, range_t
from pidrone.services.tools.echo import Progress
from tests.support.bus import Bus
from tests.support.processes import CLI, Processes
from tests.support.terminal import Terminal

pytestmark = pytest.mark.zenoh

VALUES = [round(0.3 + 0.01 * i, 2) for i in range(40)]


def publish(bus: Bus, keys: Keys) -> None:
    bus.wait_subscribed(keys.range)
    for i, value in enumerate(VALUES):
        msg = range_t()
        msg.header.utime = 1_000_000 + 20_000 * i
        msg.header.seq = i
        msg.range, msg.min_range, msg.max_range = value, 0.0, 3.0
        bus.put(keys.range, codec.encode(msg))


def test_progress_on_the_terminal_and_only_values_in_the_file(
    env: dict[str, str], open_bus: Callable[[], Bus], keys: Keys, drone: str, tmp_path: Path
) -> None:
    data = tmp_path / "ir_data.txt"
    argv = [*CLI, "echo", "sensor/range", "--field", "range", "-n", str(len(VALUES))]
    with data.open("wb") as out, Terminal([*argv, "--drone", drone], env, stdout=out) as term:
        term.wait_for("running on drone")
        publish(open_bus(), keys)
        assert term.wait_exit(20.0) == 0, term.text()
        shown = term.text()
    assert [float(line) for line in data.read_text().splitlines()] == VALUES
    assert f"echo: {len(VALUES)}/{len(VALUES)} in " in shown, shown
    assert "\x1b[K" in shown  # drawn in place
    assert "Traceback" not in shown


def test_no_progress_when_standard_error_is_not_a_terminal(
    procs: Processes, open_bus: Callable[[], Bus], keys: Keys
) -> None:
    echo = procs.cli("echo", keys.range, "--field", "range", "-n", str(len(VALUES)), name="echo")
    echo.wait_running()
    publish(open_bus(), keys)
    echo.finish(timeout=20.0)
    assert [float(line) for line in echo.stdout().splitlines()] == VALUES
    assert f"/{len(VALUES)}" not in echo.stderr() and "\x1b" not in echo.stderr(), echo.stderr()


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_progress_line_counts_rates_and_estimates_the_rest() -> None:
    """2000 values at 50 Hz: 21 in 0.4 s, 1979 are left, about 40 s."""
    import io

    clock = Clock()
    out = io.StringIO()
    progress = Progress(2000, out, clock)
    progress.update(1)
    assert out.getvalue().endswith("echo: 1/2000")
    clock.now += 0.4
    progress.update(21)
    assert out.getvalue().endswith("echo: 21/2000, 50.0 Hz, about 40 s left")
    clock.now += 0.01
    progress.update(22)  # redrawn at most every PROGRESS_EVERY_S
    assert out.getvalue().endswith("about 40 s left")
    clock.now = 100.0 + 1999 / 50
    progress.update(2000)
    progress.finish(2000)
    assert out.getvalue().endswith("\r\x1b[Kecho: 2000/2000 in 40 s\n")
    assert Progress(10, out, clock).text(5, clock.now) == "echo: 5/10"  # no rate before a span
    long = Progress(100_000, io.StringIO(), clock)
    long.first = 0.0
    assert long.text(101, 10.0) == "echo: 101/100000, 10.0 Hz, about 166 min 30 s left"
