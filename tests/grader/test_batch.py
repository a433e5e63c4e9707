"""``pidrone grade batch`` over a small classroom of real git repositories: the reference, the
bare stencil, two wrong variants (one committed after the deadline, graded under the late
policy ``latest``), one that hangs in start_loop, and an empty folder; then --resume, a roster
with a file:// URL and repositories that cannot be reached, and the command line. The other
late policies are tested in test_deadlines.py.

The classroom is graded once (module fixture) with short scenario limits, so the hanging
submission costs seconds instead of the production limits' minute.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from rich.console import Console

from pidrone.grader import grade
from pidrone.grader.classroom import batch
from pidrone.grader.classroom.gitfetch import run_git
from pidrone.grader.classroom.gradebook import (
    BASE_COLUMNS,
    CHECKOFF_COLUMNS,
    DEADLINE_COLUMNS,
    IDENTITY_COLUMNS,
    Row,
)
from pidrone.grader.classroom.handin import BatchConfig
from pidrone.grader.classroom.roster import (
    CLASSROOM_COLUMNS,
    entries_from_repos_dir,
    entries_from_roster,
    local_folders,
)
from pidrone.grader.classroom.summary import summarize
from pidrone.grader.options import GradeOptions
from pidrone.grader.sandbox import parts
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import classroom, cli
from tests.support.git_repos import git as student_git

from .corpus import SOLUTION, WRONG

DEADLINE = "2026-03-01T23:59:00+00:00"
ON_TIME = "2026-02-27T12:00:00+00:00"
AFTER = "2026-03-02T10:30:00+00:00"
# The reference replays a scenario in about a second (several on a loaded machine); a filter
# that hangs in its loop costs one scenario's limit: the scenarios after it are not tried.
QUICK_SCENARIOS = SandboxLimits(wall_s=6.0, cpu_s=5.0)
# The module's first test waits for the whole batch (half a minute here, more when loaded).
pytestmark = pytest.mark.timeout(400)
# A hang that sleeps: it meets the wall limit as a spinning one meets the CPU limit (the
# sandbox's tests try both), without taking a core from the rest of the suite meanwhile.
HANG = "        import time\n        time.sleep(3600)\n"
LOOP = "        while self.node.ok():\n            rate.sleep()\n"


def git(*args: str, cwd: Path, date: str = ON_TIME) -> str:
    return student_git(*args, cwd=cwd, date=date)


def commit_all(repo: Path, date: str = ON_TIME) -> str:
    """Make ``repo`` a git repository with one commit dated ``date``; its hash."""
    git("init", "--quiet", "--initial-branch=main", cwd=repo)
    git("add", "--all", cwd=repo)
    git("commit", "--quiet", "-m", "submission", cwd=repo, date=date)
    return git("rev-parse", "HEAD", cwd=repo)


@dataclass
class Classroom:
    repos: Path
    out: Path
    rows: dict[str, Row]
    commits: dict[str, str]
    hides: list[tuple[Path, ...]]
    log: str
    seconds: float


@pytest.fixture(scope="module")
def graded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Classroom]:
    root = tmp_path_factory.mktemp("classroom")
    repos, out = root / "repos", root / "out"
    repos.mkdir()
    classroom.write_solution(repos / "alice")
    classroom.write_template(repos / "bob", init_git=False)
    by_name = {v.name: v for v in WRONG}
    by_name["sign-of-u"].write(repos)
    by_name["h-returns-state"].write(repos)
    hang = repos / "eve" / DEFAULT_STUDENT_FILE
    hang.parent.mkdir(parents=True)
    text = SOLUTION.read_text()
    assert text.count(LOOP) == 1
    hang.write_text(text.replace(LOOP, HANG))
    (repos / "frank").mkdir()  # an empty folder, not a repository
    commits = {name: commit_all(repos / name) for name in ("alice", "bob", "sign-of-u", "eve")}
    commits["h-returns-state"] = commit_all(repos / "h-returns-state", AFTER)

    hides: list[tuple[Path, ...]] = []
    real_run_task = parts.run_task

    def recording_run_task(*args: object, **kwargs: object) -> object:
        hides.append(tuple(kwargs.get("hide", ())))  # type: ignore[arg-type]
        return real_run_task(*args, **kwargs)  # type: ignore[arg-type]

    log = io.StringIO()
    entries = entries_from_repos_dir(repos)
    config = BatchConfig(
        out=out,
        jobs=2,
        deadline=batch.parse_deadline(DEADLINE),
        late_policy=batch.parse_late_policy("latest"),
        hide=local_folders(entries),
        grade_fn=lambda folder, hide: grade.grade_submission(
            folder, GradeOptions(hide=hide, scenario_limits=QUICK_SCENARIOS)
        ),
    )
    started = time.monotonic()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(parts, "run_task", recording_run_task)
        rows = batch.run_batch(entries, config, Console(file=log, width=120))
    seconds = time.monotonic() - started
    yield Classroom(
        repos, out, {r.student: r for r in rows}, commits, hides, log.getvalue(), seconds
    )


def read_gradebook(path: Path) -> tuple[list[str], dict[str, dict[str, str]]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = {row["student"]: row for row in reader}
        return list(reader.fieldnames or ()), rows


def test_every_repo_is_graded_and_the_batch_finishes(graded: Classroom) -> None:
    rows = graded.rows
    assert set(rows) == {"alice", "bob", "sign-of-u", "h-returns-state", "eve", "frank"}
    assert {r.status for r in rows.values()} == {"graded"}
    assert rows["alice"].score == rows["alice"].max_score == 100
    assert rows["bob"].score == 0
    assert rows["sign-of-u"].checks["Transition function"][0] < 20
    assert rows["h-returns-state"].checks["Measurement function"][0] < 10
    hung = rows["eve"].checks
    assert hung["Whole filter on scenarios"][0] == 0, "a filter that never returns cannot fly"
    assert hung["Transition function"][0] == 20, "the hang costs only the checks it breaks"
    assert rows["frank"].score == 0 and "not a git repository" in rows["frank"].detail
    assert all(r.seconds > 0 for r in rows.values() if r.student != "frank")
    print(f"batch of 6 on 2 jobs: {graded.seconds:.1f} s")


def test_commits_are_recorded_and_late_is_marked(graded: Classroom) -> None:
    rows = graded.rows
    for name, commit in graded.commits.items():
        assert rows[name].commit == commit
    assert rows["alice"].commit_time == ON_TIME
    assert rows["h-returns-state"].late == "yes"
    late = rows["h-returns-state"]
    assert late.latest_commit == late.commit, "the policy latest grades the last commit"
    assert late.days_late == 1 and late.late_policy == "latest"
    assert late.final_score == late.score, "latest takes no points"
    assert {rows[n].late for n in ("alice", "bob", "sign-of-u", "eve")} == {"no"}
    assert {rows[n].days_late for n in ("alice", "bob", "sign-of-u", "eve")} == {0}
    assert rows["frank"].late == "" and rows["frank"].commit == ""
    late_report = graded.out / "students" / "h-returns-state" / "report.md"
    assert "after the deadline" in late_report.read_text()
    assert "after the deadline" not in (graded.out / "students/alice/report.md").read_text()
    assert graded.commits["alice"][:12] in (graded.out / "students/alice/report.md").read_text()


def test_gradebook_reports_and_summary(graded: Classroom) -> None:
    columns, book = read_gradebook(graded.out / "gradebook.csv")
    checks = [name for name, _ in grade.CHECK_MAX] + ["Written solutions (not scored)"]
    assert columns == [
        *BASE_COLUMNS,
        *checks,
        "seconds",
        "detail",
        *IDENTITY_COLUMNS,
        *DEADLINE_COLUMNS,
        *CHECKOFF_COLUMNS,
    ]
    assert book["alice"]["checkoff"] == ""  # no check-offs beside this classroom
    assert book["alice"]["score"] == "100" and book["alice"]["status"] == "graded"
    assert book["h-returns-state"]["late"] == "yes"
    assert book["eve"]["Whole filter on scenarios"] == "0"
    for name in book:
        folder = graded.out / "students" / name
        assert {"results.json", "report.html", "report.md", "row.json"} <= {
            p.name for p in folder.iterdir()
        }
    assert list((graded.out / "students" / "alice").glob("*.png")), "the reference's figure"
    assert (graded.out / "histogram.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (graded.out / "summary.html").read_text()
    assert "data:image/png;base64," in page and "students/alice/report.html" in page
    summary = (graded.out / "summary.md").read_text()
    assert "| graded | 6 |" in summary and "| late | 1 |" in summary
    assert "| unreachable | 0 |" in summary and "histogram.png" in summary
    failed = summarize(list(graded.rows.values())).failed
    counts = [n for _, n in failed]
    assert counts == sorted(counts, reverse=True), "most failed first"
    assert dict(failed)["Whole filter on scenarios"] >= 3  # bob, eve, frank at least


def test_every_sandbox_run_hides_everybodys_repositories(graded: Classroom) -> None:
    assert len(graded.hides) >= 6  # a sandboxed run (at least) for each of the six students
    for hide in graded.hides:
        assert graded.repos.resolve() in hide and graded.out.resolve() in hide


def test_plain_progress_lines(graded: Classroom) -> None:
    assert "[6/6]" in graded.log and "alice: 100 / 100" in graded.log
    assert "h-returns-state:" in graded.log and ", late" in graded.log


def test_resume_skips_the_graded_students(graded: Classroom, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(graded.out, out)
    (out / "students" / "frank" / "results.json").unlink()
    before = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("students/*/results.json")}
    argv = ["grade", "batch", str(graded.repos), "--out", str(out), "--resume", "--jobs", "2"]
    assert cli.main([*argv, "--deadline", DEADLINE, "--late-policy", "latest"]) == 0
    after = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("students/*/results.json")}
    assert set(after) == set(graded.rows)
    assert {name: after[name] for name in before} == before, "graded students were skipped"
    _, book = read_gradebook(out / "gradebook.csv")
    assert len(book) == 6 and book["alice"]["score"] == "100"
    assert book["alice"]["commit"] == graded.commits["alice"]
    assert book["h-returns-state"]["late"] == "yes"


def test_roster_with_file_urls_and_unreachable_repos(graded: Classroom, tmp_path: Path) -> None:
    roster = tmp_path / "classroom_roster.csv"
    with roster.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CLASSROOM_COLUMNS)
        assignment = ["ukf2d", "https://classroom.github.com/a/x", ""]
        alice = (graded.repos / "alice").resolve().as_uri()
        writer.writerow(
            [*assignment, "alice", "alice@uni.edu", "ukf2d-alice", alice, "", "", "100"]
        )
        ghost = (tmp_path / "no-such-repo.git").as_uri()
        writer.writerow([*assignment, "ghost", "g1", "ukf2d-ghost", ghost, "", "", "100"])
        writer.writerow([*assignment, "nobody", "n1", "", "", "", "", "100"])
    out = tmp_path / "out"
    gradescope = tmp_path / "gradescope.csv"
    command = ["grade", "batch", "--roster", str(roster), "--out", str(out)]
    assert cli.main([*command, "--gradescope-csv", str(gradescope)]) == 0
    _, book = read_gradebook(out / "gradebook.csv")
    assert book["alice"]["status"] == "graded" and book["alice"]["score"] == "100"
    assert book["alice"]["github_username"] == "alice"
    assert book["alice"]["roster_identifier"] == "alice@uni.edu"
    assert book["ghost"]["roster_identifier"] == "g1"
    with gradescope.open(newline="") as f:
        imported = list(csv.DictReader(f))
    # only graded students: an import never overwrites a score with nothing
    assert imported == [
        {"Name": "alice", "Email": "alice@uni.edu", "SID": "", "Score": "100", "Late": ""}
    ]
    assert book["alice"]["commit"] == graded.commits["alice"]
    assert (out / "repos" / "alice" / DEFAULT_STUDENT_FILE).is_file()
    assert book["ghost"]["status"] == "unreachable"
    assert "no-such-repo" in book["ghost"]["detail"], "git's own message is kept"
    assert book["nobody"]["status"] == "unreachable" and book["nobody"]["score"] == ""
    assert not (out / "students" / "ghost" / "results.json").exists(), "retried on --resume"
    assert "| unreachable | 2 |" in (out / "summary.md").read_text()


def test_minimal_roster_with_urls_and_local_paths(graded: Classroom, tmp_path: Path) -> None:
    roster = tmp_path / "roster.csv"
    alice = graded.repos / "alice"
    roster.write_text(
        "student,repo\n"
        f"Alice Smith,{alice.resolve().as_uri()}\n"
        f"alice smith,{os.path.relpath(alice, tmp_path)}\n"
        f"frank,{graded.repos / 'frank'}\n"
        "gone,does/not/exist\n"
        "scp,git@github.com:course/ukf2d-scp.git\n"
    )
    entries = {e.student: e for e in entries_from_roster(roster)}
    assert set(entries) == {"Alice_Smith", "alice_smith-2", "frank", "gone", "scp"}
    assert entries["Alice_Smith"].clone.startswith("file://")
    assert Path(entries["alice_smith-2"].clone) == alice.resolve()
    assert entries["frank"].folder == (graded.repos / "frank").resolve()
    assert "does not exist" in entries["gone"].missing
    assert entries["scp"].clone == "git@github.com:course/ukf2d-scp.git"
    assert local_folders(entries.values()) == (graded.repos.resolve(),)


def test_bad_rosters_and_arguments_are_usage_errors(tmp_path: Path) -> None:
    roster = tmp_path / "roster.csv"
    roster.write_text("name,url\nalice,x\n")
    out = str(tmp_path / "out")
    assert cli.main(["grade", "batch", "--roster", str(roster), "--out", out]) == 2
    assert cli.main(["grade", "batch", "--out", out]) == 2
    assert cli.main(["grade", "batch", str(tmp_path), "--roster", str(roster), "--out", out]) == 2
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["grade", "batch", str(tmp_path), "--out", out, "--deadline", "friday"])
    assert exit_info.value.code == 2


def test_git_is_killed_at_its_timeout() -> None:
    started = time.monotonic()
    code, message = run_git(["-c", "alias.stall=!sleep 30", "stall"], timeout=1.0)
    assert code != 0 and "longer than 1 s" in message
    assert time.monotonic() - started < 10


def test_the_grade_command_keeps_working_and_teaches_its_new_words(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for words in (["grade", "batch"], ["grade", "gradescope-bundle"], ["grade"]):
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*words, "--help"])
        assert exit_info.value.code == 0
        text = capsys.readouterr().out
        assert f"usage: pidrone {' '.join(words)}" in text
    assert "grade batch" in text and "gradescope-bundle" in text  # pidrone grade --help
    results = tmp_path / "results.json"
    assert cli.main(["grade", str(tmp_path), "--results", str(results)]) == 0
    assert results.is_file()
    with contextlib.suppress(SystemExit):
        cli.main(["--help"])
    assert "grade batch" in capsys.readouterr().out
