"""Fetching a student's repository with git: a bounded clone, and the commit it holds.

git never prompts (``GIT_TERMINAL_PROMPT=0``, ssh in batch mode) and every call has a timeout,
at which git and its helpers are killed together, so a repository that cannot be reached costs
the batch a row, never a hang.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Sequence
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


def clone(source: str, dest: Path, timeout: float) -> str:
    """Clone ``source`` into ``dest``; the empty string when it worked, else git's message.

    Only the last commit is needed, so URLs are cloned shallow (a local path ignores
    ``--depth``; it is cloned with hardlinks, which is as cheap).
    """
    if dest.exists():
        shutil.rmtree(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    depth = ["--depth", "1"] if is_url(source) else []
    code, out = run_git(["clone", "--quiet", "--no-tags", *depth, "--", source, str(dest)], timeout)
    if code != 0:
        shutil.rmtree(dest, ignore_errors=True)
        lines = [line for line in out.splitlines() if line.strip()]
        return "\n".join(lines[-5:]) or f"git clone exited with code {code}"
    return ""


def last_commit(repo: Path) -> tuple[str, str]:
    """(hash, committer date in ISO 8601) of HEAD, or ("", "") when there is none."""
    code, out = run_git(["log", "-1", "--format=%H%x1f%cI"], GIT_TIMEOUT_S, cwd=repo)
    if code != 0 or "\x1f" not in out:
        return "", ""
    commit, when = out.splitlines()[-1].split("\x1f", 1)
    return commit.strip(), when.strip()
