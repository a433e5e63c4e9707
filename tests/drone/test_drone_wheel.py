"""The drone's wheel holds nothing of the grader: installed alone, ``pidrone --help`` names no
grade command, ``pidrone.grader`` cannot be imported, and the services still run their flags.

The install is a plain ``pip install --no-deps --target`` of the wheel; the interpreter then
starts without site processing (``-S``), with that folder first and this environment's
site-packages (the dependencies) after it, so the checkout's editable install is not seen.
"""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from pidrone.services.tools.wheel import drone_wheel

pytestmark = pytest.mark.heavy


@pytest.fixture(scope="module")
def installed(course_wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    wheel = drone_wheel(course_wheel, tmp_path_factory.mktemp("drone-wheel"))
    target = tmp_path_factory.mktemp("drone-site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", target, wheel],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return target


def run_installed(site: Path, code: str) -> subprocess.CompletedProcess[str]:
    dependencies = sysconfig.get_paths()["purelib"]
    prelude = f"import sys; sys.path[:0] = [{str(site)!r}, {dependencies!r}]\n"
    return subprocess.run(
        [sys.executable, "-S", "-c", prelude + code],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_the_drone_wheel_has_no_grader_and_a_record_that_matches(course_wheel: Path) -> None:
    with zipfile.ZipFile(course_wheel) as full:
        assert any(n.startswith("pidrone/grader/") for n in full.namelist())
    wheel = drone_wheel(course_wheel, course_wheel.parent / "drone")
    with zipfile.ZipFile(wheel) as slim:
        names = slim.namelist()
        (record,) = [n for n in names if n.endswith(".dist-info/RECORD")]
        (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        listed = {row.split(",")[0] for row in slim.read(record).decode().splitlines()}
        assert not any(n.startswith("pidrone/grader/") for n in names)
        assert listed == set(names), "RECORD lists exactly the files of the wheel"
        text = slim.read(entry_points).decode()
        assert "pidrone.commands" not in text and "grader" not in text
        assert "pidrone = pidrone.services.tools.cli:main" in text


def test_installed_alone_pidrone_names_no_grade_command(installed: Path) -> None:
    assert not (installed / "pidrone" / "grader").exists()
    shown = run_installed(
        installed,
        "from pidrone.services.tools import cli\n"
        "print(cli.__file__)\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n",
    )
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout.startswith(str(installed)), "the installed copy, not the checkout's"
    assert "usage: pidrone" in shown.stdout and "run" in shown.stdout
    commands = {line.split()[0] for line in shown.stdout.splitlines() if line.startswith("    ")}
    assert {"run", "echo", "up"} <= commands and "grade" not in commands, commands
    refused = run_installed(installed, "import pidrone.grader")
    assert refused.returncode != 0 and "No module named 'pidrone.grader'" in refused.stderr
    service = run_installed(
        installed,
        "from pidrone.services.tools import cli\n"
        "try:\n"
        "    cli.main(['run', 'ukf2d', '--help'])\n"
        "except SystemExit as exc:\n"
        "    raise SystemExit(exc.code)\n",
    )
    assert service.returncode == 0 and "--ir-var" in service.stdout, service.stderr
