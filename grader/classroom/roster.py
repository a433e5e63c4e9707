"""Who is in a batch: the students and where each one's repository is, read from a folder of
repositories or from a roster CSV (GitHub Classroom's export, or ``student,repo``), before
anything is fetched."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

from pidrone.grader.classroom.gitfetch import is_url

CLASSROOM_COLUMNS = (
    "assignment_name",
    "assignment_url",
    "starter_code_url",
    "github_username",
    "roster_identifier",
    "student_repository_name",
    "student_repository_url",
    "submission_timestamp",
    "points_awarded",
    "points_available",
)
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


class RosterError(ValueError):
    """The roster cannot be read: a usage error, reported before anything is graded."""


@dataclass(frozen=True)
class Entry:
    """One student to grade, before anything is fetched.

    ``clone`` is the URL or path handed to ``git clone``; without it ``folder`` is graded in
    place. ``missing`` explains why there is nothing to fetch at all (no repository in the
    roster, a local path that does not exist).
    """

    student: str
    repo: str
    clone: str = ""
    folder: Path | None = None
    missing: str = ""
    github_username: str = ""
    identifier: str = ""  # the roster's own (often the student's e-mail)


class _Identity(TypedDict):
    """What a roster row says of the student besides the name: ``Entry``'s fields of it."""

    github_username: str
    identifier: str


def safe_name(text: str) -> str:
    """A folder name made from a student's name: no separators, no leading dots."""
    name = _SAFE_NAME.sub("_", text.strip()).strip("._")
    return name[:100] or "student"


def _unique(names: Iterable[str]) -> list[str]:
    """The names made distinct (``alice``, ``alice-2``), so two rows never share a folder."""
    seen: set[str] = set()
    out = []
    for name in names:
        candidate, n = name, 1
        while candidate.lower() in seen:
            n += 1
            candidate = f"{name}-{n}"
        seen.add(candidate.lower())
        out.append(candidate)
    return out


def entries_from_repos_dir(repos_dir: Path, exclude: Iterable[Path] = ()) -> list[Entry]:
    """One entry per sub-folder of ``repos_dir`` (hidden folders and ``exclude`` skipped)."""
    skip = {p.resolve() for p in exclude}
    subs = sorted(
        p
        for p in repos_dir.iterdir()
        if p.is_dir() and not p.name.startswith(".") and p.resolve() not in skip
    )
    names = _unique(safe_name(p.name) for p in subs)
    out = []
    for name, sub in zip(names, subs, strict=True):
        if (sub / ".git").exists():
            out.append(Entry(name, str(sub), clone=str(sub.resolve())))
        else:
            out.append(Entry(name, str(sub), folder=sub.resolve()))
    return out


def entries_from_roster(roster: Path) -> list[Entry]:
    """The roster's rows as entries: GitHub Classroom's export, or ``student,repo``."""
    try:
        text = roster.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise RosterError(f"cannot read the roster {roster}: {exc}") from exc
    reader = csv.DictReader(io.StringIO(text))
    columns = {c.strip().lower() for c in reader.fieldnames or ()}
    student_keys: tuple[str, ...]  # the columns that may name the student, the best first
    if "student_repository_url" in columns:
        student_keys = ("github_username", "roster_identifier", "student_repository_name")
        repo_key = "student_repository_url"
    elif {"student", "repo"} <= columns:
        student_keys, repo_key = ("student",), "repo"
    else:
        raise RosterError(
            f"{roster}: expected GitHub Classroom's columns ({', '.join(CLASSROOM_COLUMNS)}) "
            f"or the columns student,repo; found {', '.join(sorted(columns)) or 'none'}"
        )
    rows = []
    for raw in reader:
        row = {(k or "").strip().lower(): (v or "").strip() for k, v in raw.items()}
        repo = row.get(repo_key, "")
        who = next((row[k] for k in student_keys if row.get(k)), "")
        if not who and repo:
            who = repo.rstrip("/").rsplit("/", 1)[-1].removesuffix(".git")
        identity: _Identity = {
            "github_username": row.get("github_username", ""),
            "identifier": row.get("roster_identifier", ""),
        }
        if who or repo:
            rows.append((who, repo, identity))
    names = _unique(safe_name(who) for who, _, _ in rows)
    out = []
    for name, (_, repo, identity) in zip(names, rows, strict=True):
        if not repo:
            missing = "no repository in the roster (not accepted?)"
            out.append(Entry(name, "", missing=missing, **identity))
        elif is_url(repo):
            out.append(Entry(name, repo, clone=repo, **identity))
        else:
            path = Path(repo).expanduser()
            path = path if path.is_absolute() else roster.parent / path
            if (path / ".git").exists():
                out.append(Entry(name, repo, clone=str(path.resolve()), **identity))
            elif path.is_dir():
                out.append(Entry(name, repo, folder=path.resolve(), **identity))
            else:
                out.append(Entry(name, repo, missing=f"{path} does not exist", **identity))
    return out


def local_folders(entries: Iterable[Entry]) -> tuple[Path, ...]:
    """The folders that hold the students' local repositories: each is hidden from every
    sandbox run, since a student's siblings are in it."""
    folders = set()
    for entry in entries:
        if entry.folder is not None:
            folders.add(entry.folder.parent)
        elif entry.clone and not is_url(entry.clone):
            folders.add(Path(entry.clone).parent)
    return tuple(sorted(folders))
