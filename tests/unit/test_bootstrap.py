"""``./pidrone``'s first set-up shows pip's (or uv's) own progress on stderr rather than
silencing it, and says when the virtual environment is ready. The installers here are stand-ins
that record how they were called and print what the real ones print, so no package is
downloaded."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# A stand-in for python: `-c` runs the real interpreter (the script's version check),
# `-m venv DIR` makes DIR/bin/python (this script again) and DIR/bin/pidrone, `-m pip install`
# prints pip's lines and makes DIR/bin/uv.
FAKE_PYTHON = """#!/usr/bin/env bash
echo "python $*" >> "$FAKE_LOG"
here="$(cd "$(dirname "$0")" && pwd)"
case "$1" in
  -c) exec {real} "$@" ;;
esac
if [ "$1 $2" = "-m venv" ]; then
  mkdir -p "$3/bin" && cp "$0" "$3/bin/python"
  printf '#!/usr/bin/env bash\\necho pidrone "$@"\\n' > "$3/bin/pidrone"
  chmod +x "$3/bin/python" "$3/bin/pidrone"
  exit 0
fi
echo "Collecting uv"
echo "Successfully installed uv-0.0.0"
{{
  echo '#!/usr/bin/env bash'
  echo 'echo "uv $*" >> "$FAKE_LOG"'
  echo 'echo "Resolved 42 packages in 1.0s"'
  echo 'exit ${{FAKE_UV_CODE:-0}}'
}} > "$here/uv"
chmod +x "$here/uv"
"""


@pytest.fixture
def fake(tmp_path: Path) -> dict[str, str]:
    python = tmp_path / "python3"
    python.write_text(FAKE_PYTHON.format(real=shlex.quote(sys.executable)))
    python.chmod(0o755)
    return {
        **os.environ,
        "PYTHON": str(python),
        "PIDRONE_VENV": str(tmp_path / "venv"),
        "FAKE_LOG": str(tmp_path / "calls.log"),
    }


def bootstrap(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(ROOT / "pidrone"), "--bootstrap-only"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_first_set_up_shows_the_installers_progress(fake: dict[str, str]) -> None:
    done = bootstrap(fake)
    assert done.returncode == 0, done.stderr
    calls = Path(fake["FAKE_LOG"]).read_text().splitlines()
    installs = [c for c in calls if " install " in f" {c} "]
    assert any(c.startswith("python -m pip") and c.endswith("install uv") for c in installs)
    assert any(c.startswith("uv pip install") and "-e" in c for c in installs), calls
    assert not any("--quiet" in c or " -q" in c for c in installs), installs
    assert "Collecting uv" in done.stderr and "Resolved 42 packages" in done.stderr
    assert "is ready (" in done.stderr
    assert done.stdout == ""  # stdout stays the command's own
    again = bootstrap(fake)  # set up: nothing more to install, nothing said
    assert again.returncode == 0 and again.stderr == "", again.stderr


def test_without_uv_pip_installs_and_shows_it(fake: dict[str, str]) -> None:
    done = bootstrap({**fake, "FAKE_UV_CODE": "1"})
    assert done.returncode == 0, done.stderr
    calls = Path(fake["FAKE_LOG"]).read_text().splitlines()
    fallback = [c for c in calls if c.startswith("python -m pip") and c.endswith("[dev]")]
    assert fallback and not any("--quiet" in c for c in fallback), calls
    assert "installing with pip instead" in done.stderr
    assert done.stderr.count("Collecting uv") >= 2  # pip's own lines, each time
