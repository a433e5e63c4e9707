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
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from pidrone.grader.assignments.ukf7d import SCENARIOS_7D
from pidrone.grader.classroom import gradescope as bundle
from pidrone.grader.scenarios import SCENARIOS
from pidrone.services.student import DEFAULT_STUDENT_FILE

from .test_bundle import unpack_like_gradescope

ROOT = Path(__file__).resolve().parents[2]
SOLUTION = ROOT / "solutions"
STENCIL = ROOT / "stencil"
SETUP_TIMEOUT_S = 900

pytestmark = [
    pytest.mark.slow,
    pytest.mark.heavy,
    pytest.mark.timeout(SETUP_TIMEOUT_S + 300),
    pytest.mark.skipif(os.geteuid() != 0, reason="setup.sh runs as root, as on Gradescope"),
    pytest.mark.skipif(shutil.which("bwrap") is None, reason="bubblewrap is not installed"),
]


@pytest.fixture(scope="module")
def autograder(tmp_path_factory: pytest.TempPathFactory, course_wheel: Path) -> Iterator[Path]:
    """An /autograder tree set up by the bundle's setup.sh; removed afterwards."""
    archive = tmp_path_factory.mktemp("bundle") / "autograder.zip"
    bundle.build_bundle(archive, ROOT, wheel=course_wheel)
    # Outside /tmp and the home folder, as /autograder is: the sandbox covers those.
    root = Path("/var/lib/pidrone-tests") / f"autograder-{uuid.uuid4().hex[:8]}"
    unpack_like_gradescope(archive, root)
    source = root / "source"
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
        shutil.copy2(repo / DEFAULT_STUDENT_FILE, submission / DEFAULT_STUDENT_FILE.name)


def _run_autograder(root: Path, home: Path = Path("/root")) -> dict:
    env = {"PATH": "/usr/bin:/bin", "AUTOGRADER_ROOT": str(root), "HOME": str(home)}
    done = subprocess.run(
        [str(root / "run_autograder")], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    return json.loads((root / "results" / "results.json").read_text())


def test_setup_prepares_the_cache_that_every_grade_reads(autograder: Path, tmp_path: Path) -> None:
    """setup.sh runs `pidrone grade prepare` into /autograder/cache; run_autograder grades with
    it: the files stay as they were and no other cache is made (in a fresh HOME)."""
    cached = {p.name: p.stat().st_mtime_ns for p in (autograder / "cache").glob("*.json")}
    # the 2-D flights and the 7-D ones (a bundle of either part is prepared for both)
    assert len(cached) == len(SCENARIOS) + len(SCENARIOS_7D), sorted(cached)
    _hand_in(autograder, SOLUTION, "repository")
    home = tmp_path / "home"
    home.mkdir()
    assert _run_autograder(autograder, home)["score"] == pytest.approx(100.0)
    after = {p.name: p.stat().st_mtime_ns for p in (autograder / "cache").glob("*.json")}
    assert after == cached
    assert not (home / ".cache" / "pidrone").exists()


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


# -- the student template's own workflow, from the wheel it carries --------------------------
@pytest.fixture(scope="module")
def template_venv(tmp_path_factory: pytest.TempPathFactory, course_wheel: Path) -> Iterator[Path]:
    """A template made as a TA makes it, and a fresh virtualenv for its workflow's steps."""
    from pidrone.services.tools import classroom

    root = Path("/var/lib/pidrone-tests") / f"template-{uuid.uuid4().hex[:8]}"
    try:
        template = classroom.write_template(root / "ukf2d-template", wheel=course_wheel)
        subprocess.run(
            [str(Path(sys.base_prefix) / "bin" / "python3"), "-m", "venv", str(root / "venv")],
            check=True,
            timeout=120,
        )
        yield template
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _workflow_steps(template: Path) -> list[str]:
    """The workflow's shell steps that a job runs as the runner's user (the apt-get and sysctl
    lines need root on the runner and are the machine's, not the template's)."""
    workflow = yaml.safe_load((template / ".github/workflows/classroom.yml").read_text())
    commands = []
    for step in workflow["jobs"]["check"]["steps"]:
        for line in step.get("run", "").splitlines():
            line = line.strip()
            if line and not line.startswith(("sudo ", "if ", "fi", "then")):
                commands.append(line)
    return commands


def test_the_template_installs_and_grades_itself_from_its_own_files(template_venv: Path) -> None:
    venv_bin = template_venv.parent / "venv" / "bin"
    env = {
        "PATH": f"{venv_bin}:/usr/bin:/bin",
        "HOME": "/root",
        "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    }
    steps = _workflow_steps(template_venv)
    assert steps[0] == "python -m pip install tools/pidrone_ukf-*.whl", steps
    for command in steps:
        done = subprocess.run(
            command,
            shell=True,
            cwd=template_venv,
            env=env,
            capture_output=True,
            text=True,
            timeout=SETUP_TIMEOUT_S,
        )
        assert done.returncode == 0, (command, (done.stdout + done.stderr)[-2000:])
    installed = subprocess.run(
        [str(venv_bin / "python"), "-c", "import pidrone.grader as g; print(g.__file__)"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "site-packages" in installed, "graded with the wheel, not this checkout"
    results = json.loads((template_venv / "results.json").read_text())
    assert results["score"] == 0  # the bare stencil
    assert (template_venv / "feedback" / "report.html").is_file()
    # the same tools grade a correct filter 100
    shutil.copy2(SOLUTION / DEFAULT_STUDENT_FILE, template_venv / DEFAULT_STUDENT_FILE)
    done = subprocess.run(
        ["pidrone", "grade", ".", "--results", "solution.json"],
        cwd=template_venv,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((template_venv / "solution.json").read_text())["score"] == 100
