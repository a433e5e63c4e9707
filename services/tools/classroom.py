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
    pidrone classroom template OUT_DIR      the GitHub Classroom template repo (git-initialised):
                                            the stencil, what a student reads (docs/, launch/)
                                            and the course tools' wheel (tools/)
    pidrone classroom solution OUT_DIR      the complete reference repo (stencil + answers)
    pidrone classroom credentials --drones NAME... --out DIR
                                            a classroom router only its drones and viewers join

Each works on the course checkout it is run from (the working directory, or the nearest folder
above it that is a checkout), and on the one this module is installed from otherwise.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pidrone.services.tools import credentials
from pidrone.services.tools.wheel import WheelError, build_wheel, drone_wheel, wheel_texts

REPO_ROOT = Path(__file__).resolve().parents[2]
_BEGIN = re.compile(r"^\s*(#|%) BEGIN SOLUTION\s*$")
_END = re.compile(r"^\s*(#|%) END SOLUTION\s*$")
_STENCIL = re.compile(r"^(\s*)(#|%) STENCIL: ?(.*)$")
MARKER_WORDS = ("BEGIN SOLUTION", "END SOLUTION", "STENCIL:")
TEXT_SUFFIXES = {".py", ".tex", ".md", ".yml", ".yaml", ".txt", ".cfg", ".toml"}


# What a student reads, copied into the template: the handout and the tuning guide under docs/
# (links between them are relative, so they work in both repositories), the 7-D part's page
# with the range driver's page it links to, the launch files under launch/. The grader's
# reports point to docs/handout.md (grader/checks/rubric.py).
STUDENT_DOCS = {
    "docs/handout.md": "course_docs/handout.md",
    "docs/tuning.md": "course_docs/tuning.md",
    "docs/ukf7d.md": "course_docs/ukf7d.md",
    "docs/ir_driver.md": "course_docs/ir_driver.md",
}
LAUNCH_SOURCE = "course_docs/launch"
LAUNCH_DIR = "launch"


def is_checkout(folder: Path) -> bool:
    return all((folder / part).exists() for part in ("pyproject.toml", "stencil", "solutions"))


