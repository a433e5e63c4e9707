"""``pidrone up --dashboard``: the dashboard joins the set of processes the launcher keeps
alive; without the flag nothing changes; a taken port is refused before anything starts."""

from __future__ import annotations

import socket
import subprocess
import sys

from pidrone.services.tools import cli, launch_plan, launcher, up
from tests.support.processes import CLI


def test_the_dashboard_is_planned_only_when_asked_for() -> None:
    parser = cli.build_parser()
    plain = parser.parse_args(["up", "--others", "simulator"])
    assert [s.name for s in launch_plan.plan_services(plain)] == [
        "ukf2d",
        "simulator",
        "ema",
        "analytics",
    ]
    args = parser.parse_args(
        ["up", "--others", "simulator", "--dashboard", "--dashboard-port", "9123"]
    )
    plan = launch_plan.plan_services(args)
    assert [s.name for s in plan] == ["ukf2d", "simulator", "ema", "analytics", "dashboard"]
    command = launcher.Launcher(plan, ["--drone", "vm"]).command(plan[-1])
    assert command == [
        sys.executable,
        "-m",
        "pidrone.services.dashboard",
        "--port",
        "9123",
        "--no-browser",  # the launcher opens the page once, not each restart
        "--drone",
        "vm",
    ]
    others = launcher.Launcher(plan, ["--drone", "vm"]).command(plan[0])
    assert others[2:5] == ["pidrone.services.tools.cli", "run", "ukf2d"]


def test_a_taken_dashboard_port_stops_up_before_it_starts_anything() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        result = subprocess.run(
            [*CLI, "up", "--others", "simulator", "--dashboard", "--dashboard-port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert result.returncode == 2, result.stderr
    assert f"port {port} is in use" in result.stderr and "--dashboard-port" in result.stderr
    assert "started" not in result.stderr and "Traceback" not in result.stderr


def test_a_headless_pi_serves_the_dashboard_on_every_address() -> None:
    """``up --dashboard --host 0.0.0.0``: the dashboard listens on every address, and the
    launcher checks that port and announces the page on it."""
    args = cli.build_parser().parse_args(
        ["up", "--others", "simulator", "--dashboard", "--host", "0.0.0.0", "--no-browser"]
    )
    plan = launch_plan.plan_services(args)
    dashboard = plan[-1]
    assert dashboard.name == "dashboard"
    assert dashboard.argv == ["--host", "0.0.0.0", "--no-browser"]
    assert dashboard.args.host == "0.0.0.0" and dashboard.args.port == 8765
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
    args = cli.build_parser().parse_args(
        ["up", "--dashboard", "--host", "0.0.0.0", "--dashboard-port", str(port), "--no-browser"]
    )
    announcer = up.check_dashboard(launch_plan.plan_services(args), open_page=False)
    assert announcer is not None and (announcer.host, announcer.port) == ("0.0.0.0", port)
    assert announcer.url == f"http://127.0.0.1:{port}/"  # what this machine opens
