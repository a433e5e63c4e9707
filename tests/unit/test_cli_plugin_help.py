"""``pidrone --help`` lists each command another package adds with its own help line, read
from the source of the module its entry point names, without importing that module."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from pidrone.services.tools import cli


def test_pidrone_help_gives_each_grading_command_its_own_line() -> None:
    from pidrone.grader.cli import register

    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "COLUMNS": "400"},
    )
    assert done.returncode == 0, done.stderr
    assert "see pidrone grade" not in done.stdout, done.stdout
    words = " ".join(done.stdout.split())  # a long name puts its help on the next line
    for command in register():
        assert f" {command.name} {command.help} " in words, (command.name, done.stdout)
    # the test of test_cli.py that --help imports nothing of the grader holds with it
    assert cli.plugin_help(cli._entry_points()) == {c.name: c.help for c in register()}


def test_a_module_that_cannot_be_read_points_to_its_help(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "landing.py").write_text(
        "from x import Command\n\n"
        "def register():\n"
        '    return [Command("land", "put it down", "m", "a", "r")]\n'
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    plugins = {
        name: EntryPoint(name, value, cli.ENTRY_POINT_GROUP)
        for name, value in [
            ("land", "landing:register"),
            ("hover", "landing:register"),  # no row of that name
            ("fly", "no_such_package.sub:register"),
        ]
    }
    assert cli.plugin_help(plugins) == {
        "land": "put it down",
        "hover": "from landing: see pidrone hover --help",
        "fly": "from no_such_package.sub: see pidrone fly --help",
    }
    assert "landing" not in sys.modules  # read, never imported