def course_root(start: Path | None = None) -> Path:
    """The course checkout the classroom commands work on: ``start`` (the working directory)
    or the nearest folder above it that is a checkout, else the one this module is in."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if is_checkout(folder):
            return folder
    return REPO_ROOT


def student_files(root: Path) -> dict[str, Path]:
    """The files a student reads, by their path in the template, from the checkout ``root``."""
    files = {target: root / source for target, source in STUDENT_DOCS.items()}
    for launch in sorted((root / LAUNCH_SOURCE).glob("*.toml")):
        files[f"{LAUNCH_DIR}/{launch.name}"] = launch
    return files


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


# An answer line shorter than this (a bracket, "\\]", "return x") says nothing on its own.
ANSWER_MIN_CHARS = 12
# The reference estimators ship, as the original course's did: they share the model's lines
# (its F and H, the 7-D h_pose) with the answers, and are tools of the course, not a student's
# answers.
REFERENCE_FILES = (
    "pidrone/services/ukf2d.py",
    "pidrone/services/linear_kf.py",
    "pidrone/services/ukf7d.py",
    "pidrone/services/ukf7d_model.py",  # the reference 7-D filter's model functions
)


def answer_lines(root: Path = REPO_ROOT) -> set[str]:
    """Every line fenced as an answer in ``solutions/`` that the question itself (its stencil
    version) does not contain, stripped."""
    answers: set[str] = set()
    for source in _answer_files(root):
        text = source.read_text()
        question = {line.strip() for line in strip_solutions(text, str(source)).splitlines()}
        inside = False
        for line in text.splitlines():
            if _BEGIN.match(line):
                inside = True
            elif _END.match(line):
                inside = False
            elif inside and len(line.strip()) >= ANSWER_MIN_CHARS:
                answers.add(line.strip())
        answers -= question
    return answers


def answers_in(texts: dict[str, str], answers: set[str]) -> list[str]:
    """``name:line: text`` for every answer line found in ``texts`` (name -> file text)."""
    found = []
    for name, text in sorted(texts.items()):
        for number, line in enumerate(text.splitlines(), 1):
            if line.strip() in answers:
                found.append(f"{name}:{number}: {line.strip()}")
    return found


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

    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=out_dir, check=True, capture_output=True)

    git("init", "--quiet", "--initial-branch=main")
    git("add", "--all")
    git(
        "-c",
        "user.name=pidrone course",
        "-c",
        "user.email=course@pidrone.invalid",
        "commit",
        "--quiet",
        "-m",
        message,
    )
    return True


GITIGNORE = """\
# What running the filter and the tools leaves behind: recordings, plots, raw readings.
*.lcmlog
*.png
# the two figures ukf2d_written_solutions.tex includes are handed in
!ir_histogram.png
!height_readings.png
ir_data.txt
out/
feedback/
checkoff/
results.json
__pycache__/
"""
TOOLS_DIR = "tools"


def write_template(
    out_dir: Path, root: Path = REPO_ROOT, init_git: bool = True, wheel: Path | None = None
) -> Path:
    """The student template repo: stencil/, checked to be current, the handout, the tuning
    guide, the 7-D page and the launch files (``docs/``, ``launch/``), with the course tools'
    wheel in ``tools/`` (built from ``root``, or the given ``wheel``), so that the template
    installs and grades itself with no access to the course repository. Refuses, and leaves
    nothing behind, when an answer line from ``solutions/`` is in any of its files or in the
    wheel outside the reference estimators. Relative paths are relative to the working
    directory."""
    out_dir, root = out_dir.resolve(), root.resolve()
    wheel = wheel.resolve() if wheel is not None else None
    _require_checkout(root)
    stale = stale_stencil_files(root)
    if stale:
        raise RuntimeError(
            f"stencil/ is stale for {', '.join(map(str, stale))}: run `pidrone classroom stencil`"
        )
    _fresh_dir(out_dir)
    try:
        shutil.copytree(
            root / "stencil",
            out_dir,
            dirs_exist_ok=True,
            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
        )
        (out_dir / ".gitignore").write_text(GITIGNORE)
        for target, source in student_files(root).items():
            (out_dir / target).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, out_dir / target)
        tools = out_dir / TOOLS_DIR
        if wheel is None:
            wheel = build_wheel(root, tools)
        else:
            tools.mkdir()
            wheel = Path(shutil.copy2(wheel, tools))
        texts = {
            str(path.relative_to(out_dir)): path.read_text()
            for path in out_dir.rglob("*")
            if path.is_file() and path.suffix in TEXT_SUFFIXES
        }
        for name, text in texts.items():
            if any(word in text for word in MARKER_WORDS):
                raise RuntimeError(f"solution markers found in {name}: refusing to export")
        texts |= {
            f"{wheel.name}/{name}": text
            for name, text in wheel_texts(wheel).items()
            if name not in REFERENCE_FILES
        }
        leaks = answers_in(texts, answer_lines(root))
        if leaks:
            raise RuntimeError(
                f"answers found in the template ({len(leaks)} lines, e.g. {leaks[0]}): "
                "refusing to export"
            )
    except BaseException:
        shutil.rmtree(out_dir, ignore_errors=True)
        raise
    if init_git:
        _git_init(out_dir, "UKF 2D project template")
    return out_dir


def write_solution(out_dir: Path, root: Path = REPO_ROOT) -> Path:
    """The complete reference repo: the stencil overlaid with solutions/ (answers, figures)."""
    out_dir, root = out_dir.resolve(), root.resolve()
    _require_checkout(root)
    _fresh_dir(out_dir)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(root / "stencil", out_dir, dirs_exist_ok=True, ignore=ignore)
    shutil.copytree(root / "solutions", out_dir, dirs_exist_ok=True, ignore=ignore)
    return out_dir


def write_wheel(
    out_dir: Path, drone: bool = False, source: Path | None = None, root: Path = REPO_ROOT
) -> Path:
    """This project's wheel in ``out_dir``; with ``drone``, the drone's copy (no grader) of
    ``source`` or of a wheel built from the checkout ``root``."""
    if source is not None and not drone:
        raise RuntimeError("--from-wheel makes the drone's copy of a wheel: add --drone")
    out_dir = out_dir.resolve()
    source = source.resolve() if source is not None else None
    if not drone:
        return build_wheel(root, out_dir)
    with tempfile.TemporaryDirectory(prefix="pidrone-full-wheel-") as scratch:
        full = source if source is not None else build_wheel(root, Path(scratch))
        if not full.is_file():
            raise FileNotFoundError(f"no such wheel: {full}")
        return drone_wheel(full, out_dir)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser(
        "template",
        help="write the student template repo (git-initialised), with the course tools' wheel",
        description="Write the GitHub Classroom template: the stencil (the 2-D and the 7-D "
        "part), a .gitignore, the handout, the tuning guide and the 7-D page in docs/, the "
        "launch files in launch/, and this "
        "project's wheel in tools/, which its README and workflow install (no access to the "
        "course repository needed). Refuses if any answer line would reach it. Run it from "
        "a checkout of the course repository: it exports that checkout.",
        epilog="example:\n  pidrone classroom template ../ukf2d-template\n"
        "  cd ../ukf2d-template && git remote add origin git@github.com:COURSE/ukf2d-template",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--no-git", action="store_true", help="do not git-initialise it")
    p.add_argument(
        "--wheel",
        type=Path,
        metavar="WHEEL",
        help="put this pidrone_ukf wheel in tools/ instead of building one from the checkout",
    )
    p = sub.add_parser(
        "wheel",
        help="build this project's wheel (with --drone: the drone's, without the grader)",
        description="Build this project's wheel from the checkout into OUT_DIR. With --drone, "
        "write the drone's copy instead: the same distribution without the grader's files and "
        "without the grade commands it adds to the CLI (the drone image installs this one).",
        epilog="example:\n  pidrone classroom wheel dist --drone",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--drone", action="store_true", help="leave the grader out")
    p.add_argument(
        "--from-wheel",
        type=Path,
        metavar="WHEEL",
        help="make the drone's copy of this wheel instead of building one (with --drone)",
    )
    p = sub.add_parser("solution", help="write the complete reference repo")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p = sub.add_parser("stencil", help="regenerate stencil/ from solutions/")
    p.add_argument("--check", action="store_true", help="only report stale files; exit 1 if any")
    p = sub.add_parser(
        "credentials",
        help="router config, passwords and a client config per drone and viewer",
        description=credentials.__doc__,
        epilog=credentials.EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    credentials.add_arguments(p)


def classroom_main(args: argparse.Namespace) -> int:
    if args.action == "credentials":
        return credentials.credentials_main(args)
    root = course_root()
    try:
        if args.action == "template":
            out = write_template(args.out_dir, root, init_git=not args.no_git, wheel=args.wheel)
            print(f"student template written to {out}")
            print("push it to GitHub and mark it as a template repository for the assignment")
        elif args.action == "wheel":
            print(f"wrote {write_wheel(args.out_dir, args.drone, args.from_wheel, root)}")
        elif args.action == "solution":
            print(f"reference solution written to {write_solution(args.out_dir, root)}")
        elif args.check:
            stale = stale_stencil_files(root)
            for path in stale:
                print(f"stale: stencil/{path}")
            return 1 if stale else 0
        else:
            for path in write_stencil(root):
                print(f"wrote {path.relative_to(root)}")
    except (FileExistsError, FileNotFoundError, RuntimeError, MarkerError, WheelError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
