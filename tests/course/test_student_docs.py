"""What a student reads, run as a student runs it: the template's README and the handout (which
the template carries as ``docs/handout.md``), in a student's repository made by
``pidrone classroom template``.

The student's repository is a clone of a template made once for this module; the student has
done the TODOs (the solution's filter is in place), so the commands that run the filter show a
filter that works. The fast tests reuse this project's virtual environment (first on ``PATH``,
as ``pidrone`` and ``python``) instead of installing the template's wheel into a new one; the
install lines are marked heavy in the documents, and the heavy test runs them: a new venv in
the student's ``~/pidrone-venv`` from the wheel in ``tools/``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRun, DocRunner

ROOT = classroom.REPO_ROOT
VENV_BIN = Path(sys.executable).parent
REPO_NAME = "project-ukf-yourGithubName"

# a guide's whole run, installs included: long on a loaded machine, and a hang still ends
pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A template as a TA makes it: ``pidrone classroom template`` from this checkout."""
    out = tmp_path_factory.mktemp("classroom") / "ukf2d-template"
    done = subprocess.run(
        [str(VENV_BIN / "pidrone"), "classroom", "template", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    yield out


def student_tree(
    base: Path, template: Path, env: dict[str, str], heavy: bool = False
) -> tuple[Path, DocRunner]:
    """The student's folder with their clone of the template in it, their filter done."""
    root = base / "student"
    root.mkdir()
    repo = root / REPO_NAME
    doc_commands.git(root, "clone", "--quiet", str(template), REPO_NAME)
    classroom.write_solution(base / "answers", ROOT)
    (repo / DEFAULT_STUDENT_FILE).write_text((base / "answers" / DEFAULT_STUDENT_FILE).read_text())
    home = base / "home"
    home.mkdir()
    runner = DocRunner(
        root,
        root,
        doc_commands.reader_env(home, VENV_BIN, env),
        placeholders={"IR_VARIANCE_ESTIMATE": "0.0005"},
        heavy=heavy,
    )
    return repo, runner


def check_run(run: DocRun) -> None:
    print(run.report())
    assert not run.failures, run.failure_report()


def test_the_template_carries_what_a_student_reads(template: Path) -> None:
    """The handout, the tuning guide, the 7-D page and the launch files are in the template, and
    the README's, the handout's and the 7-D page's links to files of the repository resolve
    there."""
    for name in ("docs/handout.md", "docs/tuning.md", "docs/ukf7d.md", "launch/sim.toml"):
        assert (template / name).is_file(), name
    readme = (template / "README.md").read_text()
    assert "course_docs/" not in readme and "course repository" not in readme
    assert "git+" not in (template / "docs" / "handout.md").read_text()
    for doc in (
        template / "README.md",
        *(template / "docs" / n for n in ("handout.md", "ukf7d.md")),
    ):
        for target in doc_commands.relative_links(doc.read_text()):
            assert (doc.parent / target).exists(), f"{doc.name}: {target}"
    tracked = doc_commands.git(template, "ls-files").split()
    assert {"docs/handout.md", "launch/sim.toml", "launch/drone.toml"} <= set(tracked)


# heavy (a minute: a fresh template with its own venv and wheel): make test-heavy runs it, in CI too
@pytest.mark.heavy
def test_the_template_readme_runs_in_a_students_repository(
    tmp_path: Path, env: dict[str, str], template: Path
) -> None:
    """Every line of the README: the filter live (``pidrone up``, then the launch file
    ``launch/sim.toml``), watched, on the dashboard, replayed; the IR variance from the
    simulator; the grader's checks; the commit."""
    repo, runner = student_tree(tmp_path, template, env)
    runner.cwd = str(repo)
    with doc_commands.fixed_ports():
        run = runner.run(repo / "README.md")
    check_run(run)
    assert len(run.ran) == 12, run.report()
    assert sorted(why for _, why in run.skipped) == sorted(
        [doc_commands.HEAVY_REASON] * 2
        + [doc_commands.SKIP_REASONS["on the drone"], doc_commands.SKIP_REASONS["on GitHub"]]
    )
    launch = next(r for r in run.ran if "--launch launch/sim.toml" in r.command)
    assert "ukf2d_student" in launch.output or "student" in launch.output
    for name in ("height_readings.png", "replay.png", "ir_data.txt", "ir_histogram.png"):
        assert (repo / name).is_file(), name
    assert len((repo / "ir_data.txt").read_text().split()) == 500
    assert (repo / "feedback" / "report.html").is_file()
    assert doc_commands.git(repo, "log", "--format=%s", "-1").strip() == "handin"


# heavy, as every guide's run from its reader's folder (make test parses every line of it)
@pytest.mark.heavy
def test_the_handout_runs_in_a_students_repository(
    tmp_path: Path, env: dict[str, str], template: Path
) -> None:
    """Every line of the handout a student runs on a desk, from the folder they cloned into: the
    IR variance from the simulator, the filter live and watched, a replay, the check-off, the
    checks, and the commit of the filter, the .tex and the two figures it includes."""
    repo, runner = student_tree(tmp_path, template, env)
    run = runner.run(repo / "docs" / "handout.md")
    check_run(run)
    assert len(run.ran) == 16, run.report()
    assert (repo / "checkoff" / "checkoff.json").is_file()
    assert [line.bare for line, _ in run.skipped if line.skip != doc_commands.HEAVY] == [
        f"git clone https://github.com/YOUR-COURSE/{REPO_NAME}.git",
        "pidrone echo sensor/range --field range -n 2000 > ir_data.txt",
        "pidrone up --student state_estimators/student_state_estimator_ukf_2d.py --primary ukf2d",
        "pidrone up --student state_estimators/student_state_estimator_ukf_2d.py --primary ukf2d",
        "git push",
    ]
    summary = json.loads((repo / "replay.json").read_text())
    assert summary["estimators"]["ukf2d_student"]["count"] > 100
    committed = doc_commands.git(repo, "show", "--name-only", "--format=", "HEAD").split()
    assert {"ir_histogram.png", "height_readings.png", str(DEFAULT_STUDENT_FILE)} <= set(committed)


@pytest.mark.heavy
def test_the_readme_installs_the_wheel_it_carries(
    tmp_path: Path, env: dict[str, str], template: Path
) -> None:
    """The README with its install lines: a new venv in ``~/pidrone-venv`` and the wheel from
    ``tools/``; every later ``pidrone`` is that venv's."""
    repo, runner = student_tree(tmp_path, template, env, heavy=True)
    runner.cwd = str(repo)
    with doc_commands.fixed_ports():
        run = runner.run(repo / "README.md")
    check_run(run)
    assert len(run.ran) == 14, run.report()
    assert runner.env["VIRTUAL_ENV"] == str(tmp_path / "home" / "pidrone-venv")
