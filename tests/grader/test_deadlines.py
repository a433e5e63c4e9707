"""Deadlines in ``pidrone grade batch``: which commit each late policy grades, the score it
gives, what the gradebook, gradescope.csv and the student's report say, --resume under a
policy, and the refusal of students Gradescope cannot match.

Every repository's two versions are the bare stencil (scores 0, and is graded in a couple of
seconds: it raises at once) and the reference solution (100), so which commit was graded shows
in the score. Three small batches grade four commits in all; the rest needs no grading.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import io
import json
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from pidrone.grader.classroom import batch, deadlines, handin
from pidrone.grader.classroom.batch import LatePolicy
from pidrone.grader.classroom.gitfetch import last_commit_before
from pidrone.grader.classroom.gradebook import (
    GRADESCOPE_COLUMNS,
    NO_COMMIT_BEFORE_DEADLINE,
    Row,
    unmatchable,
    write_gradescope_csv,
)
from pidrone.grader.classroom.handin import BatchConfig
from pidrone.grader.classroom.roster import CLASSROOM_COLUMNS, entries_from_roster
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import cli
from pidrone.services.tools.classroom import REPO_ROOT
from tests.support.git_repos import git as student_git

from .corpus import SOLUTION

STENCIL = REPO_ROOT / "stencil" / DEFAULT_STUDENT_FILE
DEADLINE = "2026-03-01T23:59:00+00:00"
ON_TIME = "2026-02-27T12:00:00+00:00"
# A day and a half after the deadline: two started days.
LATE = "2026-03-03T11:59:00+00:00"
pytestmark = pytest.mark.timeout(400)


def git(*args: str, cwd: Path, date: str = ON_TIME) -> str:
    return student_git(*args, cwd=cwd, date=date)


def make_repo(repo: Path, versions: list[tuple[Path, str]]) -> list[str]:
    """A repository whose student file is each (source file, committer date) in turn, one
    commit each; the commits' hashes."""
    repo.mkdir(parents=True)
    git("init", "--quiet", "--initial-branch=main", cwd=repo)
    shas = []
    for source, date in versions:
        target = repo / DEFAULT_STUDENT_FILE
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(source.read_text())
        git("add", "--all", cwd=repo)
        git("commit", "--quiet", "--allow-empty", "-m", f"work of {date}", cwd=repo, date=date)
        shas.append(git("rev-parse", "HEAD", cwd=repo))
    return shas


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or ()), rows


