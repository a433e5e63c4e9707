"""Fetching a student's repository with git: a bounded clone, the commits it holds, and the
checkout of the one to grade.

git never prompts (``GIT_TERMINAL_PROMPT=0``, ssh in batch mode) and every call has a timeout,
at which git and its helpers are killed together, so a repository that cannot be reached costs
the batch a row, never a hang.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

CLONE_TIMEOUT_S = 120.0
GIT_TIMEOUT_S = 30.0
_SCP_LIKE = re.compile(r"^[\w.-]+@[\w.-]+:")  # git@github.com:org/repo.git


def is_url(text: str) -> bool:
    """Whether git would fetch ``text`` from a remote (a URL or scp-like), not a local path."""
    return "://" in text or bool(_SCP_LIKE.match(text))


def _git_env() -> dict[str, str]:
    """git that never waits for a person: no password prompt, ssh in batch mode."""
    env = dict(os.environ)
    env["GIT_TERMINAL_PROMPT"] = "0"
    env.setdefault("GIT_SSH_COMMAND", "ssh -o BatchMode=yes -o ConnectTimeout=20")
    env["GIT_LFS_SKIP_SMUDGE"] = "1"
    return env


def run_git(args: Sequence[str], timeout: float, cwd: Path | None = None) -> tuple[int, str]:
    """Run git; (exit code, output). At the timeout git and its helpers (remote-https, ssh)
    are killed as one process group, so nothing is left behind holding the clone."""
    try:
        proc = subprocess.Popen(
            ["git", *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=_git_env(),
            start_new_session=True,
        )
    except OSError as exc:
        return 127, f"cannot run git: {exc}"
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=10)
        text = out.decode("utf-8", "replace").strip()
        return -9, f"git {args[0]} took longer than {timeout:g} s" + (f": {text}" if text else "")
    return proc.returncode, out.decode("utf-8", "replace").strip()


def clone(source: str, dest: Path, timeout: float, history: bool = False) -> str:
    """Clone ``source`` into ``dest``; the empty string when it worked, else git's message.

    Without ``history`` only the last commit is needed, so URLs are cloned shallow; with it
    (a deadline that may pick an earlier commit) the whole history of the default branch is
    fetched. A local path ignores ``--depth``; it is cloned with hardlinks, which is as cheap.
    """
    if dest.exists():
        shutil.rmtree(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    depth = ["--depth", "1"] if is_url(source) and not history else []
    code, out = run_git(["clone", "--quiet", "--no-tags", *depth, "--", source, str(dest)], timeout)
    if code != 0:
        shutil.rmtree(dest, ignore_errors=True)
        lines = [line for line in out.splitlines() if line.strip()]
        return "\n".join(lines[-5:]) or f"git clone exited with code {code}"
    return ""


@dataclass(frozen=True)
class Commit:
    """A commit: its hash and its committer date (ISO 8601, as git wrote it)."""

    sha: str
    time: str

    @property
    def when(self) -> dt.datetime:
        return dt.datetime.fromisoformat(self.time)


def last_commit(repo: Path) -> tuple[str, str]:
    """(hash, committer date in ISO 8601) of HEAD, or ("", "") when there is none."""
    code, out = run_git(["log", "-1", "--format=%H%x1f%cI"], GIT_TIMEOUT_S, cwd=repo)
    if code != 0 or "\x1f" not in out:
        return "", ""
    commit, when = out.splitlines()[-1].split("\x1f", 1)
    return commit.strip(), when.strip()


def commits(repo: Path) -> list[Commit]:
    """Every commit reachable from HEAD (the branch that was cloned), newest first as git
    walks them; empty when there is none or git fails."""
    code, out = run_git(["log", "--format=%H%x1f%cI", "HEAD"], GIT_TIMEOUT_S, cwd=repo)
    if code != 0:
        return []
    found = []
    for line in out.splitlines():
        sha, sep, when = line.partition("\x1f")
        if not sep or len(sha.strip()) < 40:
            continue
        try:
            dt.datetime.fromisoformat(when.strip())
        except ValueError:  # a date git wrote that Python cannot read: not a candidate
            continue
        found.append(Commit(sha.strip(), when.strip()))
    return found


def last_commit_before(repo: Path, deadline: dt.datetime) -> Commit | None:
    """The commit to grade under "the last commit before the deadline": HEAD when its
    committer date is at or before ``deadline``, else the commit reachable from HEAD with the
    latest committer date at or before it (the first git lists, among equal dates); None when
    every commit is later."""
    history = commits(repo)
    if not history:
        return None
    if history[0].when <= deadline:
        return history[0]
    before = [c for c in history if c.when <= deadline]
    if not before:
        return None
    latest = max(c.when for c in before)
    return next(c for c in before if c.when == latest)


def checkout(repo: Path, sha: str) -> str:
    """Put the working tree of ``repo`` at ``sha`` (detached); git's message if it failed."""
    args = ["-c", "advice.detachedHead=false", "checkout", "--quiet", "--detach", sha]
    code, out = run_git(args, GIT_TIMEOUT_S, cwd=repo)
    return "" if code == 0 else (out or f"git checkout exited with code {code}")
