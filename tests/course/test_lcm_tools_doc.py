"""The LCM tools guide (course_docs/lcm_tools.md), run as its reader runs it: from a fresh clone
of this repository, with LCM's programs from this project's virtual environment (first on
``PATH``, as ``pidrone`` is), on a multicast port of the test's own: ``$LCM_DEFAULT_URL``, which
LCM's programs and ``pidrone bridge lcm`` both read, so the page's lines need no ``--url``.

The lines marked ``# (with Java)`` (javac, jar) and ``# (with a display)`` (lcm-spy's window)
are listed as skipped; ``test_the_guides_java_lines_make_lcm_spys_jar`` runs the Java ones
where a JDK is installed.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from pidrone.interfaces import Keys
from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRun, DocRunner
from tests.support.ports import free_udp_port

ROOT = classroom.REPO_ROOT
GUIDE = ROOT / "course_docs" / "lcm_tools.md"
VENV_BIN = Path(sys.executable).parent
NUMBER = re.compile(r"-?\d+\.\d+(e-?\d+)?")

pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture
def drone() -> str:
    """A short drone name: each of its keys must fit in an LCM channel (63 bytes)."""
    return "lcmdoc"


def run_guide(home: Path, env: dict[str, str], guide: Path = GUIDE) -> tuple[Path, DocRun]:
    checkout = doc_commands.course_checkout(ROOT, home / "pidrone-ukf")
    reader = doc_commands.reader_env(home, VENV_BIN, env)
    reader["LCM_DEFAULT_URL"] = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    run = DocRunner(home, checkout, reader).run(guide)
    print(run.report())
    assert not run.failures, run.failure_report()
    return checkout, run


# The bridge, LCM's subscriber and lcm-logger are tested in make test
# (tests/integration/test_lcm_bridge.py); the whole guide from a fresh clone in make test-heavy.
@pytest.mark.heavy
def test_the_lcm_tools_guide_runs(tmp_path: Path, env: dict[str, str], keys: Keys) -> None:
    """The live bus through the bridge into lcm-logger's log, which ``pidrone log info`` reads
    with the drone's keys; the log's ranges played back by lcm-logplayer through
    ``--to-zenoh sensor/range`` into a fresh ukf2d, whose altitudes ``pidrone echo`` prints."""
    checkout, run = run_guide(tmp_path / "home", env)
    reasons = {line.skip for line, _ in run.skipped}
    assert reasons == {"with Java", "with a display", "as root"}, run.report()
    assert len(run.ran) == 13, run.report()
    assert (checkout / "build" / "lcm-java" / "pidrone" / "range_t.java").is_file()

    info = subprocess.run(
        [str(VENV_BIN / "pidrone"), "log", "info", str(checkout / "bus.lcmlog"), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    logged = {k["key"]: k for k in json.loads(info.stdout)["keys"]}
    for key in (keys.range, keys.imu, keys.truth, keys.state("ukf2d")):
        assert logged.get(key, {}).get("messages", 0) > 0, sorted(logged)

    echo = next(r for r in run.ran if r.command.startswith("pidrone echo state/ukf2d"))
    altitudes = [float(line) for line in echo.output.split() if NUMBER.fullmatch(line)]
    assert len(altitudes) >= 10, echo.output[-2000:]
    assert all(-0.5 < z < 3.0 for z in altitudes), altitudes
    bridge = next(r for r in run.ran if "--to-zenoh sensor/range" in r.command)
    into_zenoh = re.search(r"and (\d+) LCM → Zenoh; refused", bridge.output)
    assert into_zenoh and int(into_zenoh.group(1)) >= len(altitudes), bridge.output[-2000:]


@pytest.mark.heavy  # a Java build: with the other builds, in make test-heavy
@pytest.mark.skipif(
    shutil.which("javac") is None or shutil.which("jar") is None, reason="no JDK here"
)
def test_the_guides_java_lines_make_lcm_spys_jar(tmp_path: Path, env: dict[str, str]) -> None:
    """Section 1 with its Java lines unmarked: the jar holds a class of every type."""
    text = GUIDE.read_text()
    section = text[text.index("## 1.") : text.index("## 2.")]
    java_only = tmp_path / "java_lines.md"
    java_only.write_text(section.replace("# (with Java)", ""))
    checkout, run = run_guide(tmp_path / "home", env, java_only)
    assert not run.skipped or {line.skip for line, _ in run.skipped} == {"as root"}
    with zipfile.ZipFile(checkout / "build" / "pidrone_lcmtypes.jar") as jar:
        classes = {Path(name).stem for name in jar.namelist() if name.endswith(".class")}
    types = {path.stem for path in (checkout / "interfaces" / "lcm").glob("*.lcm")}
    assert types and types <= classes, (types, classes)