def write_roster(path: Path, rows: list[tuple[str, str, Path]]) -> Path:
    """GitHub Classroom's export: (github_username, roster_identifier, repository) rows, the
    repositories as file:// URLs (cloned as URLs are: with --depth unless history is needed)."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CLASSROOM_COLUMNS)
        for who, identifier, repo in rows:
            url = repo.resolve().as_uri()
            writer.writerow(["ukf2d", "", "", who, identifier, f"ukf2d-{who}", url, "", "", "100"])
    return path


@dataclass
class Run:
    code: int
    out: Path
    book: dict[str, dict[str, str]]
    gradescope: list[dict[str, str]]
    stderr: str


def run_cli(argv: list[str], out: Path, capsys: pytest.CaptureFixture[str]) -> Run:
    capsys.readouterr()
    code = cli.main(["grade", "batch", *argv, "--out", str(out)])
    stderr = capsys.readouterr().err
    _, rows = read_csv(out / "gradebook.csv")
    gradescope = out / "gradescope.csv"
    imported = read_csv(gradescope)[1] if gradescope.exists() else []
    return Run(code, out, {r["student"]: r for r in rows}, imported, stderr)


@dataclass
class Classroom:
    root: Path
    carol: list[str]  # stencil on time, the solution two started days late
    dave: list[str]  # the solution, late only (no roster identifier)
    erin: list[str]  # the solution, late only (a student number as identifier)
    frank: list[str]  # the solution on time, the stencil late


@pytest.fixture(scope="module")
def classroom(tmp_path_factory: pytest.TempPathFactory) -> Classroom:
    root = tmp_path_factory.mktemp("deadlines")
    return Classroom(
        root,
        carol=make_repo(root / "repos" / "carol", [(STENCIL, ON_TIME), (SOLUTION, LATE)]),
        dave=make_repo(root / "repos" / "dave", [(SOLUTION, LATE)]),
        erin=make_repo(root / "repos" / "erin", [(SOLUTION, LATE)]),
        frank=make_repo(root / "repos" / "frank", [(SOLUTION, ON_TIME), (STENCIL, LATE)]),
    )


@pytest.fixture(scope="module")
def last_before(classroom: Classroom) -> Iterator[tuple[Run, str]]:
    """The default policy over carol, dave and erin, with a gradescope.csv (captured by hand:
    capsys is a function fixture)."""
    repos = classroom.root / "repos"
    roster = write_roster(
        classroom.root / "roster.csv",
        [
            ("carol", "carol@uni.edu", repos / "carol"),
            ("dave", "", repos / "dave"),
            ("erin", "s1234", repos / "erin"),
        ],
    )
    out = classroom.root / "last-before"
    with pytest.MonkeyPatch.context() as patch:
        err = io.StringIO()
        patch.setattr(sys, "stderr", err)
        code = cli.main(
            [
                "grade",
                "batch",
                "--roster",
                str(roster),
                "--deadline",
                DEADLINE,
                "--gradescope-csv",
                str(out / "gradescope.csv"),
                "--out",
                str(out),
            ]
        )
    _, rows = read_csv(out / "gradebook.csv")
    run = Run(code, out, {r["student"]: r for r in rows}, read_csv(out / "gradescope.csv")[1], "")
    yield run, err.getvalue()


# -- the default policy: the last commit before the deadline -------------------------------
def test_last_before_grades_the_earlier_commit(
    classroom: Classroom, last_before: tuple[Run, str]
) -> None:
    run, _ = last_before
    carol = run.book["carol"]
    assert carol["status"] == "graded"
    assert carol["commit"] == classroom.carol[0], "the commit before the deadline"
    assert carol["commit_time"] == ON_TIME
    assert carol["latest_commit"] == classroom.carol[1] and carol["latest_commit_time"] == LATE
    assert carol["late"] == "yes" and carol["days_late"] == "2"
    assert carol["late_policy"] == "last-before"
    assert carol["score"] == "0" and carol["final_score"] == "0", "the stencil was graded"
    clone = run.out / "repos" / "carol" / DEFAULT_STUDENT_FILE
    assert clone.read_text() == STENCIL.read_text(), "the clone is at the graded commit"
    report = (run.out / "students" / "carol" / "report.md").read_text()
    assert f"Graded commit {classroom.carol[0][:12]}" in report
    assert "your last commit before the deadline" in report
    assert f"your later commit {classroom.carol[1][:12]}" in report
    assert "was not graded" in report


def test_a_repository_with_no_commit_before_the_deadline_scores_0(
    classroom: Classroom, last_before: tuple[Run, str]
) -> None:
    run, _ = last_before
    for name, shas in (("dave", classroom.dave), ("erin", classroom.erin)):
        row = run.book[name]
        assert row["status"] == NO_COMMIT_BEFORE_DEADLINE
        assert row["score"] == "0" and row["final_score"] == "0" and row["max_score"] == "100"
        assert row["commit"] == "" and row["latest_commit"] == shas[0]
        assert row["late"] == "yes"
        assert "No commit at or before the deadline" in row["detail"]
        folder = run.out / "students" / name
        assert "No commit at or before the deadline" in (folder / "report.md").read_text()
        assert json.loads((folder / "results.json").read_text())["score"] == 0
    summary = (run.out / "summary.md").read_text()
    assert "| no commit before the deadline | 2 |" in summary and "| graded | 1 |" in summary
    assert "Late policy: last-before" in summary


def test_gradescope_csv_carries_the_policys_score_and_late(
    last_before: tuple[Run, str],
) -> None:
    run, _ = last_before
    columns, _ = read_csv(run.out / "gradescope.csv")
    assert columns == list(GRADESCOPE_COLUMNS) == ["Name", "Email", "SID", "Score", "Late"]
    assert run.gradescope == [
        {"Name": "carol", "Email": "carol@uni.edu", "SID": "", "Score": "0", "Late": "yes"},
        {"Name": "erin", "Email": "", "SID": "s1234", "Score": "0", "Late": "yes"},
    ]


def test_a_student_gradescope_cannot_match_is_refused_with_a_list(
    last_before: tuple[Run, str],
) -> None:
    run, stderr = last_before
    assert run.code == 1, "the batch ran, but gradescope.csv lacks a student"
    assert "dave" not in {r["Name"] for r in run.gradescope}
    assert "1 student(s) left out of" in stderr and "roster_identifier" in stderr
    listed = stderr[stderr.index("left out of") :]  # after the progress lines
    assert "dave (github dave): 0" in listed
    assert "carol" not in listed and "erin" not in listed
    assert run.book["dave"]["status"] == NO_COMMIT_BEFORE_DEADLINE, "the gradebook has them all"


def test_a_corrected_roster_and_resume_complete_gradescope_csv(
    classroom: Classroom,
    last_before: tuple[Run, str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    run, _ = last_before
    out = tmp_path / "out"
    shutil.copytree(run.out, out)
    before = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("students/*/results.json")}
    assert set(before) == {"carol", "dave", "erin"}, "a no-commit row is done, too"
    repos = classroom.root / "repos"
    roster = write_roster(
        tmp_path / "roster.csv",
        [
            ("carol", "carol@uni.edu", repos / "carol"),
            ("dave", "dave@uni.edu", repos / "dave"),  # added after the refusal
            ("erin", "s1234", repos / "erin"),
        ],
    )
    argv = ["--roster", str(roster), "--deadline", DEADLINE, "--resume"]
    again = run_cli([*argv, "--gradescope-csv", str(out / "gradescope.csv")], out, capsys)
    after = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("students/*/results.json")}
    assert after == before, "nobody graded again"
    assert again.code == 0 and "left out" not in again.stderr
    assert [(r["Name"], r["Email"], r["SID"], r["Score"], r["Late"]) for r in again.gradescope] == [
        ("carol", "carol@uni.edu", "", "0", "yes"),
        ("dave", "dave@uni.edu", "", "0", "yes"),
        ("erin", "", "s1234", "0", "yes"),
    ]
    assert again.book["dave"]["roster_identifier"] == "dave@uni.edu"
    assert again.book["carol"]["commit"] == classroom.carol[0]


# -- latest and penalty: the last commit ---------------------------------------------------
def test_latest_grades_the_last_commit_and_marks_it_late(
    classroom: Classroom, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # frank's last commit is the stencil: graded under "latest", where "last-before" would
    # have graded the solution before it. A folder of repositories has no roster
    # identifiers, so nobody can go into gradescope.csv.
    repos = tmp_path / "repos"
    repos.mkdir()
    (repos / "frank").symlink_to(classroom.root / "repos" / "frank")
    gradescope = tmp_path / "out" / "gradescope.csv"
    argv = [str(repos), "--deadline", DEADLINE, "--late-policy", "latest"]
    run = run_cli([*argv, "--gradescope-csv", str(gradescope)], tmp_path / "out", capsys)
    frank = run.book["frank"]
    assert frank["commit"] == frank["latest_commit"] == classroom.frank[1]
    assert frank["score"] == frank["final_score"] == "0", "the later commit (the stencil)"
    assert frank["late"] == "yes" and frank["late_policy"] == "latest"
    report = (run.out / "students" / "frank" / "report.md").read_text()
    assert "marked late" in report and classroom.frank[1][:12] in report
    assert run.code == 1 and run.gradescope == [], "written with nobody in it"
    assert "frank: 0" in run.stderr


@pytest.fixture(scope="module")
def penalty(classroom: Classroom) -> Run:
    repos = classroom.root / "repos"
    roster = write_roster(
        classroom.root / "roster-penalty.csv", [("carol", "carol@uni.edu", repos / "carol")]
    )
    out = classroom.root / "penalty"
    argv = ["--roster", str(roster), "--deadline", DEADLINE, "--late-policy", "penalty:10"]
    code = cli.main(
        [
            "grade",
            "batch",
            *argv,
            "--gradescope-csv",
            str(out / "gradescope.csv"),
            "--out",
            str(out),
        ]
    )
    _, rows = read_csv(out / "gradebook.csv")
    return Run(code, out, {r["student"]: r for r in rows}, read_csv(out / "gradescope.csv")[1], "")


def test_penalty_takes_a_share_per_started_day(classroom: Classroom, penalty: Run) -> None:
    carol = penalty.book["carol"]
    assert penalty.code == 0
    assert carol["commit"] == carol["latest_commit"] == classroom.carol[1], "the last commit"
    assert carol["score"] == "100", "the solution, graded as it is"
    assert carol["days_late"] == "2", "a day and a half late is two started days"
    assert carol["final_score"] == "80" and carol["late_policy"] == "penalty:10"
    assert penalty.gradescope == [
        {"Name": "carol", "Email": "carol@uni.edu", "SID": "", "Score": "80", "Late": "yes"}
    ]
    report = (penalty.out / "students" / "carol" / "report.md").read_text()
    assert "10 % of the score per started day" in report and "reduced to 80" in report


def test_resume_keeps_rows_of_the_same_deadline_and_policy(
    classroom: Classroom, penalty: Run, capsys: pytest.CaptureFixture[str]
) -> None:
    results = penalty.out / "students" / "carol" / "results.json"
    before = results.stat().st_mtime_ns
    roster = classroom.root / "roster-penalty.csv"
    argv = ["--roster", str(roster), "--deadline", DEADLINE, "--late-policy", "penalty:10"]
    run = run_cli([*argv, "--resume"], penalty.out, capsys)
    assert results.stat().st_mtime_ns == before, "not graded again"
    assert run.book["carol"]["final_score"] == "80"
    assert run.book["carol"]["commit"] == classroom.carol[1]

    # Another deadline or policy may grade another commit: such a row is not taken again.
    entry = entries_from_roster(roster)[0]
    deadline = batch.parse_deadline(DEADLINE)
    same = BatchConfig(out=penalty.out, deadline=deadline, late_policy=LatePolicy("penalty", 10))
    row = handin.resumed_row(entry, same)
    assert row is not None and row.resumed and row.final_score == 80
    for policy in (LatePolicy("latest"), LatePolicy("last-before"), LatePolicy("penalty", 20)):
        config = BatchConfig(out=penalty.out, deadline=deadline, late_policy=policy)
        assert handin.resumed_row(entry, config) is None, policy
    moved = BatchConfig(
        out=penalty.out, deadline=deadline + dt.timedelta(days=3), late_policy=same.late_policy
    )
    assert handin.resumed_row(entry, moved) is None
    assert handin.resumed_row(entry, BatchConfig(out=penalty.out)) is None, "no deadline now"


# -- the pieces, without grading -----------------------------------------------------------
def test_days_late_round_up_to_started_days() -> None:
    deadline = batch.parse_deadline(DEADLINE)

    def after(**delta: float) -> str:
        return (deadline + dt.timedelta(**delta)).isoformat()

    assert deadlines.days_late(after(hours=-1), deadline) == 0
    assert deadlines.days_late(after(), deadline) == 0, "at the deadline is on time"
    assert deadlines.is_late(after(), deadline) == "no"
    assert deadlines.days_late(after(seconds=1), deadline) == 1, "a second late is a day"
    assert deadlines.days_late(after(days=1), deadline) == 1
    assert deadlines.days_late(after(days=1, seconds=1), deadline) == 2
    assert deadlines.days_late("", deadline) is None and deadlines.days_late(after(), None) is None
    assert deadlines.days_late("2026-03-02T08:59:00+09:00", deadline) == 0, "offsets are honoured"


def test_late_policies_parse_and_score() -> None:
    assert batch.parse_late_policy("last-before") == LatePolicy() == LatePolicy("last-before")
    assert batch.parse_late_policy("latest").grades_latest
    policy = batch.parse_late_policy("penalty:12.5")
    assert str(policy) == "penalty:12.5" and policy.grades_latest
    ten = LatePolicy("penalty", 10)
    assert ten.final_score(80, 3) == 56
    assert ten.final_score(80, 0) == 80 and ten.final_score(80, None) == 80
    assert ten.final_score(80, 11) == 0, "never below 0"
    assert LatePolicy("latest").final_score(80, 5) == 80
    for bad in ("penalty", "penalty:0", "penalty:101", "penalty:x", "soon", "penalty:nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            batch.parse_late_policy(bad)


def test_policy_arguments_are_checked(tmp_path: Path) -> None:
    out = str(tmp_path / "out")
    argv = ["grade", "batch", str(tmp_path), "--out", out]
    assert cli.main([*argv, "--late-policy", "latest"]) == 2, "a policy needs a deadline"
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*argv, "--deadline", DEADLINE, "--late-policy", "penalty:ten"])
    assert exit_info.value.code == 2


def test_the_commit_before_the_deadline(tmp_path: Path) -> None:
    deadline = batch.parse_deadline(DEADLINE)
    repo = tmp_path / "repo"
    shas = make_repo(
        repo,
        [
            (STENCIL, "2026-02-20T10:00:00+00:00"),
            (SOLUTION, DEADLINE),  # exactly at the deadline: on time
            (STENCIL, LATE),
        ],
    )
    found = last_commit_before(repo, deadline)
    assert found is not None and found.sha == shas[1] and found.time == DEADLINE
    # A clock set wrong: HEAD on time is graded even though an older commit claims a later
    # (still on time) date.
    skewed = tmp_path / "skewed"
    shas = make_repo(skewed, [(STENCIL, "2026-03-01T20:00:00+00:00"), (SOLUTION, ON_TIME)])
    found = last_commit_before(skewed, deadline)
    assert found is not None and found.sha == shas[1]
    late_only = tmp_path / "late-only"
    make_repo(late_only, [(SOLUTION, LATE)])
    assert last_commit_before(late_only, deadline) is None


def test_unmatchable_rows_are_left_out_and_returned(tmp_path: Path) -> None:
    rows = [
        Row("ann", "r", identifier="ann@uni.edu", final_score=90.0),
        Row("bo", "r", github_username="bo", final_score=70.0),  # no identifier
        Row("cy", "r", identifier="  ", final_score=50.0),  # blank identifier
        Row("di", "r", status="unreachable"),  # no score: left out, not refused
        Row("ed", "r", status=NO_COMMIT_BEFORE_DEADLINE, identifier="e7", final_score=0.0),
    ]
    assert [r.student for r in unmatchable(rows)] == ["bo", "cy"]
    path = tmp_path / "gradescope.csv"
    refused = write_gradescope_csv(rows, path)
    assert [r.student for r in refused] == ["bo", "cy"]
    _, written = read_csv(path)
    assert [(r["Name"], r["Email"], r["SID"], r["Score"]) for r in written] == [
        ("ann", "ann@uni.edu", "", "90"),
        ("ed", "", "e7", "0"),
    ]
