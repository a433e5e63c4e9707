"""The TA guide (course_docs/ta_guide.md), run as a TA runs it: from a fresh clone of this
repository, in the order of the page, with the folders it makes beside the clone.

The tree is ``ta/pidrone-ukf`` (a ``git clone`` of this repository's HEAD, so commit before
running it), and what a TA has at hand besides: ``ta/student-repo``, a student's repository
(the stencil, not started), and that student's ``student_state_estimator_ukf_2d.py`` on its
own in the checkout. ``./pidrone`` runs this project's virtual environment's ``pidrone``
(first on ``PATH``), not a second ``.venv`` in the clone; the classroom commands act on the
checkout they are run from, so ``pidrone classroom template`` exports the clone.

The whole page runs in one heavy test (``make test-heavy``, which CI runs after ``make test``):
its desk lines and the blocks marked ``<!-- doc-run: heavy -->`` (the red-team corpus, the batch
grades, the history and the Gradescope bundle), with a roster of students, a folder of clones
and a student's history laid out for it. A fast test of the desk lines alone ran the same lines
again in every CI run; ``make test`` keeps the parse of its lines
(tests/integration/test_launcher.py).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
import zipfile
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import classroom
from tests.support import doc_commands
from tests.support.doc_commands import DocRun, DocRunner

ROOT = classroom.REPO_ROOT
GUIDE = ROOT / "course_docs" / "ta_guide.md"
VENV_BIN = Path(sys.executable).parent

# a guide's whole run, installs included: long on a loaded machine, and a hang still ends
pytestmark = [pytest.mark.zenoh, pytest.mark.slow, pytest.mark.timeout(600)]

# What the page leaves to machines other than this one, by line text.
CHECKOFF_ON_THE_DRONE = (
    "./pidrone checkoff --student ../ukf2d-ana --live --seconds 30 --drone ana-drone "
    "--out grades/checkoffs/ana --roster classroom_roster.csv --student-id ana"
)


def ta_tree(base: Path, env: dict[str, str]) -> tuple[Path, DocRunner]:
    root = base / "ta"
    checkout = doc_commands.course_checkout(ROOT, root / "pidrone-ukf")
    student = root / "student-repo"
    shutil.copytree(checkout / "stencil", student)
    doc_commands.committed_repo(student, "UKF 2D project template")
    shutil.copy2(
        checkout / "stencil" / DEFAULT_STUDENT_FILE, checkout / Path(DEFAULT_STUDENT_FILE).name
    )
    heavy_world(root, checkout)
    home = base / "home"
    home.mkdir()
    runner = DocRunner(
        root,
        checkout,
        doc_commands.reader_env(home, VENV_BIN, env),
        placeholders={"YOUR-ORG": "example-org"},
        heavy=True,
    )
    return checkout, runner


def heavy_world(root: Path, checkout: Path) -> None:
    """A classroom: two students' repositories (one done before the deadline, one not started),
    their roster, a folder of clones, and a student's history over two days."""
    solution = classroom.write_solution(root / "repos" / "ana", checkout)
    doc_commands.committed_repo(solution, "my UKF", "2026-12-17T12:00:00+00:00")
    stencil = root / "repos" / "ben"
    shutil.copytree(checkout / "stencil", stencil)
    doc_commands.committed_repo(stencil, "template", "2026-12-16T12:00:00+00:00")
    with (checkout / "classroom_roster.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["github_username", "roster_identifier", "student_repository_url"])
        writer.writerow(["ana-gh", "ana@example.edu", str(solution)])
        writer.writerow(["ben-gh", "ben@example.edu", str(stencil)])
    clones = root / "classroom-clones"
    clones.mkdir()
    for repo in (solution, stencil):
        doc_commands.git(clones, "clone", "--quiet", str(repo), repo.name)
    history = root / "ukf2d-ana"
    shutil.copytree(checkout / "stencil", history)
    doc_commands.committed_repo(history, "start", "2026-02-02T10:00:00+00:00")
    classroom.write_solution(root / "ana-done", checkout)
    shutil.copy2(root / "ana-done" / DEFAULT_STUDENT_FILE, history / DEFAULT_STUDENT_FILE)
    doc_commands.committed_repo(history, "the filter", "2026-02-03T10:00:00+00:00")


def check_run(run: DocRun) -> None:
    print(run.report())
    assert not run.failures, run.failure_report()


@pytest.mark.heavy
def test_the_whole_ta_guide_with_a_classroom(tmp_path: Path, env: dict[str, str]) -> None:
    """The whole page: every line that runs on a desk (:func:`check_desk_lines`) and the heavy
    blocks: the red-team corpus, a roster's batch with a deadline and its Gradescope CSV, a
    folder of clones, a student's history and the Gradescope bundle."""
    checkout, runner = ta_tree(tmp_path, env)
    run = runner.run(GUIDE)
    check_run(run)
    assert {line.bare for line, _ in run.skipped} == {
        "git push -u origin main",
        "git clone git@github.com:YOUR-ORG/ukf2d-ana.git ../ukf2d-ana",
        CHECKOFF_ON_THE_DRONE,
    }
    assert len(run.ran) == 18, [r.line.text for r in run.ran]
    check_desk_lines(tmp_path, checkout, run)
    gradebook = list(csv.DictReader((checkout / "grades" / "gradebook.csv").open()))
    assert {row["github_username"] for row in gradebook} >= {"ana-gh", "ben-gh"}
    gradescope = (checkout / "grades" / "gradescope.csv").read_text()
    assert "ana@example.edu" in gradescope
    assert (checkout / "grades" / "history" / "ana" / "history.csv").is_file()
    assert (checkout / "ukf2d-autograder.zip").is_file()
    assert (
        "--assignment ukf7d"
        in zipfile.ZipFile(checkout / "ukf7d-autograder.zip").read("run_autograder").decode()
    )


def check_desk_lines(tmp_path: Path, checkout: Path, run: DocRun) -> None:
    """What the lines that run on a desk made, in a fresh clone: the template (its wheel built
    from the clone), the remote, back with ``cd -``, the solution, the solution live beside the
    reference (Ctrl-C after its services run), the stencil regenerated, a student's repository
    and file graded, and the reference checked off."""
    template = tmp_path / "ta" / "ukf2d-template"
    assert (template / DEFAULT_STUDENT_FILE).is_file()
    assert len(list((template / "tools").glob("pidrone_ukf-*.whl"))) == 1
    for name in ("docs/handout.md", "docs/tuning.md", "launch/sim.toml"):
        assert (template / name).is_file(), name
    remote = doc_commands.git(template, "remote", "get-url", "origin").strip()
    assert remote == "git@github.com:example-org/ukf2d-template.git"
    assert (
        "BEGIN SOLUTION" in (tmp_path / "ta" / "ukf2d-solution" / DEFAULT_STUDENT_FILE).read_text()
    )
    up = next(r for r in run.ran if "pidrone up" in r.command)
    assert up.cwd == str(checkout), "cd - went back to the checkout"
    assert "ukf2d_student running on drone" in up.output or "student running" in up.output, (
        up.output[-2000:]
    )
    results = json.loads((checkout / "results.json").read_text())
    assert results["score"] == 0 and len(results["tests"]) >= 5
    assert (checkout / "feedback" / "report.html").is_file()
    assert "7D UKF" in (checkout / "feedback-7d" / "report.md").read_text(), "the 7-D stencil"
    checked_off = checkout / "grades" / "checkoffs" / "reference" / "checkoff.json"
    assert json.loads(checked_off.read_text())["passed"] is True
    assert doc_commands.git(checkout, "status", "--porcelain", "--", "stencil") == ""
