"""The Foxglove guide (course_docs/foxglove.md), run as its reader runs it: from a fresh clone of
this repository, with this project's virtual environment first on ``PATH``. Foxglove itself is
the reader's; what the page's lines must give it is checked in their output: the server on its
port, and every key the course's layout plots advertised, live and from a played log."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from pidrone.interfaces import Keys
from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRunner
from tests.support.foxglove import LAYOUT, LAYOUT_DRONE, layout_series

ROOT = classroom.REPO_ROOT
GUIDE = ROOT / "course_docs" / "foxglove.md"
VENV_BIN = Path(sys.executable).parent

pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(300)]


# The guide's lines are what tests/integration/test_foxglove.py tests in make test (up --foxglove,
# a client on its channels); the whole guide from a fresh clone runs in make test-heavy.
@pytest.mark.heavy
def test_the_foxglove_guide_runs(tmp_path: Path, env: dict[str, str]) -> None:
    """The set with the server as drone ``sim``, the keys listed beside it; a simulated log
    played through the estimators; a second server on its own port and keys."""
    home = tmp_path / "home"
    checkout = doc_commands.course_checkout(ROOT, home / "pidrone-ukf")
    runner = DocRunner(home, checkout, doc_commands.reader_env(home, VENV_BIN, env))
    with doc_commands.fixed_ports():  # the page's port 8766
        run = runner.run(GUIDE)
    print(run.report())
    assert not run.failures, run.failure_report()
    assert len(run.ran) == 6, run.report()
    assert {line.skip for line, _ in run.skipped} == {"in the classroom"}, run.report()
    live, played = (r for r in run.ran if r.command.startswith("pidrone up "))
    assert "Foxglove WebSocket server on ws://127.0.0.1:8766" in live.output, live.output
    plotted = {s.topic for s in layout_series(json.loads(LAYOUT.read_text()))}
    missing = [t for t in sorted(plotted) if f"advertised {t} " not in live.output]
    assert not missing, (missing, live.output[-3000:])
    listed = next(r for r in run.ran if r.command.startswith("pidrone topic list"))
    assert all(topic in listed.output for topic in plotted), listed.output
    sim = Keys(LAYOUT_DRONE)
    for key in (sim.range, sim.truth, sim.state("ukf2d"), sim.analysis("ukf2d")):
        assert f"advertised {key} " in played.output, (key, played.output[-3000:])
