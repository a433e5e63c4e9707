"""``pidrone classroom``: the student's template repo, made from one source of truth.

``solutions/`` holds every file that has answers in it, with each answer fenced::

    # TODO (Written Section 1.2.2): ...what to do...
    # STENCIL: raise NotImplementedError("TODO 1.2.2 in state_transition_function")
    # BEGIN SOLUTION
    ...the answer...
    # END SOLUTION

(``%`` instead of ``#`` in LaTeX). The stencil version of such a file drops every fenced block and
uncomments the ``STENCIL:`` lines; ``stencil/`` holds those generated files, committed, plus the
files students get as they are (the variance tool, the README, the workflow). A test checks that
the committed stencil is exactly what the solutions generate, so the two never drift, and that
nothing fenced ever reaches a template.

    pidrone classroom stencil [--check]     regenerate stencil/ from solutions/
    pidrone classroom template OUT_DIR      the GitHub Classroom template repo (git-initialised)
    pidrone classroom solution OUT_DIR      the complete reference repo (stencil + answers)
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
_BEGIN = re.compile(r"^\s*(#|%) BEGIN SOLUTION\s*$")
_END = re.compile(r"^\s*(#|%) END SOLUTION\s*$")
_STENCIL = re.compile(r"^(\s*)(#|%) STENCIL: ?(.*)$")
MARKER_WORDS = ("BEGIN SOLUTION", "END SOLUTION", "STENCIL:")
TEXT_SUFFIXES = {".py", ".tex", ".md", ".yml", ".yaml", ".txt", ".cfg", ".toml"}


class MarkerError(ValueError):
    """Unbalanced or nested solution fences."""


def strip_solutions(text: str, name: str = "<text>") -> str:
    """The stencil version of ``text``: fenced answers removed, STENCIL lines uncommented."""
    out: list[str] = []
    inside: int | None = None
    for number, line in enumerate(text.splitlines(keepends=True), start=1):
        if _BEGIN.match(line):
            if inside is not None:
                raise MarkerError(
                    f"{name}:{number}: BEGIN SOLUTION inside the block of line {inside}"
                )
            inside = number
        elif _END.match(line):
            if inside is None:
                raise MarkerError(f"{name}:{number}: END SOLUTION without BEGIN SOLUTION")
            inside = None
        elif inside is None:
            stencil = _STENCIL.match(line)
            out.append(f"{stencil.group(1)}{stencil.group(3)}\n" if stencil else line)
    if inside is not None:
        raise MarkerError(f"{name}:{inside}: BEGIN SOLUTION is never closed")
    return "".join(out)


def _answer_files(root: Path) -> list[Path]:
    solutions = root / "solutions"
    return sorted(
        p
        for p in solutions.rglob("*")
        if p.is_file() and p.suffix in TEXT_SUFFIXES and "BEGIN SOLUTION" in p.read_text()
    )


def stencil_files(root: Path = REPO_ROOT) -> dict[Path, str]:
    """What each generated stencil file must hold, by its path relative to stencil/."""
    files = {}
    for source in _answer_files(root):
        relative = source.relative_to(root / "solutions")
        files[relative] = strip_solutions(source.read_text(), str(source))
    return files


def stale_stencil_files(root: Path = REPO_ROOT) -> list[Path]:
    """Generated stencil files that are missing or differ from what solutions/ generates."""
    stale = []
    for relative, text in stencil_files(root).items():
        target = root / "stencil" / relative
        if not target.is_file() or target.read_text() != text:
            stale.append(relative)
    return stale


def write_stencil(root: Path = REPO_ROOT) -> list[Path]:
    written = []
    for relative, text in stencil_files(root).items():
        target = root / "stencil" / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text)
        written.append(target)
    return written


def _require_checkout(root: Path) -> None:
    if not (root / "stencil").is_dir() or not (root / "solutions").is_dir():
        raise FileNotFoundError(
            f"no stencil/ and solutions/ under {root}: run this from a checkout of the course repo"
        )


def _fresh_dir(out_dir: Path) -> None:
    if out_dir.exists() and any(out_dir.iterdir()):
        raise FileExistsError(f"{out_dir} exists and is not empty")
    out_dir.mkdir(parents=True, exist_ok=True)


def _git_init(out_dir: Path, message: str) -> bool:
    if shutil.which("git") is None:
        return False
    run = {"cwd": out_dir, "check": True, "capture_output": True}
    subprocess.run(["git", "init", "--quiet", "--initial-branch=main"], **run)
    subprocess.run(["git", "add", "--all"], **run)
    subprocess.run(
        [
            "git",
            "-c",
            "user.name=pidrone course",
            "-c",
            "user.email=course@pidrone.invalid",
            "commit",
            "--quiet",
            "-m",
            message,
        ],
        **run,
    )
    return True


def write_template(out_dir: Path, root: Path = REPO_ROOT, init_git: bool = True) -> Path:
    """The student template repo: exactly stencil/, checked to be current, git-initialised."""
    _require_checkout(root)
    stale = stale_stencil_files(root)
    if stale:
        raise RuntimeError(
            f"stencil/ is stale for {', '.join(map(str, stale))}: run `pidrone classroom stencil`"
        )
    _fresh_dir(out_dir)
    shutil.copytree(
        root / "stencil",
        out_dir,
        dirs_exist_ok=True,
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    for path in out_dir.rglob("*"):
        if path.is_file() and path.suffix in TEXT_SUFFIXES:
            text = path.read_text()
            if any(word in text for word in MARKER_WORDS):
                raise RuntimeError(f"solution markers found in {path}: refusing to export")
    if init_git:
        _git_init(out_dir, "UKF 2D project template")
    return out_dir


def write_solution(out_dir: Path, root: Path = REPO_ROOT) -> Path:
    """The complete reference repo: the stencil overlaid with solutions/ (answers, figures)."""
    _require_checkout(root)
    _fresh_dir(out_dir)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(root / "stencil", out_dir, dirs_exist_ok=True, ignore=ignore)
    shutil.copytree(root / "solutions", out_dir, dirs_exist_ok=True, ignore=ignore)
    return out_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("template", help="write the student template repo (git-initialised)")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--no-git", action="store_true", help="do not git-initialise it")
    p = sub.add_parser("solution", help="write the complete reference repo")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p = sub.add_parser("stencil", help="regenerate stencil/ from solutions/")
    p.add_argument("--check", action="store_true", help="only report stale files; exit 1 if any")


def classroom_main(args: argparse.Namespace) -> int:
    try:
        if args.action == "template":
            out = write_template(args.out_dir, init_git=not args.no_git)
            print(f"student template written to {out}")
            print("push it to GitHub and mark it as a template repository for the assignment")
        elif args.action == "solution":
            print(f"reference solution written to {write_solution(args.out_dir)}")
        elif args.check:
            stale = stale_stencil_files()
            for path in stale:
                print(f"stale: stencil/{path}")
            return 1 if stale else 0
        else:
            for path in write_stencil():
                print(f"wrote {path.relative_to(REPO_ROOT)}")
    except (FileExistsError, FileNotFoundError, RuntimeError, MarkerError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
