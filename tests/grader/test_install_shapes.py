"""The grader as its users install it: the Gradescope bundle through its own ``setup.sh`` and
``run_autograder``, as root, into a real (non-editable) wheel install outside ``/tmp``.

An editable checkout and a wheel lay the grader's files out differently (the wheel puts the
grader's folder, which the sandbox covers, inside the virtualenv, which it does not), so the
suite's own editable install cannot stand in for this. ``setup.sh`` runs as Gradescope runs it,
with the autograder root moved (``AUTOGRADER_ROOT``) under ``/var/lib``; it installs the wheel
and its dependencies from the package index. The reference solution must score 100 and the
stencil 0 in each shape a submission arrives in: a repository, a zip unpacked with its top
folder, and the student's file uploaded alone.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from pidrone.grader import bundle
from pidrone.grader.submission import STUDENT_FILE

ROOT = Path(__file__).resolve().parents[2]
SOLUTION = ROOT / "solutions"
STENCIL = ROOT / "stencil"
SETUP_TIMEOUT_S = 900

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(SETUP_TIMEOUT_S + 300),
    pytest.mark.skipif(os.geteuid() != 0, reason="setup.sh runs as root, as on Gradescope"),
    pytest.mark.skipif(shutil.which("bwrap") is None, reason="bubblewrap is not installed"),
]


@pytest.fixture(scope="module")
def autograder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """An /autograder tree set up by the bundle's setup.sh; removed afterwards."""
    archive = tmp_path_factory.mktemp("bundle") / "autograder.zip"
    bundle.build_bundle(archive, ROOT)
    # Outside /tmp and the home folder, as /autograder is: the sandbox covers those.
    root = Path("/var/lib/pidrone-tests") / f"autograder-{uuid.uuid4().hex[:8]}"
    source = root / "source"
    with zipfile.ZipFile(archive) as z:
        for info in z.infolist():
            target = source / info.filename
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(info))
            target.chmod((info.external_attr >> 16) & 0o777)
    shutil.copy2(source / "run_autograder", root / "run_autograder")
    env = {
        **os.environ,
        "AUTOGRADER_ROOT": str(root),
        "PATH": f"{Path(sys.base_prefix) / 'bin'}:/usr/bin:/bin",
        "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    }
    env.pop("VIRTUAL_ENV", None)
    try:
        done = subprocess.run(
            ["bash", str(source / "setup.sh")],
            env=env,
            capture_output=True,
            text=True,
            timeout=SETUP_TIMEOUT_S,
            check=False,
        )
        assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
        installed = subprocess.run(
            [str(root / "venv/bin/python"), "-c", "import pidrone.grader; print(pidrone.__path__)"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert "site-packages" in installed, f"not a wheel install: {installed}"
        yield root
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _hand_in(root: Path, repo: Path, shape: str) -> None:
    submission = root / "submission"
    shutil.rmtree(submission, ignore_errors=True)
    submission.mkdir(parents=True)
    if shape == "repository":
        shutil.copytree(repo, submission, dirs_exist_ok=True)
    elif shape == "top folder":
        shutil.copytree(repo, submission / "ukf2d-student-main")
    else:  # Gradescope's plain upload: the file alone, at the top
        shutil.copy2(repo / STUDENT_FILE, submission / STUDENT_FILE.name)


def _run_autograder(root: Path) -> dict:
    env = {"PATH": "/usr/bin:/bin", "AUTOGRADER_ROOT": str(root), "HOME": "/root"}
    done = subprocess.run(
        [str(root / "run_autograder")], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    return json.loads((root / "results" / "results.json").read_text())


@pytest.mark.parametrize("shape", ["repository", "top folder", "single file"])
def test_bundle_grades_every_hand_in_shape(autograder: Path, shape: str) -> None:
    _hand_in(autograder, SOLUTION, shape)
    solution = _run_autograder(autograder)
    assert solution["score"] == pytest.approx(100.0), json.dumps(solution, indent=1)[:3000]
    assert "grader failed" not in json.dumps(solution).lower()
    _hand_in(autograder, STENCIL, shape)
    stencil = _run_autograder(autograder)
    assert stencil["score"] == 0.0
    assert "not found in the submission" not in json.dumps(stencil)
