"""``pidrone grade gradescope-bundle``: the zip's members and modes, the wheel inside it, and
``run_autograder`` on a fake ``/autograder`` tree (``AUTOGRADER_ROOT``) with this virtualenv's
``pidrone`` on PATH. ``setup.sh`` needs Gradescope's image (apt, root, PyPI): here only its
syntax is checked."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from pidrone.grader.classroom import gradescope as bundle
from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D
from pidrone.services.tools import classroom, cli

VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def autograder_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bundle") / "autograder.zip"
    assert cli.main(["grade", "gradescope-bundle", str(out)]) == 0
    return out


def unpack_like_gradescope(archive: Path, root: Path) -> Path:
    """/autograder/source holds the zip (modes kept, as unzip keeps them); run_autograder is
    copied to /autograder/run_autograder."""
    source = root / "source"
    with zipfile.ZipFile(archive) as z:
        for info in z.infolist():
            target = source / info.filename
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(info))
            target.chmod((info.external_attr >> 16) & 0o777)
    (root / "results").mkdir(parents=True)
    shutil.copy2(source / "run_autograder", root / "run_autograder")
    return root / "run_autograder"


def run_autograder(script: Path, root: Path, path: str) -> dict:
    env = {**os.environ, "AUTOGRADER_ROOT": str(root), "PATH": path}
    done = subprocess.run(
        [str(script)], env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr
    return json.loads((root / "results" / "results.json").read_text())


def test_members_and_modes(autograder_zip: Path) -> None:
    with zipfile.ZipFile(autograder_zip) as z:
        modes = {i.filename: stat.S_IMODE(i.external_attr >> 16) for i in z.infolist()}
        wheels = [n for n in modes if n.startswith("wheels/")]
        assert len(wheels) == 1 and wheels[0].endswith("-py3-none-any.whl")
        assert modes == {"setup.sh": 0o755, "run_autograder": 0o755, wheels[0]: 0o644}
        for script in ("setup.sh", "run_autograder"):
            text = z.read(script).decode()
            assert text.startswith("#!/usr/bin/env bash\n")
            run = bundle.RUN_AUTOGRADER.replace("@ASSIGNMENT@", "ukf2d")  # the default part
            assert text == {"setup.sh": bundle.SETUP_SH, "run_autograder": run}[script]
            checked = subprocess.run(
                ["bash", "-n"], input=text, capture_output=True, text=True, timeout=30
            )
            assert checked.returncode == 0, checked.stderr
        with zipfile.ZipFile(z.open(wheels[0])) as wheel:
            names = wheel.namelist()
    assert "pidrone/grader/grade.py" in names and "pidrone/grader/classroom/batch.py" in names
    assert "pidrone/grader/reports/templates/report.html.j2" in names
    assert any(n.endswith("entry_points.txt") for n in names)
    assert not [n for n in names if "solution" in n.lower()], "no answers in the autograder"
    assert not [n for n in names if "redteam" in n], "the red team runs from a checkout only"


def test_run_autograder_grades_the_reference(autograder_zip: Path, tmp_path: Path) -> None:
    root = tmp_path / "autograder"
    script = unpack_like_gradescope(autograder_zip, root)
    classroom.write_solution(root / "submission")
    # both parts handed in: the 7-D filter and its .tex beside the 2-D ones change no grade
    assert (root / "submission" / STUDENT_FILE_7D).is_file()
    assert (root / "submission" / "ukf7d_written_solutions.tex").is_file()
    results = run_autograder(script, root, f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    assert results["score"] == 100
    # the five scored checks and the written part, reported at no points
    assert len(results["tests"]) == 6 and all(t["status"] == "passed" for t in results["tests"])


def test_a_zip_with_its_top_folder_is_graded(
    autograder_zip: Path, tmp_path: Path, course_wheel: Path
) -> None:
    root = tmp_path / "autograder"
    script = unpack_like_gradescope(autograder_zip, root)
    classroom.write_template(
        root / "submission" / "ukf2d-alice", init_git=False, wheel=course_wheel
    )
    assert (root / "submission" / "ukf2d-alice" / STUDENT_FILE_7D).is_file(), "both stencils"
    results = run_autograder(script, root, f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    assert results["score"] == 0 and len(results["tests"]) == 6
    assert "not found" not in results.get("output", ""), "the stencil's file was found"


def test_without_pidrone_results_still_say_what_happened(
    autograder_zip: Path, tmp_path: Path
) -> None:
    root = tmp_path / "autograder"
    script = unpack_like_gradescope(autograder_zip, root)
    (root / "submission" / DEFAULT_STUDENT_FILE).parent.mkdir(parents=True)
    path = "/usr/bin:/bin"
    if shutil.which("pidrone", path=path):
        pytest.skip("a pidrone is installed system-wide")
    results = run_autograder(script, root, path)
    assert results["score"] == 0 and "could not grade" in results["output"]


def test_the_7d_parts_bundle_grades_the_7d_filter(tmp_path: Path, course_wheel: Path) -> None:
    """One Gradescope assignment a part: the 7-D zip grades the 7-D filter of a repository that
    holds both, its total the 7-D part's alone."""
    archive = tmp_path / "autograder-7d.zip"
    bundle.build_bundle(archive, wheel=course_wheel, assignment="ukf7d")
    root = tmp_path / "autograder"
    script = unpack_like_gradescope(archive, root)
    assert "--assignment ukf7d" in script.read_text()
    classroom.write_solution(root / "submission")
    results = run_autograder(script, root, f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    assert results["score"] == 100, results
    assert sum(t["max_score"] for t in results["tests"]) == 100
    assert any("Transition function" in t["name"] for t in results["tests"])
